"""Stage I latency at Shelf scale (5 views, 4 people): graph / node features / denoiser / Sinkhorn / decode.

Usage: ``python tests/bench_assignment_model.py [THREADS] [FRAMES] [CHECKPOINT|shipped] [PRECISION] [synthetic|shelf]``.
Frames: synthetic 5-view ring scenes with 4 people (default), or Shelf's real test frames (BODY25
detections; FRAMES = 0 for all 301). Prints ms per frame for batches of 1 and of all FRAMES frames
(one denoising batch; Shelf: batches of 32), best of 3 runs each.
"""
from __future__ import annotations

import sys

import torch

from dispose.assignment.model import prepare_frame
from dispose.bench.stage1_model import best_stage1_timing
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.learned import load_stage1

SHELF_BATCH = 32  # = the CLI's default --batch-frames


def _frames(source: str, n: int):
    if source == "shelf":
        from dispose.bench.shelf import shelf_test_frames
        frames = shelf_test_frames()
        if frames is None:
            sys.exit("Shelf data not found under the data root (set DISPOSE_DATA)")
        return frames[:n] if n else frames
    return generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=7), n)


def main() -> None:
    threads = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 32
    ckpt = sys.argv[3] if len(sys.argv) > 3 and sys.argv[3] != "shipped" else None
    precision = sys.argv[4] if len(sys.argv) > 4 else "float32"
    source = sys.argv[5] if len(sys.argv) > 5 else "synthetic"
    torch.set_num_threads(threads)
    model = load_stage1(ckpt, precision)
    frames = _frames(source, n)
    prepared = [prepare_frame(f, model.cfg) for f in frames]
    edges = sum(p.graph.edges.shape[0] for p in prepared) / len(frames)
    print(f"threads {threads}, {len(frames)} {source} frames, {edges:.0f} hyperedges per frame, {precision}")
    for batch in (1, SHELF_BATCH if source == "shelf" else len(frames)):
        best = best_stage1_timing(model, frames, batch, repeats=3)
        print(f"batch {batch:3d}: " + ", ".join(f"{k} {v:.2f}" for k, v in best.items()) + " ms/frame")


if __name__ == "__main__":
    main()
