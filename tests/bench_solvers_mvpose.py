"""Per-frame runtime of solve_mvpose at 5 views x 4 people: PYTHONPATH=tests python tests/bench_solvers_mvpose.py"""
import time, numpy as np, torch
torch.set_num_threads(2)
from dispose.solvers.mvpose import MvPoseConfig, solve_mvpose
from solvers_scene import make_views, random_people
from ring_rigs import ring_cams
cams = ring_cams(5)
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
