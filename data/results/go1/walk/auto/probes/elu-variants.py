import torch, time
torch.set_num_threads(1)
x=torch.randn(1536,256)
fs={'elu':lambda:torch.nn.functional.elu(x),'expm1':lambda:torch.expm1(x),'exp':lambda:torch.exp(x),
'where_exp':lambda:torch.where(x>0,x,x.exp()-1),'relu':lambda:torch.relu(x),'clampexp':lambda:x.clamp(max=0).exp_().sub_(1).add_(x.clamp(min=0)),
'tanh':lambda:torch.tanh(x)}
for k,f in list(fs.items())*2:
    for _ in range(10): f()
    t=time.perf_counter()
    for _ in range(200): f()
    print(k, round((time.perf_counter()-t)/200*1e6,1),'us')
print(torch.backends.cpu.get_cpu_capability())
