"""``dispose bench solvers``: runtime and association errors of the training-free solvers."""
from __future__ import annotations

import numpy as np

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.evaluation import AssociationEvaluator
from dispose.bench.timing import time_call
from dispose.pipeline.methods import PipelineConfig, make_solver

SOLVERS = ("compose", "mvpose")


def bench_solvers_synthetic(views=(3, 5, 8, 31), people=(1, 4, 10), frames: int = 10,
                            solvers=SOLVERS, seed: int = 0) -> list[dict]:
    """Per-frame association time and errors on synthetic scenes (ring rigs; dome for V > 10)."""
    rows = []
    cfg = PipelineConfig()
    for V in views:
        for K in people:
            scene = SceneConfig(num_people=(K, K), num_views=V, rig="dome" if V > 10 else "ring", seed=seed,
                                area_mm=(6000.0, 6000.0) if K > 6 else (4000.0, 4000.0))
            fr = generate_frames(scene, frames)
            for name in solvers:
                solve = make_solver(name, cfg)
                ev = AssociationEvaluator()
                results = {}

                def run_all() -> None:
                    for f in fr:
                        results[f.index] = solve(f.cameras, f.views)
                t = time_call(run_all, repeats=1, warmup=0)
                for f in fr:
                    ev.add_frame(results[f.index].edges.numpy(), [np.asarray(v.person_ids) for v in f.views])
                res = ev.result()
                rows.append({"bench": "solvers", "data": "synthetic", "solver": name, "V": V, "K": K,
                             "frames": frames, "ms_per_frame": t["median_ms"] / frames,
                             "correct_edge_rate": res.correct_edge_rate, "frame_error_rate": res.frame_error_rate})
    return rows


def bench_solvers_shelf(data_dir, solvers=SOLVERS, max_frames: int | None = None) -> list[dict]:
    """Per-frame association time on Shelf's real BODY25 detections (test frames)."""
    from dispose.data.shelf import load_shelf_campus
    fr = load_shelf_campus(data_dir, "shelf", split="test")
    if max_frames:
        fr = fr[:max_frames]
    rows = []
    cfg = PipelineConfig()
    for name in solvers:
        solve = make_solver(name, cfg)
        t = time_call(lambda: [solve(f.cameras, f.views) for f in fr], repeats=1, warmup=0)
        rows.append({"bench": "solvers", "data": "shelf", "solver": name, "V": 5, "frames": len(fr),
                     "ms_per_frame": t["median_ms"] / len(fr)})
    return rows
