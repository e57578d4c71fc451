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

import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from dispose.checks import check_choice, check_integer
from dispose.data.duplicates import DuplicateConfig, without_duplicates
from dispose.data.frames import Frame, ViewDetections, check_frame
from dispose.errors import DisposeInputError, user_stacklevel
from dispose.evaluation.oracle import OracleConfig, oracle_association
from dispose.geometry import Cameras
from dispose.pipeline.output import FramePrediction, impute_missing_joints
from dispose.precision import PRECISIONS
from dispose.regression.anchors import OUTLIER_ANCHOR_PX
from dispose.threads import torch_threads
from dispose.solvers.anatomy import AnatomyConfig, filter_skeletons
from dispose.assignment.types import Association
from dispose.solvers import registry
from dispose.solvers.registry import Solver
from dispose.solvers.leftovers import associate_leftovers
from dispose.solvers.mvpose import AFFINITY_NORMALISATIONS, MvPoseConfig
from dispose.solvers.completion import CompletionConfig, complete_single_view_joints
from dispose.solvers.pose_triangulation import (PoseTriangulationConfig, TriangulatedPoses, merge_split_people,
                                                attach_unassociated_detections, drop_inconsistent_pairs, drop_unseen_pairs,
                                                drop_outlier_views, drop_unused_views,
                                                gather_person_detections, retriangulate_without_worst_view,
                                                triangulate_people)

Method = Callable[[Frame], FramePrediction]


TRAINING_FREE = ("triangulate", "compose", "mvpose")
LEARNED = ("dispose-stage1", "dispose")
STAGE2_SUFFIX = "+stage2"
# a training-free association + Stage II refinement (``--checkpoint`` = the Stage II checkpoint)
STAGE2_ON = tuple(f"{s}{STAGE2_SUFFIX}" for s in ("compose", "mvpose"))
ORACLE = ("oracle",)  # evaluation reference: needs the frame's ground truth
SHIPPED = "shipped"  # a checkpoint argument naming the shipped checkpoint (the same as None)
METHOD_NAMES = TRAINING_FREE + LEARNED + STAGE2_ON + ORACLE


# ours: a predicted person needs this many visible joints (the release's 12 is its training filter, which
# the pseudo-labels keep): upper-body framing (people at a desk or an operating table, knees and ankles
# unseen) leaves 8-11, people behind a bench or cut by the image edges 4-7. 4 against 8: Shelf PCP, Panoptic,
# the synthetic sets identical; a helper's work cells 64 -> 80 of 92 people, an operating room 92 -> 96 of
# 100, no ghost (docs/results.md, "Upper-body framing", "People seen in part")
PREDICTION_MIN_VISIBLE_JOINTS = 4
# ours: a person of the left-over matching needs this many views on rigs of 4 cameras or more: left-overs of two
# views (a false positive, a misfit camera's detection) met by chance in synthetic tests, while a hidden person
# is usually seen by more
LEFTOVER_MIN_VIEWS = 3


def _prediction_anatomy() -> AnatomyConfig:
    return AnatomyConfig(min_visible_joints=PREDICTION_MIN_VISIBLE_JOINTS)


