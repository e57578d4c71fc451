"""Stage II on top of any association method: ``with_stage2(method, refiner) -> method``.

The base method (Stage I, or a training-free solver) gives people with their
associated detections (``FramePrediction.edges``); Stage II refines each person from
its root, anchored on those detections, and keeps the base method's scores, edges
and face points. People whose root cannot be found keep the base pose.
"""
from __future__ import annotations

from dataclasses import replace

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


def with_stage2(base: Method, refiner: Stage2Refiner) -> Method:
    """A method that runs ``base`` and refines its people with Stage II."""
    def predict(frame: Frame) -> FramePrediction:
        return refine_prediction(frame, base(frame), refiner)
    return predict
