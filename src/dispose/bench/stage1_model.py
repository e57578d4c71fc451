"""Stage I model latency split per frame (graph, node features, denoiser, Sinkhorn, decode),
against the training-free solvers on the same frames, over V and K."""
from __future__ import annotations

import time

from dispose.assignment.model import Stage1Timing, prepare_frame
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.learned import load_stage1
from dispose.pipeline.methods import PipelineConfig, make_solver

REPEATS = 3  # best of


def _frames(V: int, K: int, n: int):
    scene = SceneConfig(num_people=(K, K), num_views=V, rig="dome" if V > 10 else "ring", seed=7,
                        area_mm=(6000.0, 6000.0) if K > 6 else (4000.0, 4000.0))
    return generate_frames(scene, n)


def bench_stage1_model_rows(quick: bool = False, checkpoint=None, solvers=("mvpose", "compose")) -> list[dict]:
    """Per-frame Stage I latency at batch 1 and batch = all frames, plus solver latency on the same frames."""
    model = load_stage1(checkpoint)
    views, people, n = ((3, 5), (1, 4), 4) if quick else ((3, 5, 7, 10, 31), (1, 4, 10), 16)
    rows = []
    for V in views:
        for K in people:
            frames = _frames(V, K, n if V < 10 else max(2, n // 4))
            edges = sum(prepare_frame(f, model.cfg).graph.edges.shape[0] for f in frames) / len(frames)
            for batch in (1, len(frames)):
                best = None
                for _ in range(REPEATS if V < 10 else 1):
                    t = Stage1Timing()
                    model.associate(frames, batch_size=batch, timing=t)
                    ms = t.ms_per_frame()
                    best = ms if best is None or ms["total"] < best["total"] else best
                rows.append({"bench": "stage1", "V": V, "K": K, "frames": len(frames), "batch": batch,
                             "edges_per_frame": edges, **{f"{k}_ms": v for k, v in best.items()}})
            for name in solvers:
                if name == "compose" and V * K > 40:
                    continue  # seconds per frame on the J = 15 pose hypergraph: see `dispose bench solvers`
                solve = make_solver(name, PipelineConfig())
                t0 = time.perf_counter()
                for f in frames:
                    solve(f.cameras, f.views)
                rows.append({"bench": "stage1", "V": V, "K": K, "frames": len(frames), "solver": name,
                             "total_ms": 1000 * (time.perf_counter() - t0) / len(frames)})
    return rows