@dataclass(frozen=True)
class PipelineConfig:
    """The configuration of every training-free method (saved with every result)."""

    mvpose: MvPoseConfig = field(default_factory=MvPoseConfig)
    triangulation: PoseTriangulationConfig = field(default_factory=PoseTriangulationConfig)
    anatomy: AnatomyConfig = field(default_factory=_prediction_anatomy)
    # People whose anatomy check fails are dropped (True) or kept as they are (False).
    drop_implausible: bool = True
    # ours: implausible joints are first re-triangulated without their worst view (anatomy.py's repair step)
    anatomy_retriangulate: bool = True
    # ours: a view's detection that no person uses joins the person without a detection there whose
    # projection it matches (attach_unassociated_detections, triangulation.view_outlier_* test); e.g. the
    # detections without a root, which the root-based associations (COMPOSE, Stage I) cannot place
    attach_unassociated: bool = True
    # ours: after that, the MvPose matching runs on the detections no person uses and its people of
    # leftover_min_views or more views join (solvers.leftovers): people whose lower body is hidden in all
    # cameras but one or in all (a desk, an operating table), which the root-based associations cannot find;
    # then checked as the rest (docs/results.md, "People hidden below the waist")
    associate_leftovers: bool = True
    # ours: a left-over person within this median joint distance of a found person is that person, and two
    # left-over clusters without a common view this near each other are one (mm; 0 = neither test)
    leftover_duplicate_mm: float = 150.0
    # ours: ... and needs at least this many views; None = LEFTOVER_MIN_VIEWS, at most the rig's cameras - 1,
    # at least 2 (a 3-camera rig: 2, where one of a person's views taken by a wrong pair left the rest unfound;
    # docs/results.md "Left-overs on rigs of three cameras"); a number is used as given
    leftover_min_views: int | None = None
    # ours: MvPose affinity normalisation of the left-over matching: "fixed" (absolute epipolar distances);
    # MvPose's "zscore" compares with the frame's other pairs, and the left-overs are often one person alone
    # (it then kept all 5 views of a hidden person in 4 of 30 test frames, "fixed" in 30 of 30)
    leftover_affinity: str = "fixed"
    completion: CompletionConfig = field(default_factory=CompletionConfig)
    # ours: per-frame tensors are tiny; torch intra-op threads cost more than they save (0 = leave as is)
    torch_threads: int = 1
    oracle: OracleConfig = field(default_factory=OracleConfig)  # only for the "oracle" reference
    # ours: dtype of the Stage I denoiser's sampling calls for dispose / dispose-stage1 (replaces the
    # checkpoint's diffusion.sampling_precision): "float32" or opt-in "bfloat16" (docs/benchmarks.md)
    stage1_precision: str = "float32"
    # ours: duplicate detections of one person in a view (a detector without NMS) are ignored
    duplicates: DuplicateConfig = field(default_factory=DuplicateConfig)
    # ours: Stage II methods: an associated detection's joint this far (px) from the base pose's projection
    # is no anchor of the decoder, nor counted for its joint after it (0 = every anchor; Stage2Refiner)
    stage2_outlier_anchor_px: float = OUTLIER_ANCHOR_PX

    def __post_init__(self) -> None:
        check_choice(self.stage1_precision, PRECISIONS, "stage1_precision", "precision")
        check_choice(self.leftover_affinity, AFFINITY_NORMALISATIONS, "leftover_affinity", "affinity normalisation")
        if self.leftover_min_views is not None:
            check_integer(self.leftover_min_views, "leftover_min_views", 2, None,
                          f"use None (the default: {LEFTOVER_MIN_VIEWS}, at most the cameras - 1) or a number >= 2")
        if not self.stage2_outlier_anchor_px >= 0:  # NaN too
            raise DisposeInputError(f"stage2_outlier_anchor_px is {self.stage2_outlier_anchor_px}",
                                    field="PipelineConfig.stage2_outlier_anchor_px",
                                    fix="give a distance in pixels >= 0 (0 = every anchor is kept)")


def warn_if_one_camera(num_views: int, warned: set[int]) -> None:
    """Warn once per method (``warned``: the camera counts it warned about) that frames of fewer than two
    cameras give no people."""
    if num_views < 2 and num_views not in warned:
        warned.add(num_views)
        warnings.warn(f"{num_views} camera{'' if num_views == 1 else 's'}: no method can triangulate a person from "
                      "a single view (dispose needs at least two calibrated cameras that see the same people); "
                      "such frames get no people", stacklevel=user_stacklevel())


def detection_numbers(edges: np.ndarray, views: Sequence[ViewDetections]) -> np.ndarray:
    """(P, V) association ``edges`` (row of each person's detection per view, -1 = none) in the detection
    files' numbering (:attr:`ViewDetections.detection_numbers`; -1 stays -1)."""
    out = np.full(edges.shape, -1, dtype=np.int64)
    for v, view in enumerate(views):
        has = edges[:, v] >= 0
        out[has, v] = view.detection_numbers[edges[has, v]]
    return out


