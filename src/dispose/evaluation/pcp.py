"""Shelf / Campus PCP (percentage of correct parts), VoxelPose-family protocol.

Per (frame, GT actor): the predicted pose (converted to 14 joints, see
:mod:`dispose.evaluation.joints14`) with the smallest MPJPE over all 14 joints is
taken; there is no one-to-one constraint and no score (one prediction may serve
several actors; false positives cost nothing). A frame with no prediction counts
all 10 parts of every actor as wrong (release / mvpose behaviour; VoxelPose
crashes there and SelfPose3d skips the frame).

The 10 parts (``PCP_PARTS``) are 9 limbs plus the torso (mid-hip -> bottom-head,
mid-hip = mean of joints 2 and 3 on both prediction and GT). A part (s, e) is
correct if ``(|s_pred - s| + |e_pred - e|) / 2 <= alpha * |s - e|`` with the GT
length and alpha = 0.5. Per-actor PCP = correct parts / all parts over the frames
where the actor is present; the average is over actors 1..3 (ids 0..2); Shelf's
actor 4 (id 3) is reported but not averaged.

Dimension legend: K predictions, A GT actors of a frame. Units: mm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dispose.checks import check_choice, check_shape
from dispose.errors import DisposeInputError
from dispose.evaluation.joints14 import (CONVENTIONS, DATASETS, HEAD_CONSTANTS, TOP_HEAD, HeadConstants,
                                         coco17_to_14, panoptic15_face_to_14, panoptic15_to_14, release_shelf_base,
                                         release_shelf_top_head)
from dispose.evaluation.pose_metrics import json_float

# (name, start joint, end joint) over SHELF14; VoxelPose shelf.py `limbs` (the torso, index 9, is special)
PCP_LIMBS: tuple[tuple[str, int, int], ...] = (
    ("r_lower_leg", 0, 1), ("r_upper_leg", 1, 2), ("l_upper_leg", 3, 4), ("l_lower_leg", 4, 5),
    ("r_lower_arm", 6, 7), ("r_upper_arm", 7, 8), ("l_upper_arm", 9, 10), ("l_lower_arm", 10, 11),
    ("head", 12, 13))
TORSO_HIPS, TORSO_TOP = (2, 3), 12  # VoxelPose shelf.py: pred_hip = (pred[2] + pred[3]) / 2 -> joint 12
PCP_PARTS: tuple[str, ...] = tuple(name for name, _, _ in PCP_LIMBS) + ("torso",)
NUM_PARTS = len(PCP_PARTS)
# VoxelPose shelf.py `bone_group`; release pcp_metrics.py `bone_groups`
BONE_GROUPS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("Head", (8,)), ("Torso", (9,)), ("Upper arms", (5, 6)), ("Lower arms", (4, 7)),
    ("Upper legs", (1, 2)), ("Lower legs", (0, 3)))


@dataclass(frozen=True)
class PcpConfig:
    """Constants of the PCP protocol."""

    # Belagiannis et al. 2014; VoxelPose shelf.py / release pcp_metrics.py `alpha = 0.5`
    alpha: float = 0.5
    # VoxelPose `evaluate(preds, recall_threshold=500)`; strict `min_mpjpe < 500`
    recall_threshold_mm: float = 500.0
    # Release quirk (only head_convention="dispose_release" on Shelf): the nearest prediction is chosen, and
    # Recall@500 measured, on poses whose top-head is still at the origin (the actor-specific top-head is
    # added after matching). The choice of prediction is unaffected (a constant term); the Recall@500
    # distance is not. False matches on the actor-adjusted poses instead.
    release_shelf_zero_top_head_match: bool = True


def part_endpoints(poses14: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points (*, 10, 3) of the 10 PCP parts of (*, 14, 3) poses."""
    starts = [poses14[..., s, :] for _, s, _ in PCP_LIMBS]
    ends = [poses14[..., e, :] for _, _, e in PCP_LIMBS]
    starts.append(poses14[..., list(TORSO_HIPS), :].mean(axis=-2))
    ends.append(poses14[..., TORSO_TOP, :])
    return np.stack(starts, axis=-2), np.stack(ends, axis=-2)


