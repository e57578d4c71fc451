"""Are left and right the right way round? A check of a finished run.

A person's forward direction is ``(l_shoulder - r_shoulder) x (neck - mid_hip)`` (right-handed world,
whatever way is up): the nose lies in front of the neck along it. With left and right swapped in every
camera's keypoints (another joint order, a mirrored keypoint convention) every person is triangulated
as their own mirror image, with the nose behind the neck: the association does not notice (each
camera is consistent with the others), so nothing else warns. Measured on the people of ``mvpose``
with all five joints triangulated (``docs/results.md``, "Left and right swapped"): nose behind the
neck for 0.7 % of Shelf's people (real detections), 0 % on Panoptic CMU0 and synthetic scenes; with
left and right swapped in every camera 99.3-100 %.
"""
from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from dispose.data.skeletons import PANOPTIC15
from dispose.errors import user_stacklevel
from dispose.pipeline.output import FramePrediction

# ours: warn when the nose lies behind the neck for more than this share of the people (clean data: <= 0.7 %,
# swapped left and right: >= 99.3 %) ...
MIRRORED_SHARE = 0.8
MIRRORED_MIN_PEOPLE = 20  # ours: ... of at least this many people with the five joints triangulated
_JOINTS = {name: PANOPTIC15.joints.index(name) for name in ("neck", "nose", "mid_hip", "l_shoulder", "r_shoulder")}


def nose_behind_share(preds: Sequence[FramePrediction]) -> tuple[float, int]:
    """(share of the people whose nose lies behind the neck, how many people were counted): people with
    neck, nose, mid-hip and both shoulders triangulated (``valid``)."""
    poses = [p.poses[p.triangulated()[:, list(_JOINTS.values())].all(1)] for p in preds if p.poses.shape[0]]
    if not poses:
        return 0.0, 0
    X = {name: np.concatenate([P[:, j] for P in poses]) for name, j in _JOINTS.items()}  # (N, 3) each
    forward = np.cross(X["l_shoulder"] - X["r_shoulder"], X["neck"] - X["mid_hip"])
    ahead = np.einsum("nc,nc->n", X["nose"] - X["neck"], forward)
    return float((ahead < 0).mean()) if len(ahead) else 0.0, int(len(ahead))


def mirrored_text(share: float, people: int) -> str:
    """The warning when left and right look swapped."""
    return (f"left and right look swapped: the nose of {100 * share:.0f} % of the {people} people lies behind "
            "their neck (each is triangulated as its mirror image). Check the keypoints' joint order: COCO-17 "
            "lists the left joint of each pair first, BODY25 the right one; a detector with another order or a "
            "mirrored keypoint convention gives this")


def warn_if_mirrored(preds: Sequence[FramePrediction]) -> None:
    """Warn (:func:`mirrored_text`) when the people of a run look like mirror images (module doc)."""
    share, people = nose_behind_share(preds)
    if people >= MIRRORED_MIN_PEOPLE and share > MIRRORED_SHARE:
        warnings.warn(mirrored_text(share, people), stacklevel=user_stacklevel())
