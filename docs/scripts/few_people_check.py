"""Ratio of people found to people the detections suggest (pipeline.run.expected_people) on fitting rigs
and on rigs with a calibration mistake, for the FEW_PEOPLE_RATIO warning (docs/results.md, "Too few
people found: a calibration check").

    python docs/scripts/few_people_check.py
"""
from __future__ import annotations

import dataclasses
import sys
import warnings

import numpy as np
from dispose.cli.datasets import load_dataset_frames
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.geometry import Cameras
from dispose.pipeline.methods import PipelineConfig
from dispose.pipeline.parallel import MethodSpec
from dispose.pipeline.run import expected_people, run_spec


def with_cameras(frames, fn):
    """Frames whose cameras are rebuilt by fn(K, R, t, dist, image_size) -> the same five."""
    out = []
    for f in frames:
        c = f.cameras
        K, R, t, dist, size = fn(c.K, c.R, c.t, c.dist, c.image_size)
        out.append(dataclasses.replace(f, cameras=Cameras.create(K, R, t, dist, image_size=size, names=c.names)))
    return out


def centre_as_t(K, R, t, dist, size):  # t = C = -R^T t instead of -R C
    return K, R, -(R.transpose(-1, -2) @ t[..., None])[..., 0], dist, size


def keypoints_read_at(frames, w, h):
    """Frames as a BODY25 reader gives them with --image-size WxH: its coordinates are stored divided by
    (W - 1, H - 1) of the true size, so every keypoint is scaled by (w - 1) / (W - 1), (h - 1) / (H - 1)."""
    out = []
    for f in frames:
        true = f.cameras.image_size[0].tolist()
        scale = np.array([(w - 1) / (true[0] - 1), (h - 1) / (true[1] - 1), 1.0])
        views = tuple(dataclasses.replace(v, poses=v.poses * scale, candidates=None, pafs=None,
                                          face=None if v.face is None else v.face * scale) for v in f.views)
        out.append(dataclasses.replace(f, views=views))
    return out


def main(methods: list[str]) -> None:
    shelf, _ = load_dataset_frames("shelf", None, None, None, None, split="test")
    panoptic, _ = load_dataset_frames("panoptic", None, None, 0, "CMU0", split="test")
    sets = {
        "shelf": shelf,
        "panoptic CMU0 (simulated detections)": panoptic,
        "synthetic 5 views, 1-4 people": generate_frames(SceneConfig(num_people=(1, 4), num_views=5, seed=20260), 60),
        "synthetic crowd 4-6 people": generate_frames(SceneConfig(num_people=(4, 6), num_views=5, seed=7), 60),
        "synthetic 3 views": generate_frames(SceneConfig(num_people=(1, 4), num_views=3, seed=11), 60),
        "shelf, camera centre given as t": with_cameras(shelf[:60], centre_as_t),
        "shelf, BODY25 read with --image-size 1920x1080 (true 1032x776)": keypoints_read_at(shelf[:60], 1920, 1080),
        "shelf, BODY25 read with --image-size 516x388": keypoints_read_at(shelf[:60], 516, 388),
    }
    print("| frames | method | expected | found | ratio |\n|---|---|---|---|---|")
    for name, frames in sets.items():
        expected = expected_people(frames)
        for method in methods:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                preds, _ = run_spec(MethodSpec(method, PipelineConfig()), frames, 1, progress=False, check_result=False)
            found = sum(int(p.poses.shape[0]) for p in preds)
            print(f"| {name} ({len(frames)}) | {method} | {expected} | {found} | {found / max(expected, 1):.2f} |",
                  flush=True)


if __name__ == "__main__":
    main(sys.argv[1].split(",") if len(sys.argv) > 1 else ["mvpose", "dispose"])
