"""``dispose bench pipeline``: frames per second and peak memory of whole methods at Shelf scale.

Each method runs in a fresh Python process (``python -m dispose.bench.pipeline METHOD N``)
so that its peak resident memory is its own; the frames are Shelf's real test frames
(5 views, BODY25 detections) when the data is there, else synthetic 5-view, 4-person frames.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time

from dispose.bench.timing import children_peak_rss_mib, peak_rss_mib

# (method, Stage I sampling precision) pairs that `dispose bench pipeline` runs
RUNS = (("mvpose", "float32"), ("compose", "float32"), ("dispose-stage1", "float32"), ("dispose-stage1", "bfloat16"),
        ("dispose", "float32"), ("dispose", "bfloat16"))


def _frames(n: int):
    from dispose.bench.shelf import shelf_test_frames
    shelf = shelf_test_frames()
    if shelf is not None:
        return shelf[:n], "shelf"
    from dispose.data.synthetic import SceneConfig, generate_frames
    return generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=0), n), "synthetic"


def measure(method_name: str, num_frames: int, threads: int, workers: int = 2, precision: str = "float32") -> dict:
    """Run one method over ``num_frames`` frames in this process (batch 1, then batched), then in
    ``workers`` single-thread worker processes; time and peak memory. ``precision``: the Stage I
    sampling precision of the learned methods (``PipelineConfig.stage1_precision``)."""
    import torch

    from dispose.errors import DisposeInputError
    from dispose.pipeline.methods import PipelineConfig, make_method
    torch.set_num_threads(threads)
    frames, source = _frames(num_frames)
    base = peak_rss_mib()
    cfg = PipelineConfig(stage1_precision=precision)
    try:
        method = make_method(method_name, cfg)
    except DisposeInputError as e:
        return {"bench": "pipeline", "method": method_name, "precision": precision, "error": str(e)}
    method(frames[0])  # warm-up (lazy imports, allocator)
    t0 = time.perf_counter()
    for f in frames:
        method(f)
    dt = time.perf_counter() - t0
    row = {"bench": "pipeline", "method": method_name, "precision": precision, "data": source, "frames": len(frames), "threads": threads,
           "batch": 1, "fps": len(frames) / dt, "ms_per_frame": 1000 * dt / len(frames),
           "peak_rss_mib": peak_rss_mib(), "rss_before_method_mib": base}
    batched = getattr(method, "predict_batch", None)
    if batched is not None:
        batched(frames[:2])
        t0 = time.perf_counter()
        batched(frames)
        dt = time.perf_counter() - t0
        row.update(batched_fps=len(frames) / dt, batched_ms_per_frame=1000 * dt / len(frames),
                   peak_rss_mib=peak_rss_mib())
    row.update(_parallel_row(method_name, cfg, frames, workers))
    return row


def _parallel_row(method_name: str, cfg, frames, workers: int) -> dict:
    """Throughput of ``workers`` single-thread worker processes (batched inside each); start-up not timed."""
    from dispose.pipeline.parallel import MethodSpec, ParallelRunner
    if workers < 2:
        return {}
    with ParallelRunner(MethodSpec(method_name, cfg), workers, warmup=frames[0]) as runner:
        t0 = time.perf_counter()
        runner.predict(frames)
        dt = time.perf_counter() - t0
        startup = runner.startup_seconds
    child_mib = children_peak_rss_mib()
    return {"workers": workers, "workers_fps": len(frames) / dt, "workers_ms_per_frame": 1000 * dt / len(frames),
            "workers_startup_s": startup, "worker_peak_rss_mib": child_mib}


def bench_pipeline_rows(quick: bool = False, threads: int = 2, runs=RUNS, workers: int = 2) -> list[dict]:
    """One fresh process per (method, precision) of ``runs``; ``quick``: 10 frames, float32 runs only
    (each run's fixed cost, process start-up and model loading, dominates a smoke test)."""
    n = 10 if quick else 100
    if quick:
        runs = [r for r in runs if r[1] == "float32"]
    rows = []
    for m, precision in runs:
        out = subprocess.run([sys.executable, "-m", "dispose.bench.pipeline", m, str(n), str(threads), str(workers),
                              precision], capture_output=True, text=True)
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
        rows.append(json.loads(lines[-1]) if lines else
                    {"bench": "pipeline", "method": m, "precision": precision,
                     "error": (out.stderr or out.stdout)[-300:]})
    return rows


if __name__ == "__main__":  # python -m dispose.bench.pipeline METHOD FRAMES THREADS [WORKERS [PRECISION]]
    print(json.dumps(measure(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]),
                             int(sys.argv[4]) if len(sys.argv) > 4 else 2,
                             sys.argv[5] if len(sys.argv) > 5 else "float32")))