def _prediction(tri: TriangulatedPoses, conf: np.ndarray, keep: np.ndarray, assoc: Association,
                views: Sequence[ViewDetections], frame_index: int, completed: np.ndarray | None = None
                ) -> FramePrediction:
    """Package triangulated people.

    Args:
        tri: the triangulation (``tri.poses`` as returned to the caller: repaired, completed).
        conf: (P, 15) joint confidences (0 = missing); keep: (P,) bool.
        views: the frame's detections that ``assoc`` indexes.
        completed: optional (P, 15) bool, missing joints that ``tri.poses`` already fills (kept
            instead of the mean-pose imputation; still ``valid=False``).
    """
    valid = (conf > 0) & keep[:, None]
    scores = np.where(valid.any(1), conf.sum(1) / np.maximum(valid.sum(1), 1), 0.0)
    keep = keep & valid.any(1)
    filled = valid if completed is None else valid | completed
    face = face_valid = None
    if tri.face is not None:
        face, face_valid = tri.face[keep], tri.face_valid[keep]
    edges = assoc.edges.cpu().numpy()[keep]
    return FramePrediction(frame=frame_index, poses=impute_missing_joints(tri.poses[keep], filled[keep]),
                           scores=scores[keep], valid=valid[keep], edges=edges,
                           face=face, face_valid=face_valid, completed=(filled & ~valid)[keep],
                           detections=detection_numbers(edges, views))


