"""Stage I association accuracy on held-out synthetic frames (5 views, 4 people, ring rigs).

Usage: ``python tests/bench_assignment_stage1_accuracy.py [--precision bfloat16] [CHECKPOINT ...]`` (none =
the shipped one; ``--precision``: dtype of the denoiser's sampling calls, default float32).
The frames come from seeds 1-8 (12 frames each); training uses its own streams, so they are held out.
Prints edges, correct-hyperedge rate, frames with a wrong edge, mean completeness per checkpoint.
"""
from __future__ import annotations

import sys

import numpy as np
import torch

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.evaluation import AssociationEvaluator
from dispose.pipeline.learned import load_stage1

SEEDS, FRAMES_PER_SEED = range(1, 9), 12


def evaluate(checkpoint: str | None, precision: str = "float32"):
    model = load_stage1(checkpoint, precision)
    ev = AssociationEvaluator()
    for seed in SEEDS:
        fs = generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=seed), FRAMES_PER_SEED)
        for f, out in zip(fs, model.associate(fs, batch_size=FRAMES_PER_SEED)):
            ev.add_frame(out.association.edges.numpy(), [np.asarray(v.person_ids) for v in f.views])
    return ev.result()


def main() -> None:
    torch.set_num_threads(1)
    args, precision = sys.argv[1:], "float32"
    if args[:1] == ["--precision"]:
        precision, args = args[1], args[2:]
    for ckpt in args or [None]:
        r = evaluate(ckpt, precision)
        print(f"{ckpt or 'shipped'} ({precision}): frames {r.num_frames}, edges {r.num_edges}, correct {r.num_correct_edges} "
              f"({100 * r.correct_edge_rate:.1f} %), frames with an error {r.num_frames_with_error} "
              f"({100 * r.frame_error_rate:.1f} %), mean completeness {100 * r.mean_completeness:.1f} %, "
              f"imperfect frames {100 * r.frame_imperfect_rate:.1f} %")


if __name__ == "__main__":
    main()