def correct_parts(pred14, gt14, alpha: float = 0.5) -> np.ndarray:
    """(*, 10) bool: part correct iff mean endpoint error <= alpha x GT part length. Inputs (*, 14, 3) mm."""
    ps, pe = part_endpoints(np.asarray(pred14, dtype=np.float64))
    gs, ge = part_endpoints(np.asarray(gt14, dtype=np.float64))
    err = (np.linalg.norm(ps - gs, axis=-1) + np.linalg.norm(pe - ge, axis=-1)) / 2.0
    return err <= alpha * np.linalg.norm(gs - ge, axis=-1)


def mpjpe14(pred14: np.ndarray, gt14: np.ndarray) -> np.ndarray:
    """(K,) unweighted MPJPE over all 14 joints between (K, 14, 3) predictions and one (14, 3) GT."""
    return np.linalg.norm(pred14 - gt14[None], axis=-1).mean(axis=-1)


@dataclass(frozen=True)
class PcpResult:
    """PCP results; all PCP values are fractions in [0, 1].

    Attributes:
        dataset, head_convention: what was evaluated.
        actor_ids: 0-based GT actor ids seen (actor k of the paper = id k - 1).
        actor_pcp: id -> PCP over all its (frame, actor) instances.
        average: mean of ``actor_pcp`` over ids 0 .. num_actors_in_average - 1 that were seen.
        part_pcp: id -> 10 per-part PCPs (order ``PCP_PARTS``).
        bone_group_pcp: group -> per-actor group PCP averaged over the averaged actors (release).
        recall500: share of (frame, actor) instances of the averaged actors whose nearest
            prediction has MPJPE < 500 mm (release counts only those actors).
        recall500_all_actors: the same over every actor (VoxelPose counts Shelf's actor 4 too).
        num_instances: id -> number of (frame, actor) instances.
        num_actors_in_average: how many leading ids are averaged.
    """

    dataset: str
    head_convention: str
    actor_ids: tuple[int, ...]
    actor_pcp: dict[int, float]
    average: float
    part_pcp: dict[int, tuple[float, ...]]
    bone_group_pcp: dict[str, float]
    recall500: float
    recall500_all_actors: float
    num_instances: dict[int, int]
    num_actors_in_average: int

    def to_json_dict(self) -> dict:
        """Plain JSON-safe dict (actor ids as strings, non-finite numbers as ``None``)."""
        return {"dataset": self.dataset, "head_convention": self.head_convention,
                "actor_ids": list(self.actor_ids),
                "actor_pcp": {str(k): json_float(v) for k, v in self.actor_pcp.items()},
                "average": json_float(self.average),
                "part_pcp": {str(k): dict(zip(PCP_PARTS, map(json_float, v))) for k, v in self.part_pcp.items()},
                "bone_group_pcp": {k: json_float(v) for k, v in self.bone_group_pcp.items()},
                "recall500": json_float(self.recall500),
                "recall500_all_actors": json_float(self.recall500_all_actors),
                "num_instances": {str(k): v for k, v in self.num_instances.items()},
                "num_actors_in_average": self.num_actors_in_average}


class _ActorStats:
    def __init__(self) -> None:
        self.correct = np.zeros(NUM_PARTS, dtype=np.int64)
        self.instances = 0
        self.matched = 0


