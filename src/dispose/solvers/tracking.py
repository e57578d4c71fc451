"""Identities across frames: each frame's 3D people continue the tracks of the frames before.

Online, in frame order, optimal within a frame: the people of a frame are matched to the tracks still
alive by the Hungarian algorithm (``scipy.optimize.linear_sum_assignment``) on the mean distance of
their joints to each track's last pose, or to that pose moved on by the track's velocity (whichever is
nearer: a person who walked on while missed, or one who stopped); a pair farther apart than the gate
``max_step_mm + gap_step_mm * (gap - 1)`` (``gap``: frames since the track was last seen) is not
matched. The tracks seen most recently are matched first (a matching cascade, as DeepSORT's): a person
tracked in the frame before keeps its track, even when it passes the last place of someone unseen for a
while, unless an older track is ``older_nearer_ratio`` times nearer (a one-frame outlier pose must not take
the person over). A person left without a track starts a new one; a track unseen for more than ``max_gap_frames``
frames ends. Track ids are 0, 1, ... in the order the tracks start.

At 25-30 frames/s a walking person moves ~50 mm per frame, far under the gate, and two people are never
closer than their bodies allow, so the matching keeps them apart. Frames far apart in time (a subsampled
recording) need a wider gate, or none at all: ids across unrelated frames mean nothing.

Legend: P people of a frame, J joints, T tracks alive. World mm.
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
    # a track's velocity (mm per frame, of its measured joints) is this mix of its last step and its
    # velocity before (1 = the last step only); 0 = no motion model (a track waits at its last pose)
    velocity_smoothing: float = 0.5
    # match the tracks seen most recently first (the cascade); False = all alive tracks at once
    recent_first: bool = True
    # in the cascade, a person this many times nearer to an older track than to a recent one waits for the
    # older track's turn: a one-frame outlier pose (a 40 cm jump and back on Shelf, frame 483) must not hand the
    # person on to the track it started; 0 = no such test
    older_nearer_ratio: float = 2.0

    def __post_init__(self) -> None:
        if not (self.max_step_mm > 0 and self.gap_step_mm >= 0 and self.max_gap_frames >= 1
                and self.min_common_joints >= 1 and 0 <= self.velocity_smoothing <= 1
                and self.older_nearer_ratio >= 0):
            raise DisposeInputError(f"invalid tracking settings {self}", field="TrackingConfig",
                                    fix="max_step_mm > 0, gap_step_mm >= 0, max_gap_frames >= 1, "
                                        "min_common_joints >= 1, 0 <= velocity_smoothing <= 1, "
                                        "older_nearer_ratio >= 0")


def pose_distances(a: np.ndarray, a_valid: np.ndarray, b: np.ndarray, b_valid: np.ndarray,
                   min_common: int) -> np.ndarray:
    """(A, B) mean distance (mm) of (A, J, 3) poses to (B, J, 3) poses over the joints both have
    (``*_valid`` (., J) bool); over every joint for pairs with fewer than ``min_common`` such joints.
    Non-finite joints count as neither (a pair without any finite joint in common is ``inf`` apart)."""
    a_ok, b_ok = np.isfinite(a).all(-1), np.isfinite(b).all(-1)
    d = np.linalg.norm(np.where(a_ok[..., None], a, 0.0)[:, None] - np.where(b_ok[..., None], b, 0.0)[None], axis=-1)
    finite = a_ok[:, None] & b_ok[None]  # (A, B, J)
    both = finite & a_valid[:, None] & b_valid[None]
    n, m = both.sum(-1), finite.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        common = np.where(both, d, 0.0).sum(-1) / n
        every = np.where(finite, d, 0.0).sum(-1) / m
    return np.where(n >= min_common, common, np.where(m > 0, every, np.inf))


# the cost of an excluded pair in the Hungarian matching (any finite cost above every real one)
EXCLUDED_COST = 1e12


def gated_matches(cost: np.ndarray, allowed: np.ndarray) -> list[tuple[int, int]]:
    """The (row, column) pairs of a minimum-cost one-to-one matching (Hungarian,
    ``scipy.optimize.linear_sum_assignment``) of a (R, C) ``cost`` among the ``allowed`` (R, C) pairs only."""
    if not cost.size:
        return []
    rows, cols = linear_sum_assignment(np.where(allowed, cost, EXCLUDED_COST))
    return [(int(r), int(c)) for r, c in zip(rows, cols) if allowed[r, c]]


def _frame_number(frame, what: str = "frame") -> int:
    if isinstance(frame, (bool, np.bool_)) or not isinstance(frame, (int, np.integer)):
        raise DisposeInputError(f"{what} index {frame!r} is not an integer", field=what,
                                fix="number the frames with integers (their position in the recording)")
    return int(frame)


def _step(new: np.ndarray, new_valid: np.ndarray, old: np.ndarray, old_valid: np.ndarray) -> np.ndarray:
    """(3,) mean displacement (mm) from pose ``old`` to ``new`` (J, 3) over the finite joints both measured
    (zero when none)."""
    both = new_valid & old_valid & np.isfinite(new).all(-1) & np.isfinite(old).all(-1)
    return (new[both] - old[both]).mean(0) if both.any() else np.zeros(3)


class Tracker:
    """Online tracking, one frame at a time (e.g. a live camera stream): :meth:`update` returns the track ids
    of a frame's people given the frames before it. :func:`track_people` runs it over a whole recording.
    Tracks unseen for more than ``max_gap_frames`` are dropped, so the cost of a frame does not grow with
    the recording's length."""

    def __init__(self, cfg: TrackingConfig = TrackingConfig()):
        self.cfg = cfg
        # track -> its last pose (J, 3), that pose's measured joints (J,), its frame, its velocity (3,) mm/frame
        self._alive: dict[int, tuple[np.ndarray, np.ndarray, int, np.ndarray]] = {}
        self._next = 0  # the id of the next new track
        self._last: int | None = None  # the last frame given

    @property
    def num_tracks(self) -> int:
        """Tracks started so far (the next new track gets this id)."""
        return self._next

    def update(self, frame: int, poses: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """(P,) int64 track ids of the people of ``frame``: poses (P, J, 3) world mm, valid (P, J) bool (the
        measured joints; None = all). Frames must come in increasing order."""
        f = _frame_number(frame)
        if self._last is not None and f <= self._last:
            raise DisposeInputError(f"frame {f} comes after frame {self._last}", field="frame",
                                    fix="give the frames in increasing order (track_people sorts them)")
        p = np.asarray(poses, np.float64)
        if p.size == 0:  # nobody in this frame ([] or a (0, J, 3) array)
            self._last = f
            return np.zeros(0, np.int64)
        v = np.ones(p.shape[:2], bool) if valid is None else np.asarray(valid, bool)
        joints = next(iter(self._alive.values()))[0].shape[0] if self._alive else p.shape[1] if p.ndim == 3 else 0
        if p.ndim != 3 or p.shape[-1] != 3 or v.shape != p.shape[:2] or p.shape[1] != joints:
            raise DisposeInputError(f"frame {f}: poses {p.shape} and valid {v.shape}"
                                    + (f" (the tracks have {joints} joints)" if self._alive else ""), field="poses",
                                    fix="poses (P, J, 3) mm and valid (P, J) bool of the same P, and the same J in "
                                        "every frame")
        self._last = f  # the frame is valid: the tracker's state changes from here on
        cfg = self.cfg
        self._alive = {t: a for t, a in self._alive.items() if f - a[2] <= cfg.max_gap_frames}
        out = np.full(p.shape[0], -1, np.int64)
        alive = list(self._alive)
        if alive:
            last_pose, last_valid, last_frame, velocity = (np.stack(x) for x in zip(*(self._alive[t] for t in alive)))
            gap = f - last_frame  # (T,)
            moved = last_pose + (velocity * gap[:, None])[:, None, :]  # where each track's motion brings it
            # to the last poses and to the moved ones in one call (each pair's distance is computed alone)
            both = pose_distances(p, v, np.concatenate([last_pose, moved]), np.concatenate([last_valid, last_valid]),
                                  cfg.min_common_joints)
            d = np.minimum(both[:, :len(alive)], both[:, len(alive):])
            allowed = d < (cfg.max_step_mm + cfg.gap_step_mm * (gap - 1))[None]
            levels = np.unique(gap) if cfg.recent_first else [None]
            for level in levels:  # the tracks seen most recently first
                open_rows = out < 0
                these = (gap == level) if level is not None else np.ones(len(alive), bool)
                ok = allowed & open_rows[:, None] & these[None]
                if level is not None and cfg.older_nearer_ratio > 0:
                    older = np.where(allowed & (gap > level)[None], d, np.inf).min(1)  # (P,) nearest older track
                    ok &= ~(older[:, None] * cfg.older_nearer_ratio < d)
                for r, c in gated_matches(d, ok):
                    out[r] = alive[c]
        for i in range(p.shape[0]):
            if out[i] < 0:
                out[i], self._next = self._next, self._next + 1
                self._alive[int(out[i])] = (p[i], v[i], f, np.zeros(3))
                continue
            old_pose, old_valid, old_frame, old_velocity = self._alive[int(out[i])]
            step = _step(p[i], v[i], old_pose, old_valid) / (f - old_frame)
            a = cfg.velocity_smoothing
            self._alive[int(out[i])] = (p[i], v[i], f, a * step + (1 - a) * old_velocity)
        return out


def track_people(frames: Sequence[int], poses: Sequence[np.ndarray], valid: Sequence[np.ndarray | None],
                 cfg: TrackingConfig = TrackingConfig()) -> list[np.ndarray]:
    """Track ids of every person of every frame (a :class:`Tracker` over the frames in increasing order).

    Args:
        frames: frame indices (distinct integers, in any order).
        poses: per frame (P, J, 3) world mm (unseen joints estimated, or NaN).
        valid: per frame (P, J) bool, the joints that were measured (the distance prefers them), or None (all).

    Returns:
        per frame, in the order given, (P,) int64 track ids.
    """
    if not (len(frames) == len(poses) == len(valid)):
        raise ValueError(f"{len(frames)} frames, {len(poses)} pose arrays, {len(valid)} masks")
    numbers = [_frame_number(f) for f in frames]
    if len(set(numbers)) != len(numbers):
        raise DisposeInputError("a frame index is given twice", field="frames", fix="one entry per frame")
    tracker = Tracker(cfg)
    ids: list[np.ndarray] = [np.zeros(0, np.int64)] * len(frames)
    for k in sorted(range(len(frames)), key=lambda k: numbers[k]):
        ids[k] = tracker.update(numbers[k], poses[k], valid[k])
    return ids
