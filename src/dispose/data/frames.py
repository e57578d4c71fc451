"""The common frame structure every dataset reader produces.

A :class:`Frame` holds, per view, either per-person 2D detections
(:class:`ViewDetections.poses`), or unassigned joint candidates with optional
part-affinity scores (:attr:`ViewDetections.candidates`), or both; the rig's
:class:`~dispose.geometry.Cameras`; optional image paths; and optional 3D ground
truth. 2D detections are always Panoptic-15 (see :mod:`dispose.data.skeletons`),
in original-image pixels; 3D ground truth is in world mm.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from dispose.data.skeletons import FACE5, JOINT_SETS
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

NUM_POSE_JOINTS = 15  # ViewDetections.poses are Panoptic-15 (dispose.data.skeletons.PANOPTIC15)


@dataclass(frozen=True)
class ViewDetections:
    """2D evidence of one view.

    Attributes:
        poses: (N, 15, 3) Panoptic-15 detections ``(x_px, y_px, score)``; a joint with
            score 0 (or a NaN / inf value, stored as 0) is missing. N may be 0.
        candidates: optional, per joint type of ``source_joint_set``, an (n_j, 3) array of
            unassigned candidates ``(x_px, y_px, score)``.
        pafs: optional part-affinity matrices, one (n_A, n_B) array per limb of
            ``source_joint_set`` (in its limb order).
        source_joint_set: the detector's joint set (``body25``, ``coco17``, ``panoptic15``).
        person_ids: optional (N,) ground-truth identity of each detection (synthetic data
            only; -1 for false positives). Never used by methods, only by association metrics.
        face: optional (N, 5, 3) face keypoints ``(x_px, y_px, score)`` of the same detections in
            :data:`~dispose.data.skeletons.FACE5` order (nose, l_eye, r_eye, l_ear, r_ear); score 0 =
            missing. Filled by readers whose detector has them (BODY25, COCO-17); None otherwise.
            Used for the standard Shelf/Campus head conversion (mid-ear), never for association.
        source_index: optional (N,) int, each detection's number in the file it was read from (COCO:
            the entry's index in the camera's JSON list; VoxelPose: its index in the key's list), kept
            when a reader drops detections (``--min-score``); None = the row order is the numbering.
            Only written to the prediction file (its ``detections``), never used by methods.
    """

    poses: np.ndarray
    candidates: tuple[np.ndarray, ...] | None = None
    pafs: tuple[np.ndarray, ...] | None = None
    source_joint_set: str = "panoptic15"
    person_ids: np.ndarray | None = None
    face: np.ndarray | None = None
    source_index: np.ndarray | None = None

    def __post_init__(self) -> None:
        """``poses`` as a float array (lists, torch tensors and integer arrays are converted; no
        detection may also be an empty array of any shape), checked to be (N, 15, 3); a joint with a
        NaN or inf value is stored as missing (0, 0, 0), as every method reads NaN."""
        poses = self.poses
        if not isinstance(poses, np.ndarray) or poses.dtype not in (np.float32, np.float64):
            fix = "give an (N, 15, 3) array of (x px, y px, score)"
            try:
                raw = np.asarray(poses.detach().cpu() if hasattr(poses, "detach") else poses)
            except (TypeError, ValueError) as e:
                raise DisposeInputError(f"poses are not numeric ({e})", field="ViewDetections.poses",
                                        fix=fix) from None
            if raw.size and raw.dtype.kind not in "iufO":  # complex, bool, strings, dates: not coordinates
                raise DisposeInputError(f"poses are {raw.dtype} values, not real numbers",
                                        field="ViewDetections.poses", fix=fix)
            try:
                poses = raw.astype(np.float64)
            except (TypeError, ValueError) as e:
                raise DisposeInputError(f"poses are not numeric ({e})", field="ViewDetections.poses",
                                        fix=fix) from None
        if poses.size == 0:
            poses = poses.reshape(0, NUM_POSE_JOINTS, 3)
        if poses.ndim != 3 or poses.shape[1:] != (NUM_POSE_JOINTS, 3):
            raise DisposeInputError(f"poses have shape {poses.shape}, expected (N, {NUM_POSE_JOINTS}, 3) Panoptic-15 "
                                    "(x px, y px, score)", field="ViewDetections.poses",
                                    fix="convert COCO-17 / BODY25 keypoints with dispose.data.skeletons.to_panoptic15")
        bad = ~np.isfinite(poses).all(axis=-1)
        if bad.any():
            poses = np.where(bad[..., None], 0.0, poses)
        if poses is not self.poses:
            object.__setattr__(self, "poses", poses)
        if self.source_joint_set not in JOINT_SETS:
            raise DisposeInputError(f"unknown source_joint_set {self.source_joint_set!r}",
                                    field="ViewDetections.source_joint_set", fix=f"use one of {sorted(JOINT_SETS)}")
        self._check_per_detection("face", (len(FACE5.joints), 3), "(x px, y px, score) face keypoints "
                                  "in FACE5 order (dispose.data.skeletons.to_face5), or None")
        self._check_per_detection("person_ids", (), "one identity per detection (-1 = false positive), or None")
        if self.source_index is not None:
            index = np.asarray(self.source_index)
            if index.shape != (poses.shape[0],) or (index.size and not np.issubdtype(index.dtype, np.integer)):
                raise DisposeInputError(f"source_index has shape {index.shape} ({index.dtype}), expected "
                                        f"({poses.shape[0]},) integers, one per detection",
                                        field="ViewDetections.source_index",
                                        fix="give each detection's number in its file, or None")
            object.__setattr__(self, "source_index", index.astype(np.int64))

    def _check_per_detection(self, name: str, row_shape: tuple[int, ...], fix: str) -> None:
        """Check that the optional field ``name`` holds one ``row_shape`` row per detection (as an array)."""
        value = getattr(self, name)
        if value is None:
            return
        try:
            array = np.asarray(value, dtype=np.float64 if row_shape else None)
        except (TypeError, ValueError) as e:
            raise DisposeInputError(f"{name} is not numeric ({e})", field=f"ViewDetections.{name}", fix=fix) from None
        expected = (self.poses.shape[0], *row_shape)
        if array.shape != expected and not (array.size == 0 and expected[0] == 0):
            raise DisposeInputError(f"{name} has shape {array.shape}, expected {expected}",
                                    field=f"ViewDetections.{name}", fix=fix)

    @property
    def detection_numbers(self) -> np.ndarray:
        """(N,) int64: each detection's number in its file (:attr:`source_index`, else the row order)."""
        return self.source_index if self.source_index is not None else np.arange(self.num_detections)

    @property
    def num_detections(self) -> int:
        return int(self.poses.shape[0])

    def take(self, rows: np.ndarray) -> "ViewDetections":
        """The detections at ``rows`` (M,) int, in that order. The per-detection fields follow (each keeps
        its file number in ``source_index``); the view's joint candidates and PAFs belong to no detection
        and are left out."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)

        def pick(a):
            return None if a is None else np.asarray(a)[rows]
        return ViewDetections(poses=self.poses[rows], source_joint_set=self.source_joint_set,
                              person_ids=pick(self.person_ids), face=pick(self.face),
                              source_index=self.detection_numbers[rows])

    @staticmethod
    def empty() -> "ViewDetections":
        return ViewDetections(poses=np.zeros((0, 15, 3)))


@dataclass(frozen=True)
class GroundTruth:
    """3D ground truth of one frame.

    Attributes:
        poses: (P, J, 3) world mm.
        visible: (P, J) bool.
        ids: (P,) int person/actor identities (stable over the sequence).
        joint_set: ``panoptic15`` or ``shelf14``.
    """

    poses: np.ndarray
    visible: np.ndarray
    ids: np.ndarray
    joint_set: str = "panoptic15"

    @property
    def num_people(self) -> int:
        return int(self.poses.shape[0])


@dataclass(frozen=True)
class Frame:
    """One synchronised multi-view frame."""

    index: int
    cameras: Cameras
    views: tuple[ViewDetections, ...]
    gt: GroundTruth | None = None
    image_paths: tuple[Path | None, ...] | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Check the types at the boundary: an integer index, :class:`Cameras`, one
        :class:`ViewDetections` per camera (a list is stored as a tuple)."""
        if isinstance(self.index, (bool, np.bool_)) or not isinstance(self.index, numbers.Integral):
            raise DisposeInputError(f"frame index {self.index!r} is not an integer", field="Frame.index",
                                    fix="number the frames with integers (e.g. the frame's position in the recording)")
        if not isinstance(self.cameras, Cameras):
            raise DisposeInputError(f"cameras is a {type(self.cameras).__name__}, not dispose.geometry.Cameras",
                                    field="Frame.cameras", fix="build them with Cameras.create(K, R, t, dist, image_size)")
        views = tuple(self.views) if isinstance(self.views, (list, tuple)) else None
        if views is None or not all(isinstance(v, ViewDetections) for v in views):
            raise DisposeInputError("views must be a tuple of ViewDetections, one per camera",
                                    field="Frame.views", fix="wrap each camera's (N, 15, 3) array: ViewDetections(poses=...)")
        if len(views) != self.cameras.num_views:
            raise DisposeInputError(f"{len(views)} views for {self.cameras.num_views} cameras", field="Frame.views",
                                    fix="give one ViewDetections per camera, in the cameras' order "
                                        "(ViewDetections.empty() for a camera without detections)")
        if views is not self.views:
            object.__setattr__(self, "views", views)

    @property
    def num_views(self) -> int:
        return len(self.views)


def index_span(frames: Sequence[Frame]) -> str:
    """``"FIRST..LAST"``: the frame indices of ``frames`` (in any order; "" for none), as messages name them."""
    if not frames:
        return ""
    indices = [f.index for f in frames]
    return f"{min(indices)}..{max(indices)}"


def check_frame(frame) -> Frame:
    """``frame`` itself when it is one :class:`Frame`; else a clear error (e.g. a list of frames given
    to a method, which takes one)."""
    if not isinstance(frame, Frame):
        raise DisposeInputError(f"expected one Frame, got {type(frame).__name__}", field="frame",
                                fix="pass one Frame per call; for several, call once per frame or use the "
                                    "method's predict_batch(frames) / dispose.pipeline.run.run_method(method, frames)")
    return frame