class PcpEvaluator:
    """Accumulates Shelf/Campus frames and computes :class:`PcpResult`.

    Args:
        num_actors_in_average: the average is over ids 0..n-1 (3 for Shelf and Campus).
        head_convention: ``"voxelpose"``, ``"selfpose3d"`` or ``"dispose_release"`` (see joints14).
        dataset: ``"shelf"`` or ``"campus"`` (selects the head formula).
        config: :class:`PcpConfig`.
        constants: head-synthesis constants.
    """

    def __init__(self, num_actors_in_average: int = 3, head_convention: str = "voxelpose", dataset: str = "shelf",
                 config: PcpConfig = PcpConfig(), constants: HeadConstants = HEAD_CONSTANTS) -> None:
        self.head_convention = check_choice(head_convention, CONVENTIONS, "head_convention")
        self.dataset = check_choice(dataset, DATASETS, "dataset")
        if num_actors_in_average < 1:
            raise DisposeInputError(f"num_actors_in_average must be >= 1, got {num_actors_in_average}",
                                    field="num_actors_in_average", fix="use 3 for Shelf and Campus")
        self.num_actors_in_average = int(num_actors_in_average)
        self.config = config
        self.constants = constants
        self._stats: dict[int, _ActorStats] = {}

    def _release_shelf(self, pred: np.ndarray) -> bool:
        return self.head_convention == "dispose_release" and self.dataset == "shelf" and pred.shape[1] == 15

    def _convert(self, pred: np.ndarray, face: np.ndarray | None = None,
                 face_valid: np.ndarray | None = None) -> np.ndarray:
        if pred.shape[1] == 14:
            return pred
        if pred.shape[1] == 17:
            if self.head_convention == "dispose_release":
                raise DisposeInputError("the dispose_release head convention needs Panoptic-15 predictions",
                                        field="pred_poses", fix="use head_convention='voxelpose' for COCO-17")
            return coco17_to_14(pred, self.dataset, self.head_convention, self.constants)
        if face is not None and self.head_convention != "dispose_release":
            return panoptic15_face_to_14(pred, face, face_valid, self.dataset, self.head_convention, self.constants)
        return panoptic15_to_14(pred, self.dataset, self.head_convention, None, self.constants)

    def add_frame(self, pred_poses, gt14, gt_ids, pred_valid=None, pred_face=None, pred_face_valid=None) -> None:
        """Add one frame.

        Args:
            pred_poses: (K, J, 3) mm with J = 15 (Panoptic-15), 17 (COCO-17) or 14 (already converted).
                Every slot is a candidate (no score filter, as the release); K may be 0.
            gt14: (A, 14, 3) GT of the actors present in this frame, mm (skip empty actor entries).
            gt_ids: (A,) 0-based GT actor ids (actor 1 = id 0), unique within the frame.
            pred_valid: optional (K,) bool; only True slots are candidates (VoxelPose's validity flag).
            pred_face: optional (K, 5, 3) mm FACE5 keypoints of Panoptic-15 predictions (nose, eyes,
                ears); with them the standard conventions use the mid-ear as COCO-17 predictions do
                (:func:`~dispose.evaluation.joints14.panoptic15_face_to_14`). The release convention
                ignores them.
            pred_face_valid: (K, 5) bool, required with ``pred_face``.
        """
        dims: dict[str, int] = {}
        gt = np.asarray(gt14, dtype=np.float64)
        ids = np.asarray(gt_ids).reshape(-1)
        if gt.size == 0:
            return
        check_shape(gt, "A 14 3", dims, "gt14")
        check_shape(ids, "A", dims, "gt_ids")
        if not np.issubdtype(ids.dtype, np.integer) or np.any(ids < 0) or len(np.unique(ids)) != len(ids):
            raise DisposeInputError(f"gt_ids must be unique non-negative integers, got {ids.tolist()}",
                                    field="gt_ids", fix="pass the 0-based actor index of each GT pose")
        if not np.all(np.isfinite(gt)):
            raise DisposeInputError("GT has NaN or inf coordinates", field="gt14",
                                    fix="leave out actors whose entry is empty in this frame")
        pred = np.asarray(pred_poses, dtype=np.float64)
        if pred.size == 0:
            pred = pred.reshape(0, 14, 3)
        check_shape(pred, "K J 3", dims, "pred_poses")
        if dims["J"] not in (14, 15, 17):
            raise DisposeInputError(f"pred_poses has {dims['J']} joints", field="pred_poses",
                                    fix="pass Panoptic-15, COCO-17 or 14-joint Shelf/Campus poses")
        face = face_valid = None
        if pred_face is not None and len(pred) > 0:
            if dims["J"] != 15 or pred_face_valid is None:
                raise DisposeInputError("pred_face needs Panoptic-15 pred_poses and pred_face_valid", field="pred_face",
                                        fix="pass (K, 15, 3) poses with (K, 5, 3) face and (K, 5) face_valid")
            face = np.asarray(pred_face, dtype=np.float64)
            face_valid = np.asarray(pred_face_valid, dtype=bool)
            check_shape(face, "K 5 3", dims, "pred_face")
            check_shape(face_valid, "K 5", dims, "pred_face_valid")
            face_valid = face_valid & np.isfinite(face).all(-1)  # a NaN face point counts as missing
            face = np.where(face_valid[..., None], face, 0.0)
        if pred_valid is not None:
            pred_valid = np.asarray(pred_valid, dtype=bool)
            check_shape(pred_valid, "K", dims, "pred_valid")
            pred = pred[pred_valid]
            if face is not None:
                face, face_valid = face[pred_valid], face_valid[pred_valid]
        if not np.all(np.isfinite(pred)):
            raise DisposeInputError("a candidate prediction has NaN or inf coordinates", field="pred_poses",
                                    fix="mark such slots with pred_valid=False")
        converted = None if len(pred) == 0 or self._release_shelf(pred) else self._convert(pred, face, face_valid)
        for actor, gt_pose in zip(ids.tolist(), gt):
            self._add_actor(actor, gt_pose, pred, converted)

    def _add_actor(self, actor: int, gt_pose: np.ndarray, pred: np.ndarray, converted: np.ndarray | None) -> None:
        stats = self._stats.setdefault(actor, _ActorStats())
        stats.instances += 1
        if len(pred) == 0:  # all 10 parts wrong, recall miss
            return
        if converted is None:  # release Shelf: the top-head depends on this GT actor
            base = release_shelf_base(pred, self.constants)
            scored = base.poses14.copy()
            scored[:, TOP_HEAD] = release_shelf_top_head(base.bottom, base.face_dir, actor, self.constants)
            matched_on = base.poses14 if self.config.release_shelf_zero_top_head_match else scored
        else:
            scored = matched_on = converted
        dist = mpjpe14(matched_on, gt_pose)
        best = int(np.argmin(dist))
        stats.matched += int(dist[best] < self.config.recall_threshold_mm)
        stats.correct += correct_parts(scored[best], gt_pose, self.config.alpha)

    def result(self) -> PcpResult:
        ids = tuple(sorted(self._stats))
        actor_pcp, part_pcp, counts = {}, {}, {}
        for a in ids:
            s = self._stats[a]
            actor_pcp[a] = s.correct.sum() / (NUM_PARTS * s.instances)
            part_pcp[a] = tuple(float(x) for x in s.correct / s.instances)
            counts[a] = s.instances
        averaged = [a for a in ids if a < self.num_actors_in_average]
        average = float(np.mean([actor_pcp[a] for a in averaged])) if averaged else math.nan
        groups = {name: (float(np.mean([np.mean([part_pcp[a][p] for p in parts]) for a in averaged]))
                         if averaged else math.nan) for name, parts in BONE_GROUPS}

        def recall(actors):
            n = sum(self._stats[a].instances for a in actors)
            return sum(self._stats[a].matched for a in actors) / n if n else math.nan

        return PcpResult(dataset=self.dataset, head_convention=self.head_convention, actor_ids=ids,
                         actor_pcp={a: float(v) for a, v in actor_pcp.items()}, average=average,
                         part_pcp=part_pcp, bone_group_pcp=groups, recall500=recall(averaged),
                         recall500_all_actors=recall(ids), num_instances=counts,
                         num_actors_in_average=self.num_actors_in_average)


