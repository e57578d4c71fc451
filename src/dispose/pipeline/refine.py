"""Stage II on top of any association method: ``with_stage2(method, refiner) -> method``.

The base method (Stage I, or a training-free solver) gives people with their
associated detections (``FramePrediction.edges``); Stage II refines each person from
its root, anchored on those detections, and keeps the base method's scores, edges
and face points. People whose root cannot be found keep the base pose.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from dispose.data.frames import Frame
from dispose.pipeline.methods import Method
from dispose.pipeline.output import FramePrediction
from dispose.regression.model import Stage2Refiner, roots_from_poses


def refine_prediction(frame: Frame, pred: FramePrediction, refiner: Stage2Refiner) -> FramePrediction:
    """``pred`` with its poses replaced by Stage II's, for every person with a usable root."""
    if pred.poses.shape[0] == 0:
        return pred
    _, ok = roots_from_poses(pred.poses, pred.valid)
    if not ok.any():
        return pred
    out = refiner(frame, pred)
    poses = pred.poses.copy()
    valid = (pred.valid.copy() if pred.valid is not None else np.ones(poses.shape[:2], bool))
    poses[ok] = out.poses
    valid[ok] = valid[ok] | out.valid
    return replace(pred, poses=poses, valid=valid)


class Stage2On:
    """A method that runs ``base`` and refines its people with Stage II.

    When ``base`` has ``predict_batch`` (Stage I associates many frames in one batched run),
    so does this method; Stage II then refines frame by frame.
    """

    def __init__(self, base: Method, refiner: Stage2Refiner):
        self.base, self.refiner = base, refiner
        if hasattr(base, "predict_batch"):
            self.predict_batch = self._predict_batch

    def __call__(self, frame: Frame) -> FramePrediction:
        return refine_prediction(frame, self.base(frame), self.refiner)

    def _predict_batch(self, frames: Sequence[Frame]) -> list[FramePrediction]:
        return [refine_prediction(f, p, self.refiner) for f, p in zip(frames, self.base.predict_batch(frames))]


def with_stage2(base: Method, refiner: Stage2Refiner) -> Method:
    """``base`` followed by Stage II refinement (see :class:`Stage2On`)."""
    return Stage2On(base, refiner)
