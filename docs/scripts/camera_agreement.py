"""The camera-agreement check (dispose.pipeline.camera_agreement) on fitting and misfitting rigs.

Prints, per case, the lowest pair agreement (the smaller of its two directions, over pairs measured on
>= CAMERA_AGREEMENT_MIN_PEOPLE people), the median, and the pairs the check names. Cases: Shelf's 301 test
frames (real BODY25 detections) as they are and with the detection files of cameras 2, 3, 4 rotated
(2 <- 3, 3 <- 4, 4 <- 2); Panoptic 160906_band2 on CMU0, CMU1, CMU4 (simulated detections); synthetic
random rigs. Usage: python docs/scripts/camera_agreement.py [method ...] (default: mvpose dispose).
"""
from __future__ import annotations

import sys
import warnings
from dataclasses import replace

import numpy as np

from dispose.bench.shelf import shelf_test_frames
from dispose.data.paths import default_data_root
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.evaluation.stage2_eval import panoptic_eval_frames
from dispose.pipeline.camera_agreement import agreement_counts, disagreeing_cameras, pair_shares
from dispose.pipeline.methods import make_method
from dispose.pipeline.run import run_method


def agreements(frames, preds) -> list[float]:
    out = []
    for counts in agreement_counts(frames, preds).values():
        V = counts.seen.shape[0]
        for a in range(V):
            for b in range(a + 1, V):
                s = pair_shares(counts, a, b)
                if s:
                    out.append(min(s)[0])
    return out


def cases():
    shelf = shelf_test_frames()
    yield "Shelf", shelf
    yield "Shelf, files of 2, 3, 4 rotated", [replace(f, views=(f.views[0], f.views[1], f.views[3], f.views[4],
                                                                 f.views[2])) for f in shelf]
    for setup in ("CMU0", "CMU1", "CMU4"):
        yield f"Panoptic {setup}", panoptic_eval_frames(default_data_root(), setup)
    for people, views in ((4, 3), (8, 5), (10, 8), (6, 12)):
        yield f"synthetic {views} cameras, {people} people", generate_frames(
            SceneConfig(num_people=(people, people), num_views=views, seed=1, rig="random"), 20)


def main(methods: list[str]) -> None:
    for name, frames in cases():
        for method in methods:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                preds, _ = run_method(make_method(method), frames, progress=False)
            a = agreements(frames, preds)
            named = [f"{x}-{y}" for x, y, _, _ in disagreeing_cameras(frames, preds)]
            print(f"{name:36s} {method:8s} lowest {min(a):.2f} median {np.median(a):.2f} pairs {len(a):3d} "
                  f"named {len(named)}: {' '.join(named)}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or ["mvpose", "dispose"])