@dataclass(frozen=True)
class PcpBothResult:
    """PCP under the standard VoxelPose head conversion and under the release's (actor-id) conversion."""

    voxelpose: PcpResult
    dispose_release: PcpResult

    def to_json_dict(self) -> dict:
        return {"voxelpose": self.voxelpose.to_json_dict(), "dispose_release": self.dispose_release.to_json_dict()}


class DualPcpEvaluator:
    """Evaluates both head conventions in one pass (report both for comparability)."""

    def __init__(self, num_actors_in_average: int = 3, dataset: str = "shelf", config: PcpConfig = PcpConfig(),
                 constants: HeadConstants = HEAD_CONSTANTS) -> None:
        self.voxelpose = PcpEvaluator(num_actors_in_average, "voxelpose", dataset, config, constants)
        self.dispose_release = PcpEvaluator(num_actors_in_average, "dispose_release", dataset, config, constants)

    def add_frame(self, pred_poses15, gt14, gt_ids, pred_valid=None, pred_face=None, pred_face_valid=None) -> None:
        """Same arguments as :meth:`PcpEvaluator.add_frame`; predictions must be Panoptic-15 (K, 15, 3).

        ``pred_face`` / ``pred_face_valid`` are used by the standard convention only.
        """
        self.voxelpose.add_frame(pred_poses15, gt14, gt_ids, pred_valid, pred_face, pred_face_valid)
        self.dispose_release.add_frame(pred_poses15, gt14, gt_ids, pred_valid)

    def result(self) -> PcpBothResult:
        return PcpBothResult(self.voxelpose.result(), self.dispose_release.result())
