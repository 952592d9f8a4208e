import torch, time
torch.set_num_threads(1)
def t(m,k,n,dt=torch.float32):
    a=torch.randn(m,k).to(dt); b=torch.randn(k,n).to(dt)
    for _ in range(5): a@b
    s=time.perf_counter(); r=50
    for _ in range(r): a@b
    dtm=(time.perf_counter()-s)/r
    print(m,k,n,dt, round(dtm*1e6),'us', round(2*m*k*n/dtm/1e9,1),'GFLOP/s')
for dt in [torch.float32, torch.bfloat16]:
    t(1024,1024,1024,dt); t(1536,256,128,dt); t(1536,49,256,dt); t(1536,64,256,dt); t(1536,128,256,dt)
