"""Stage I latency at Shelf scale (5 views, 4 people): graph / node features / denoiser / Sinkhorn / decode.

Usage: ``python tests/bench_assignment_model.py [THREADS] [FRAMES] [CHECKPOINT|shipped] [PRECISION]``. Prints ms per frame
for batches of 1 and of all FRAMES frames (one denoising batch), best of 3 runs each.
"""
from __future__ import annotations

import sys

import torch

from dispose.assignment.model import Stage1Timing, prepare_frame
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.learned import load_stage1


def main() -> None:
    threads = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 32
    torch.set_num_threads(threads)
    ckpt = sys.argv[3] if len(sys.argv) > 3 and sys.argv[3] != "shipped" else None
    precision = sys.argv[4] if len(sys.argv) > 4 else "float32"
    model = load_stage1(ckpt, precision)
    frames = generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=7), n)
    prepared = [prepare_frame(f, model.cfg) for f in frames]
    edges = sum(p.graph.edges.shape[0] for p in prepared) / n
    print(f"threads {threads}, {n} frames, 5 views, 4 people, {edges:.0f} hyperedges per frame, {precision}")
    for batch in (1, n):
        best = None
        for _ in range(3):
            t = Stage1Timing()
            model.associate(frames, batch_size=batch, timing=t)
            ms = t.ms_per_frame()
            best = ms if best is None or ms["total"] < best["total"] else best
        print(f"batch {batch:3d}: " + ", ".join(f"{k} {v:.2f}" for k, v in best.items()) + " ms/frame")


if __name__ == "__main__":
    main()
