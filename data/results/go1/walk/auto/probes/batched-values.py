import torch
torch.set_num_threads(1)
torch.manual_seed(0)
def check(O,m,T=24):
    dims=[O,256,128,64,1]
    W=[(torch.randn(dims[i+1],dims[i])*0.1, torch.randn(dims[i+1])*0.1) for i in range(4)]
    def f(x):
        for i,(w,b) in enumerate(W):
            x=torch.nn.functional.linear(x,w,b)
            if i<3: x=torch.nn.functional.elu(x)
        return x
    x=torch.randn(T,m,O)
    per=torch.stack([f(x[t]) for t in range(T)]); bat=f(x.reshape(-1,O)).reshape(T,m,1)
    return torch.equal(per,bat)
for O in [49,89,129,169]:
    print(O, [ (m,check(O,m)) for m in [6,12,24,64,128,256,1000]])
