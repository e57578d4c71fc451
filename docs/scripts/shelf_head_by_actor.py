"""Shelf head PCP (standard convention) per GT actor, split by whether both ears were triangulated.

Usage: ``python docs/scripts/shelf_head_by_actor.py [METHOD]`` (default mvpose). For every annotated
actor 1-3 of every test frame, the prediction nearest over the 12 limb joints is taken (as the PCP
protocol does), converted with ``panoptic15_face_to_14`` and its head part scored with alpha = 0.5.
"""
import sys

import numpy as np
import torch

from dispose.data.paths import default_data_root
from dispose.data.shelf import load_shelf_campus
from dispose.evaluation.joints14 import FACE_L_EAR, FACE_R_EAR, panoptic15_face_to_14
from dispose.pipeline.methods import make_method

ALPHA = 0.5  # the PCP threshold (docs/metrics.md)
BOTTOM_HEAD, TOP_HEAD, LIMB_JOINTS = 12, 13, 12

torch.set_num_threads(1)
frames = load_shelf_campus(default_data_root() / "shelf", "shelf", split="test")
method = make_method(sys.argv[1] if len(sys.argv) > 1 else "mvpose")
counts: dict[tuple[int, bool], list[int]] = {}
for frame in frames:
    pred = method(frame)
    if frame.gt is None or pred.poses.shape[0] == 0:
        continue
    ears = pred.face_valid[:, FACE_L_EAR] & pred.face_valid[:, FACE_R_EAR]
    p14 = panoptic15_face_to_14(np.nan_to_num(pred.poses), np.nan_to_num(pred.face), pred.face_valid, "shelf")
    for gt, actor in zip(frame.gt.poses, frame.gt.ids):
        if actor > 2 or not np.isfinite(gt).all():
            continue
        k = int(np.linalg.norm(p14[:, :LIMB_JOINTS] - gt[None, :LIMB_JOINTS], axis=-1).mean(-1).argmin())
        length = np.linalg.norm(gt[BOTTOM_HEAD] - gt[TOP_HEAD])
        err = (np.linalg.norm(p14[k, BOTTOM_HEAD] - gt[BOTTOM_HEAD]) + np.linalg.norm(p14[k, TOP_HEAD] - gt[TOP_HEAD])) / 2
        c = counts.setdefault((int(actor) + 1, bool(ears[k])), [0, 0])
        c[0] += int(err <= ALPHA * length)
        c[1] += 1
for (actor, has_ears), (ok, n) in sorted(counts.items()):
    print(f"actor {actor}, both ears triangulated: {has_ears}: head correct {ok}/{n} = {100 * ok / n:.1f} %")
