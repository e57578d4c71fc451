"""torch.profiler table of one batched Stage I run (32 synthetic Shelf-scale frames, shipped checkpoint, 1 thread)."""
import torch
from torch.profiler import profile, ProfilerActivity
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.learned import load_stage1
torch.set_num_threads(1)
model = load_stage1(None)
frames = generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=7), 32)
model.associate(frames)
with profile(activities=[ProfilerActivity.CPU]) as prof:
    model.associate(frames)
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=22))
