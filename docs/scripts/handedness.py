"""The left/right check (dispose.pipeline.handedness) on clean keypoints and on keypoints whose left and right
joints are swapped in every camera: share of the people whose nose lies behind the neck.

Data: every third Shelf test frame (real BODY25 detections), Panoptic 160906_band2 CMU0 (simulated detections),
20 synthetic 5-view frames of 4 people. Usage: python docs/scripts/handedness.py [method] (default mvpose).
"""
from __future__ import annotations

import sys
import warnings
from dataclasses import replace

import numpy as np

from dispose.bench.shelf import shelf_test_frames
from dispose.data.paths import default_data_root
from dispose.data.skeletons import PANOPTIC15
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.evaluation.stage2_eval import panoptic_eval_frames
from dispose.pipeline.handedness import nose_behind_share
from dispose.pipeline.methods import make_method
from dispose.pipeline.run import run_method

NAMES = list(PANOPTIC15.joints)
SWAP = [NAMES.index({"l": "r", "r": "l"}[n[0]] + n[1:]) if n[:2] in ("l_", "r_") else i for i, n in enumerate(NAMES)]


def swapped(frames):
    return [replace(f, views=tuple(replace(v, poses=np.asarray(v.poses)[:, SWAP]) for v in f.views)) for f in frames]


def main(method: str) -> None:
    sets = [("Shelf, every third test frame", shelf_test_frames()[::3]),
            ("Panoptic CMU0", panoptic_eval_frames(default_data_root(), "CMU0")),
            ("synthetic 5 views, 4 people", generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=1), 20))]
    for name, frames in sets:
        for tag, fr in (("as given", frames), ("left/right swapped", swapped(frames))):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                preds, _ = run_method(make_method(method), fr, progress=False)
            share, people = nose_behind_share(preds)
            print(f"{name:32s} {tag:20s} {method}: nose behind the neck for {100 * share:.1f} % of {people} people")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "mvpose")
