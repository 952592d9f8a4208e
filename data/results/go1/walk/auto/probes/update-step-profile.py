import torch, time, math
torch.set_num_threads(1)
B, O = 1536, 49
def mlp(out):
    dims=[O,256,128,64,out]
    return [p for i in range(4) for p in ((torch.randn(dims[i+1],dims[i])*0.05).requires_grad_(), torch.zeros(dims[i+1]).requires_grad_())]
import os
BF=os.environ.get('BF')=='1'
def fwd(ps,x):
    if BF: x=x.bfloat16()
    for i in range(4):
        x = torch.nn.functional.linear(x, ps[2*i].bfloat16() if BF else ps[2*i], ps[2*i+1].bfloat16() if BF else ps[2*i+1])
        if i<3: x = torch.nn.functional.elu(x)
    return x.float()
A=mlp(12); C=mlp(1); logstd=torch.zeros(12,requires_grad=True)
obs=torch.randn(B,O); act=torch.randn(B,12); oldlp=torch.randn(B); adv=torch.randn(B); ret=torch.randn(B)
class Adam:
    def __init__(s,ps): s.ps=ps; s.m=[torch.zeros_like(p) for p in ps]; s.v=[torch.zeros_like(p) for p in ps]; s.t=0
    @torch.no_grad()
    def step(s,lr):
        gs=[p.grad for p in s.ps]
        n=sum((g*g).sum() for g in gs).sqrt().item(); clip=min(1.0/(n+1e-6),1.0); s.t+=1
        ss=lr/(1-0.9**s.t); c2=math.sqrt(1-0.999**s.t)
        for p,g,m,v in zip(s.ps,gs,s.m,s.v):
            if clip<1: g=g*clip
            m.mul_(0.9).add_(g*0.1); v.mul_(0.999).add_(g.square()*0.001)
            p.sub_((m/(v.sqrt()/c2+1e-8))*ss)
oa=Adam(A+[logstd]); oc=Adam(C)
def actor():
    mean=fwd(A,obs); std=logstd.exp()
    lp=(-((act-mean)**2)/(2*std*std) - logstd - 0.5*math.log(2*math.pi)).sum(-1)
    lr_=lp-oldlp; r=lr_.exp(); cl=r.clamp(0.8,1.2)*adv; s=torch.minimum(r*adv,cl)
    loss=-s.mean()-0.001*(logstd+1.4189).sum()
    kl=(lr_.exp()-1-lr_).mean().item()
    for p in oa.ps: p.grad=None
    loss.backward(); oa.step(1e-3)
def critic():
    for p in oc.ps: p.grad=None
    v=fwd(C,obs).squeeze(-1); ((ret-v)**2).mean().backward(); oc.step(1e-3)
def fwdonly():
    with torch.no_grad(): fwd(A,obs)
for f in [actor,critic,fwdonly,actor,critic,fwdonly]:
    for _ in range(5): f()
    t=time.perf_counter()
    for _ in range(40): f()
    print(f.__name__, (time.perf_counter()-t)/40*1e3, "ms")
from torch.profiler import profile
with profile() as prof:
    for _ in range(20): actor()
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=18))
with profile(record_shapes=True) as prof:
    for _ in range(20): actor()
print(prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=16))
import threading
def loop(f,n,out):
    torch.set_num_threads(1)
    t=time.perf_counter()
    for _ in range(n): f()
    out.append((f.__name__,(time.perf_counter()-t)/n*1e3))
for rep in range(2):
    out=[]
    th=[threading.Thread(target=loop,args=(f,40,out)) for f in (actor,critic)]
    [x.start() for x in th]; [x.join() for x in th]
    print('concurrent',out)
    out=[]; loop(actor,40,out); loop(critic,40,out); print('alone',out)