def poses_from_association(cams: Cameras, views: tuple[ViewDetections, ...], assoc: Association,
                           cfg: PipelineConfig, frame_index: int) -> FramePrediction:
    """Triangulate associated detections, repair or reject by anatomy, complete, package.

    Steps: triangulation; detections of which no joint was used leave their person
    (:func:`drop_unused_views`); people without a common view whose poses coincide are merged (one person
    that the association split, :func:`merge_split_people`); a person of two views that is not one person (two people's detections, or
    one that a person of more views explains) is removed (:func:`drop_inconsistent_pairs`); a view's
    detection that no person uses joins the person whose projection it matches
    (:func:`attach_unassociated_detections`, e.g. a detection without hips, which root-based
    associations cannot place) and the person is re-triangulated; the MvPose matching of the detections
    still unused adds the people it finds there (:func:`associate_leftovers`, e.g. people hidden below the
    waist), checked and given their left-over detections as above; a person's view that disagrees as
    a whole is dropped and the person re-triangulated, again until every view fits
    (:func:`drop_outlier_views`); people that it (or the steps since the first merge) left without a
    common view whose poses coincide are merged as above and tested again, until neither changes
    anything; then the detections it freed join the people they match (as above)
    and a person it left with two views is checked as above; a person still of two views whom other cameras
    should see but none detects is removed (:func:`drop_unseen_pairs`); anatomy filter, whose implausible joints are first
    re-triangulated without their worst view; joints seen in one view only are completed
    on that view's ray (:mod:`dispose.solvers.completion`); the rest is imputed from the mean pose.
    """
    tcfg = cfg.triangulation

    def step(new: Association, tri: TriangulatedPoses) -> tuple[Association, TriangulatedPoses]:
        """``new`` and its triangulation (``tri`` when the step changed nothing)."""
        return (assoc, tri) if new is assoc else (new, triangulate_people(cams, views, new, tcfg))

    tri = triangulate_people(cams, views, assoc, tcfg)
    assoc, tri = step(drop_unused_views(assoc, tri), tri)
    assoc, tri = step(merge_split_people(cams, views, assoc, tcfg, tri), tri)
    assoc, tri = step(drop_inconsistent_pairs(cams, views, assoc, tri, tcfg), tri)
    if cfg.attach_unassociated and tri.num_people:
        assoc, tri = step(attach_unassociated_detections(cams, views, assoc, tcfg, tri), tri)
    if cfg.associate_leftovers:
        found = assoc
        matching = replace(cfg.mvpose, affinity_normalisation=cfg.leftover_affinity)
        min_views = (max(2, min(LEFTOVER_MIN_VIEWS, len(views) - 1)) if cfg.leftover_min_views is None
                     else cfg.leftover_min_views)
        assoc, tri = step(associate_leftovers(cams, views, assoc, matching, tcfg, cfg.leftover_duplicate_mm,
                                              min_views, tri), tri)
        if assoc is not found:  # the new people, checked and completed as the others were
            assoc, tri = step(drop_unused_views(assoc, tri), tri)
            assoc, tri = step(drop_inconsistent_pairs(cams, views, assoc, tri, tcfg), tri)
            if cfg.attach_unassociated and tri.num_people:
                assoc, tri = step(attach_unassociated_detections(cams, views, assoc, tcfg, tri), tri)
    if tri.num_people == 0:
        return FramePrediction.empty(frame_index, len(views))
    before_view_test = assoc
    while True:  # one view per person per call, until every view fits; then the split people merged
        refined = drop_outlier_views(cams, views, assoc, tcfg, tri)
        if refined is assoc:
            # the view test (and drop_unused_views after the left-overs) takes views from people: copies of
            # one person that shared a camera only through a wrong detection there are then without a
            # common camera, and the merge before did not see them (a 31-camera dome of 20 people: one
            # person as three people of 5-7 views, 15-35 mm apart); the merged person is tested again
            refined = merge_split_people(cams, views, assoc, tcfg, tri)
            if refined is assoc:
                break
        assoc, tri = step(refined, tri)
    if assoc is not before_view_test:
        if cfg.attach_unassociated:  # the detections the view test freed, to the people they match
            assoc, tri = step(attach_unassociated_detections(cams, views, assoc, tcfg, tri), tri)
        assoc, tri = step(drop_inconsistent_pairs(cams, views, assoc, tri, tcfg), tri)  # people left with two views
    assoc, tri = step(drop_unseen_pairs(cams, views, assoc, tri, tcfg), tri)
    if tri.num_people == 0:
        return FramePrediction.empty(frame_index, len(views))
    conf = np.where(tri.valid, tri.joint_conf, 0.0)

    def retriangulate(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        new = retriangulate_without_worst_view(cams, views, assoc, tri, joints, tcfg)
        return new.poses, np.where(new.valid, new.joint_conf, 0.0)

    poses, conf, keep, _ = filter_skeletons(tri.poses, conf, cfg.anatomy,
                                            retriangulate if cfg.anatomy_retriangulate else None)
    if not cfg.drop_implausible:
        keep = np.ones_like(keep)
    valid = conf > 0
    det = gather_person_detections(views, assoc, poses.shape[1])
    poses, completed = complete_single_view_joints(cams, det, poses, valid, impute_missing_joints(poses, valid),
                                                   cfg.completion, eligible=~tri.valid)
    return _prediction(replace(tri, poses=poses), conf, keep, assoc, views, frame_index, completed)


def oracle_method(cfg: PipelineConfig) -> Method:
    """ORACLE reference (evaluation only): GT association + plain weighted DLT, no anatomy filter.

    Raises :class:`DisposeInputError` on a frame without ground truth.
    """
    warned: set[int] = set()

    def predict(frame: Frame) -> FramePrediction:
        warn_if_one_camera(check_frame(frame).num_views, warned)  # the other methods check it in without_duplicates
        with torch_threads(cfg.torch_threads):
            assoc = oracle_association(frame, cfg.oracle)
            tri = triangulate_people(frame.cameras, frame.views, assoc, cfg.oracle.triangulation)
        if tri.num_people == 0:
            return FramePrediction.empty(frame.index, frame.num_views)
        conf = np.where(tri.valid, np.maximum(tri.joint_conf, np.finfo(float).tiny), 0.0)
        return _prediction(tri, conf, np.ones(tri.num_people, bool), assoc, frame.views, frame.index)
    return predict


# ours: COMPOSE's integer program grows fast with the cameras (docs/benchmarks.md, `dispose bench solvers`:
# 1.9 s/frame at 8 cameras x 4 people, 13 s at 8 x 10 on this project's CPU); from this many cameras on, a
# warning says so once per rig size
COMPOSE_SLOW_VIEWS = 8


def solver_method(solve: Solver, cfg: PipelineConfig, name: str = "") -> Method:
    """A method from an association solver: associate, triangulate, filter. ``name``: the solver's; for
    ``compose`` a warning says once per camera count from ``COMPOSE_SLOW_VIEWS`` cameras on that it can take
    seconds per frame."""
    warned: set[int] = set()
    slow_from_views = COMPOSE_SLOW_VIEWS if name == "compose" else None

    def predict(frame: Frame) -> FramePrediction:
        warn_if_one_camera(check_frame(frame).num_views, warned)
        if slow_from_views is not None and frame.num_views >= slow_from_views and frame.num_views not in warned:
            warned.add(frame.num_views)
            warnings.warn(f"{name} with {frame.num_views} cameras can take seconds per frame on a CPU (its integer "
                          "program grows with the cameras and people; docs/benchmarks.md): --method mvpose is "
                          "much faster there", stacklevel=2)
        frame = without_duplicates(frame, cfg.duplicates)
        with torch_threads(cfg.torch_threads):
            assoc = solve(frame.cameras, frame.views)
            return poses_from_association(frame.cameras, frame.views, assoc, cfg, frame.index)
    return predict


def make_solver(name: str, cfg: PipelineConfig = PipelineConfig()) -> Solver:
    """The association solver called ``name`` with this pipeline's solver settings."""
    return registry.make_solver(name, mvpose=cfg.mvpose)


def make_method(name: str, cfg: PipelineConfig = PipelineConfig(), checkpoint: str | Path | None = None,
                stage2_checkpoint: str | Path | None = None) -> Method:
    """The method called ``name`` (one of :data:`METHOD_NAMES`).

    Args:
        checkpoint: the Stage I checkpoint for ``dispose*``; for ``<solver>+stage2`` (no Stage I)
            the Stage II one, as ``stage2_checkpoint``; ``None`` or ``"shipped"`` = the shipped one.
        stage2_checkpoint: the Stage II checkpoint for ``dispose`` and ``<solver>+stage2``.

    A checkpoint that the method would not use is an error (never silently ignored).
    """
    checkpoint, stage2_checkpoint = _checked_checkpoints(name, checkpoint, stage2_checkpoint)
    if name in TRAINING_FREE:
        return solver_method(make_solver(name, cfg), cfg, name)
    if name in STAGE2_ON:
        from dispose.pipeline.refine import with_stage2
        from dispose.regression.refiner import make_stage2_refiner
        solver = name[: -len(STAGE2_SUFFIX)]
        base = solver_method(make_solver(solver, cfg), cfg, solver)
        return with_stage2(base, make_stage2_refiner(stage2_checkpoint or checkpoint, threads=cfg.torch_threads or None,
                                                     outlier_anchor_px=cfg.stage2_outlier_anchor_px), cfg.duplicates)
    if name in ORACLE:
        return oracle_method(cfg)
    from dispose.pipeline.learned import make_learned_method
    return make_learned_method(name, cfg, checkpoint, stage2_checkpoint)


def check_method_checkpoints(name: str, checkpoint: str | Path | None = None,
                             stage2_checkpoint: str | Path | None = None) -> None:
    """The checks of :func:`make_method` on the method and its checkpoints, and that each checkpoint
    file or folder holds whole weights of its stage (its config read: a Stage II checkpoint for Stage I
    or the reverse is refused), without building any model (a command runs it before reading its data)."""
    checkpoint, stage2_checkpoint = _checked_checkpoints(name, checkpoint, stage2_checkpoint)
    from dispose.regression.model import check_stage2_checkpoint
    if name in STAGE2_ON:
        flag = "--stage2-checkpoint" if stage2_checkpoint is not None else "--checkpoint"
        check_stage2_checkpoint(stage2_checkpoint or checkpoint, flag)
    elif name in ("dispose", "dispose-stage1"):
        from dispose.pipeline.learned import check_stage1_checkpoint
        check_stage1_checkpoint(checkpoint, "--checkpoint")  # a Stage II checkpoint is refused here
        if name == "dispose":
            check_stage2_checkpoint(stage2_checkpoint, "--stage2-checkpoint")


def _checked_checkpoints(name: str, checkpoint, stage2_checkpoint) -> tuple:
    """The method name checked, and its checkpoint arguments with "shipped" as None, checked against the
    method (:func:`_check_checkpoints`)."""
    check_choice(name, METHOD_NAMES, "--method", "method")
    checkpoint, stage2_checkpoint = (None if c == SHIPPED else c for c in (checkpoint, stage2_checkpoint))
    _check_checkpoints(name, checkpoint, stage2_checkpoint)
    return checkpoint, stage2_checkpoint


def _check_checkpoints(name: str, checkpoint, stage2_checkpoint) -> None:
    if name in TRAINING_FREE + ORACLE and (checkpoint is not None or stage2_checkpoint is not None):
        flag = "--checkpoint" if checkpoint is not None else "--stage2-checkpoint"
        raise DisposeInputError(f"method '{name}' is training-free and takes no checkpoint", field=flag,
                                fix="drop the checkpoint, or choose a learned method (dispose, dispose-stage1, "
                                    "<solver>+stage2)")
    if name == "dispose-stage1" and stage2_checkpoint is not None:
        raise DisposeInputError("method 'dispose-stage1' has no Stage II", field="--stage2-checkpoint",
                                fix="use --method dispose to refine with a Stage II checkpoint")
    if name in STAGE2_ON and checkpoint is not None and stage2_checkpoint is not None:
        raise DisposeInputError(f"method '{name}' has no Stage I checkpoint; got both --checkpoint and "
                                "--stage2-checkpoint", field="--checkpoint",
                                fix="give the Stage II checkpoint once (either flag)")
