"""Per-frame runtime of solve_mvpose at 5 views x 4 people: PYTHONPATH=tests python tests/bench_solvers_mvpose.py"""
import time, numpy as np, torch
torch.set_num_threads(2)
from dispose.geometry import Cameras
from dispose.solvers.mvpose import MvPoseConfig, solve_mvpose
from solvers_scene import make_views, random_people
angles = torch.arange(5, dtype=torch.float64) * (2 * torch.pi / 5)
eye = torch.stack([4000 * torch.cos(angles), 4000 * torch.sin(angles), torch.full_like(angles, 1500.0)], -1)
cams = Cameras.from_lookat(eye, torch.tensor([[0.0, 0.0, 1000.0]]).expand(5, 3), 1000.0, (1000, 800))
rng = np.random.default_rng(0)
scenes = [make_views(cams, random_people(rng, 4), rng, noise_px=2.0) for _ in range(50)]
for ds in (False, True):
    cfg = MvPoseConfig(dual_stochastic=ds)
    solve_mvpose(cams, scenes[0], cfg)
    ts = []
    for v in scenes:
        t = time.perf_counter(); solve_mvpose(cams, v, cfg); ts.append(time.perf_counter() - t)
    ts = np.array(ts) * 1e3
    print(f"dual_stochastic={ds}: median {np.median(ts):.1f} ms, mean {ts.mean():.1f} ms, p90 {np.percentile(ts, 90):.1f} ms per frame (50 frames, 5 views x 4 people)")
