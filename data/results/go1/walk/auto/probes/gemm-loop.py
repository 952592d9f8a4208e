import torch, time, sys
torch.set_num_threads(1)
dt = torch.bfloat16 if sys.argv[2]=='bf16' else torch.float32
a=torch.randn(1536,256).to(dt); b=torch.randn(256,128).to(dt)
T=float(sys.argv[1]); n=0; s=time.perf_counter()
while time.perf_counter()-s<T:
    for _ in range(20): a@b
    n+=20
el=time.perf_counter()-s
print(sys.argv[2], 'GFLOP/s', round(2*1536*256*128*n/el/1e9,1), flush=True)
