"""Stage I model latency split per frame (graph, node features, denoiser, Sinkhorn, decode),
against the training-free solvers on the same frames, over V and K."""
from __future__ import annotations

import time

from dispose.assignment.model import Stage1Timing, prepare_frames
from dispose.bench.shelf import shelf_test_frames
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.learned import load_stage1
from dispose.pipeline.methods import PipelineConfig, make_solver

REPEATS = 3  # best of
SHELF_BATCH = 32  # frames per Stage I batch on Shelf (= the CLI's default --batch-frames)


def _frames(V: int, K: int, n: int):
    scene = SceneConfig(num_people=(K, K), num_views=V, rig="dome" if V > 10 else "ring", seed=7,
                        area_mm=(6000.0, 6000.0) if K > 6 else (4000.0, 4000.0))
    return generate_frames(scene, n)


def _mean_edges(frames, cfg) -> float:
    """Hyperedges per frame of the Stage I supports of ``frames``."""
    return sum(p.graph.edges.shape[0] for p in prepare_frames(frames, cfg)) / len(frames)


def best_stage1_timing(model, frames, batch: int, repeats: int = REPEATS) -> dict[str, float]:
    """ms per frame of each Stage I part (:class:`Stage1Timing`) in the fastest of ``repeats`` runs."""
    best = None
    for _ in range(repeats):
        t = Stage1Timing()
        model.associate(frames, batch_size=batch, timing=t)
        ms = t.ms_per_frame()
        best = ms if best is None or ms["total"] < best["total"] else best
    return best


def _latency_row(model, frames, V: int, K: int, batch: int, edges: float, precision: str,
                 data: str = "synthetic") -> dict:
    best = best_stage1_timing(model, frames, batch, REPEATS if V < 10 else 1)
    return {"bench": "stage1", "data": data, "V": V, "K": K, "frames": len(frames), "batch": batch,
            "precision": precision, "edges_per_frame": edges, **{f"{k}_ms": v for k, v in best.items()}}


def bench_stage1_model_rows(quick: bool = False, checkpoint=None, solvers=("mvpose", "compose"),
                            precisions=("float32", "bfloat16")) -> list[dict]:
    """Per-frame Stage I latency at batch 1 and batch = all frames (every sampling precision up to
    10 views, float32 on the 31-camera dome; ``quick``: float32 only), plus solver latency on the
    same frames."""
    precisions = precisions[:1] if quick else precisions
    models = {p: load_stage1(checkpoint, p) for p in precisions}
    views, people, n = ((3, 5), (1, 4), 4) if quick else ((3, 5, 7, 10, 31), (1, 4, 10), 16)
    rows = []
    for V in views:
        for K in people:
            frames = _frames(V, K, n if V < 10 else max(2, n // 4))
            edges = _mean_edges(frames, next(iter(models.values())).cfg)
            for precision, model in models.items():
                if V > 10 and precision != precisions[0]:
                    continue
                for batch in (1, len(frames)):
                    rows.append(_latency_row(model, frames, V, K, batch, edges, precision))
            for name in solvers:
                if name == "compose" and V * K > 40:
                    continue  # seconds per frame on the J = 15 pose hypergraph: see `dispose bench solvers`
                solve = make_solver(name, PipelineConfig())
                t0 = time.perf_counter()
                for f in frames:
                    solve(f.cameras, f.views)
                rows.append({"bench": "stage1", "V": V, "K": K, "frames": len(frames), "solver": name,
                             "total_ms": 1000 * (time.perf_counter() - t0) / len(frames)})
    return rows + _shelf_rows(models, quick)


def _shelf_rows(models: dict, quick: bool) -> list[dict]:
    """Stage I on Shelf's real test frames (the issue's "Shelf scale" on real detections), batches of
    1 and of ``SHELF_BATCH``; nothing when the data is not there."""
    frames = shelf_test_frames()
    if frames is None:
        return []
    frames = frames[:SHELF_BATCH] if quick else frames
    edges = _mean_edges(frames, next(iter(models.values())).cfg)
    return [_latency_row(model, frames, 5, 4, batch, edges, precision, data="shelf")
            for precision, model in models.items() for batch in (1, SHELF_BATCH)]
