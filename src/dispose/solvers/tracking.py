"""Identities across frames: each frame's 3D people continue the tracks of the frames before.

Online, in frame order, optimal within a frame: the people of a frame are matched to the tracks still
alive by the Hungarian algorithm (``scipy.optimize.linear_sum_assignment``) on the mean distance of
their joints to each track's last pose; a pair farther apart than the gate
``max_step_mm + gap_step_mm * (gap - 1)`` (``gap``: frames since the track was last seen) is not
matched. A person left without a track starts a new one; a track unseen for more than
``max_gap_frames`` frames ends. Track ids are 0, 1, ... in the order the tracks start.

There is no motion model (a track waits at its last pose): at 25-30 frames/s a walking person moves
~50 mm per frame, far under the gate, and two people are never closer than their bodies allow, so
the matching within a frame keeps them apart. Frames far apart in time (a subsampled recording) need
a wider gate, or none at all: ids across unrelated frames mean nothing.

Legend: P people of a frame, J joints. World mm.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from dispose.errors import DisposeInputError


@dataclass(frozen=True)
class TrackingConfig:
    """Parameters of :func:`track_people` (all ours)."""

    # a person continues a track when the mean joint distance to its last pose is below
    # max_step_mm + gap_step_mm * (gap - 1) mm, gap = frames since the track was last seen (1 = the frame before)
    max_step_mm: float = 400.0
    gap_step_mm: float = 100.0
    # a track unseen for more than this many frames ends (the person gets a new id when seen again)
    max_gap_frames: int = 25
    # the distance averages the joints both poses have; with fewer than this many, every joint (the
    # estimates of unseen ones included)
    min_common_joints: int = 3

    def __post_init__(self) -> None:
        if not (self.max_step_mm > 0 and self.gap_step_mm >= 0 and self.max_gap_frames >= 1
                and self.min_common_joints >= 1):
            raise DisposeInputError(f"invalid tracking settings {self}", field="TrackingConfig",
                                    fix="max_step_mm > 0, gap_step_mm >= 0, max_gap_frames >= 1, "
                                        "min_common_joints >= 1")


def pose_distances(a: np.ndarray, a_valid: np.ndarray, b: np.ndarray, b_valid: np.ndarray,
                   min_common: int) -> np.ndarray:
    """(A, B) mean distance (mm) of (A, J, 3) poses to (B, J, 3) poses over the joints both have
    (``*_valid`` (., J) bool); over every joint for pairs with fewer than ``min_common`` such joints."""
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)  # (A, B, J)
    both = a_valid[:, None] & b_valid[None]
    n = both.sum(-1)
    common = (d * both).sum(-1) / np.maximum(n, 1)
    return np.where(n >= min_common, common, d.mean(-1))


class Tracker:
    """Online tracking, one frame at a time (e.g. a live camera stream): :meth:`update` returns the track ids
    of a frame's people given the frames before it. :func:`track_people` runs it over a whole recording."""

    def __init__(self, cfg: TrackingConfig = TrackingConfig()):
        self.cfg = cfg
        self._pose: list[np.ndarray] = []  # per track, its last (J, 3) pose
        self._valid: list[np.ndarray] = []  # (J,) its measured joints
        self._frame: list[int] = []  # the frame it was last seen in

    @property
    def num_tracks(self) -> int:
        """Tracks started so far (the next new track gets this id)."""
        return len(self._frame)

    def update(self, frame: int, poses: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """(P,) int64 track ids of the people of ``frame``: poses (P, J, 3) world mm (every joint finite),
        valid (P, J) bool (the measured joints). Frames must come in increasing order."""
        f = int(frame)
        if self._frame and f <= max(self._frame):
            raise DisposeInputError(f"frame {f} comes after frame {max(self._frame)}", field="frame",
                                    fix="give the frames in increasing order (track_people sorts them)")
        p, v = np.asarray(poses, np.float64), np.asarray(valid, bool)
        cfg = self.cfg
        alive = [t for t in range(self.num_tracks) if f - self._frame[t] <= cfg.max_gap_frames]
        out = np.full(p.shape[0], -1, np.int64)
        if alive and p.shape[0]:
            d = pose_distances(p, v, np.stack([self._pose[t] for t in alive]),
                               np.stack([self._valid[t] for t in alive]), cfg.min_common_joints)
            gap = f - np.array([self._frame[t] for t in alive])
            gate = cfg.max_step_mm + cfg.gap_step_mm * (gap - 1)
            rows, cols = linear_sum_assignment(np.where(d < gate[None], d, 1e12))
            for r, c in zip(rows, cols):
                if d[r, c] < gate[c]:
                    out[r] = alive[c]
        for i in range(p.shape[0]):
            if out[i] < 0:
                out[i] = self.num_tracks
                self._pose.append(p[i])
                self._valid.append(v[i])
                self._frame.append(f)
            else:
                t = int(out[i])
                self._pose[t], self._valid[t], self._frame[t] = p[i], v[i], f
        return out


def track_people(frames: Sequence[int], poses: Sequence[np.ndarray], valid: Sequence[np.ndarray],
                 cfg: TrackingConfig = TrackingConfig()) -> list[np.ndarray]:
    """Track ids of every person of every frame (a :class:`Tracker` over the frames in increasing order).

    Args:
        frames: frame indices (distinct integers, in any order).
        poses: per frame (P, J, 3) world mm, every joint finite (unseen joints estimated).
        valid: per frame (P, J) bool, the joints that were measured (the distance prefers them).

    Returns:
        per frame, in the order given, (P,) int64 track ids.
    """
    if not (len(frames) == len(poses) == len(valid)):
        raise ValueError(f"{len(frames)} frames, {len(poses)} pose arrays, {len(valid)} masks")
    if len(set(int(f) for f in frames)) != len(frames):
        raise DisposeInputError("a frame index is given twice", field="frames", fix="one entry per frame")
    tracker = Tracker(cfg)
    ids: list[np.ndarray] = [np.zeros(0, np.int64)] * len(frames)
    for k in sorted(range(len(frames)), key=lambda k: int(frames[k])):
        ids[k] = tracker.update(int(frames[k]), poses[k], valid[k])
    return ids
