"""End-to-end methods: a frame of 2D detections in, 3D people out.

Every method is a callable ``Frame -> FramePrediction`` built by
:func:`make_method`. The training-free ones associate detections across views
with a solver and triangulate the associated detections
(:func:`dispose.solvers.pose_triangulation.triangulate_people`), then apply the
anatomical filter. The DisPOSE ones load a checkpoint. ``oracle`` is an evaluation
reference, not a method: it associates with the frame's ground truth
(:mod:`dispose.evaluation.oracle`) and triangulates by plain weighted DLT.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from dispose.data.frames import Frame, ViewDetections
from dispose.errors import DisposeInputError
from dispose.evaluation.oracle import OracleConfig, oracle_association
from dispose.geometry import Cameras
from dispose.pipeline.output import FramePrediction
from dispose.regression.prior import MEAN_POSE_P15_MM
from dispose.solvers.anatomy import AnatomyConfig, filter_skeletons
from dispose.solvers.association import Association
from dispose.solvers.mvpose import MvPoseConfig, solve_mvpose
from dispose.solvers.pose_triangulation import PoseTriangulationConfig, TriangulatedPoses, triangulate_people

Method = Callable[[Frame], FramePrediction]
Solver = Callable[[Cameras, tuple[ViewDetections, ...]], Association]

TRAINING_FREE = ("triangulate", "compose", "mvpose")
LEARNED = ("dispose-stage1", "dispose")
ORACLE = ("oracle",)  # evaluation reference: needs the frame's ground truth
METHOD_NAMES = TRAINING_FREE + LEARNED + ORACLE


@dataclass(frozen=True)
class PipelineConfig:
    """The configuration of every training-free method (saved with every result)."""

    mvpose: MvPoseConfig = field(default_factory=MvPoseConfig)
    triangulation: PoseTriangulationConfig = field(default_factory=PoseTriangulationConfig)
    anatomy: AnatomyConfig = field(default_factory=AnatomyConfig)
    # People whose anatomy check fails are dropped (True) or kept as they are (False).
    drop_implausible: bool = True
    oracle: OracleConfig = field(default_factory=OracleConfig)  # only for the "oracle" reference


def impute_missing_joints(poses: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill joints that could not be triangulated, for evaluation only.

    A missing joint is placed at its mean-pose offset (:data:`MEAN_POSE_P15_MM`) from the
    person's valid joints: the offsets are aligned on the centroid of the valid joints.
    The output file still marks these joints ``null``; metrics need a value for every joint.

    Args:
        poses: (P, 15, 3) mm; valid: (P, 15) bool (each person has >= 1 valid joint).

    Returns:
        (P, 15, 3) mm with every joint filled.
    """
    prior = np.asarray(MEAN_POSE_P15_MM)  # (15, 3)
    w = valid.astype(np.float64)[..., None]  # (P, 15, 1)
    n = np.maximum(w.sum(1), 1.0)  # (P, 1)
    shift = ((poses - prior[None]) * w).sum(1) / n  # (P, 3) aligns the prior on the valid joints
    filled = prior[None] + shift[:, None, :]
    return np.where(valid[..., None], poses, filled)


def _prediction(tri: TriangulatedPoses, conf: np.ndarray, keep: np.ndarray, assoc: Association,
                frame_index: int) -> FramePrediction:
    """Package triangulated people: ``conf`` (P, 15) joint confidences (0 = missing), ``keep`` (P,) bool."""
    valid = (conf > 0) & keep[:, None]
    scores = np.where(valid.any(1), conf.sum(1) / np.maximum(valid.sum(1), 1), 0.0)
    keep = keep & valid.any(1)
    face = face_valid = None
    if tri.face is not None:
        face, face_valid = tri.face[keep], tri.face_valid[keep]
    return FramePrediction(frame=frame_index, poses=impute_missing_joints(tri.poses[keep], valid[keep]),
                           scores=scores[keep], valid=valid[keep], edges=assoc.edges.cpu().numpy()[keep],
                           face=face, face_valid=face_valid)


def poses_from_association(cams: Cameras, views: tuple[ViewDetections, ...], assoc: Association,
                           cfg: PipelineConfig, frame_index: int) -> FramePrediction:
    """Triangulate associated detections, filter anatomy, and package a :class:`FramePrediction`."""
    tri = triangulate_people(cams, views, assoc, cfg.triangulation)
    if tri.num_people == 0:
        return FramePrediction.empty(frame_index)
    conf = np.where(tri.valid, tri.joint_conf, 0.0)
    poses, conf, keep, _ = filter_skeletons(tri.poses, conf, cfg.anatomy)
    if not cfg.drop_implausible:
        keep = np.ones_like(keep)
    return _prediction(replace(tri, poses=poses), conf, keep, assoc, frame_index)


def oracle_method(cfg: PipelineConfig) -> Method:
    """ORACLE reference (evaluation only): GT association + plain weighted DLT, no anatomy filter.

    Raises :class:`DisposeInputError` on a frame without ground truth.
    """
    def predict(frame: Frame) -> FramePrediction:
        assoc = oracle_association(frame, cfg.oracle)
        tri = triangulate_people(frame.cameras, frame.views, assoc, cfg.oracle.triangulation)
        if tri.num_people == 0:
            return FramePrediction.empty(frame.index)
        conf = np.where(tri.valid, np.maximum(tri.joint_conf, np.finfo(float).tiny), 0.0)
        return _prediction(tri, conf, np.ones(tri.num_people, bool), assoc, frame.index)
    return predict


def solver_method(solve: Solver, cfg: PipelineConfig) -> Method:
    """A method from an association solver: associate, triangulate, filter."""
    def predict(frame: Frame) -> FramePrediction:
        assoc = solve(frame.cameras, frame.views)
        return poses_from_association(frame.cameras, frame.views, assoc, cfg, frame.index)
    return predict


def make_solver(name: str, cfg: PipelineConfig) -> Solver:
    """The association solver called ``name`` (``triangulate``, ``compose``, ``mvpose``)."""
    if name == "mvpose":
        return lambda cams, views: solve_mvpose(cams, views, cfg.mvpose)
    if name in ("compose", "triangulate"):
        from dispose.solvers.compose import ComposeConfig, solve_compose
        ccfg = ComposeConfig() if name == "compose" else ComposeConfig(force_greedy=True)
        return lambda cams, views: solve_compose(cams, views, ccfg)
    raise DisposeInputError(f"unknown solver '{name}'", field="--solver", fix="use compose or mvpose")


def make_method(name: str, cfg: PipelineConfig = PipelineConfig(), checkpoint: str | Path | None = None) -> Method:
    """The method called ``name`` (one of :data:`METHOD_NAMES`)."""
    if name in TRAINING_FREE:
        return solver_method(make_solver(name, cfg), cfg)
    if name in ORACLE:
        return oracle_method(cfg)
    if name in LEARNED:
        from dispose.pipeline.learned import make_learned_method
        return make_learned_method(name, cfg, checkpoint)
    raise DisposeInputError(f"unknown method '{name}'", field="--method", fix=f"use one of {list(METHOD_NAMES)}")
