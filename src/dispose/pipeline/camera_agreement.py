"""Do the cameras of a rig agree on who is where? A check of a finished run.

For cameras a and b, count the people found with camera a whose root (mid-hip) projects inside
camera b's image, in front of it, in frames where camera b has detections: a fitting rig uses b
for nearly all of them (the association and the left-over step take every view that matches).
The share that do use b is the pair's *agreement* seen from a; a pair's agreement is the smaller
of its two directions. Measured (``docs/results.md``, "Cameras that disagree";
``python docs/scripts/camera_agreement.py``), lowest pair of each rig: 0.86-0.87 on Shelf's 301 test frames
(real detections), 0.95 on Panoptic CMU0, CMU1, CMU4, 0.94-0.97 on synthetic rigs of 3-12 cameras with up to
10 people; with the detection files of three of Shelf's cameras rotated among them 0.03-0.04 (median pair
0.13-0.24), where the unused-camera check names only one camera, and for ``mvpose`` a fitting one (the
three others make consistent ghosts among themselves).
"""
from __future__ import annotations

import warnings
from typing import NamedTuple, Sequence

import numpy as np
import torch

from dispose.data.frames import Frame
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import user_stacklevel
from dispose.pipeline.output import FramePrediction

# ours: a camera pair whose agreement (module doc) is below this disagrees (fitting rigs: >= 0.86,
# three rotated detection files: 8-9 of Shelf's 10 pairs below it)
CAMERA_AGREEMENT_RATIO = 0.5
# ours: ... counted only over at least this many person-frames, in at least CAMERA_AGREEMENT_MIN_FRAMES frames, in
# each direction it is measured in (one person hidden from a camera over a short clip is not a rig that disagrees)
CAMERA_AGREEMENT_MIN_PEOPLE = 10
CAMERA_AGREEMENT_MIN_FRAMES = 5
MAX_LISTED_PAIRS = 6  # the warning lists at most this many pairs
AGREEMENT_MAX_FRAMES = 1000  # frames examined at most (evenly spaced over the run)


class AgreementCounts(NamedTuple):
    """(V, V) counts of one rig: ``seen[a, b]`` people (person-frames) found with camera a whose triangulated
    root projects inside camera b's image (in front of it) in a frame where b has detections, ``shared[a, b]``
    those of them found with b too, ``frames[a, b]`` the frames they are in."""

    seen: np.ndarray
    shared: np.ndarray
    frames: np.ndarray


def agreement_counts(frames: Sequence[Frame], preds: Sequence[FramePrediction]
                     ) -> dict[tuple[str, ...], AgreementCounts]:
    """Per rig (camera names) its :class:`AgreementCounts`. Predictions without ``edges`` and ``detections``
    are not counted; at most :data:`AGREEMENT_MAX_FRAMES` frames, evenly spaced."""
    out: dict[tuple[str, ...], AgreementCounts] = {}
    step = max(1, -(-min(len(frames), len(preds)) // AGREEMENT_MAX_FRAMES))
    for f, p in zip(frames[::step], preds[::step]):
        used = p.views_used()
        if not p.poses.shape[0] or used is None or used.shape[1] != f.num_views:
            continue
        roots, ok = p.poses[:, PANOPTIC15.root], p.triangulated()[:, PANOPTIC15.root]
        if not ok.any():
            continue
        cams = f.cameras
        uv, depth = cams.project(torch.as_tensor(roots[ok], dtype=cams.dtype))  # (V, P', 2), (V, P')
        uv, depth = uv.cpu().numpy(), depth.cpu().numpy()
        size = cams.image_size.cpu().numpy()[:, None, :]
        has = np.array([len(v.poses) > 0 for v in f.views])
        inside = (depth > 0) & (uv >= 0).all(-1) & (uv < size).all(-1) & has[:, None]  # (V, P')
        with_cam = (used[ok] >= 0).T  # (V, P')
        V = f.num_views
        counts = out.setdefault(tuple(cams.names), AgreementCounts(*(np.zeros((V, V), np.int64) for _ in range(3))))
        here = with_cam.astype(np.int64) @ inside.T.astype(np.int64)
        counts.seen[...] += here
        counts.shared[...] += with_cam.astype(np.int64) @ (inside & with_cam).T.astype(np.int64)
        counts.frames[...] += here > 0
    return out


def pair_shares(counts: AgreementCounts, a: int, b: int) -> list[tuple[float, int]]:
    """(share, people) of each direction of the pair (a, b) measured over >= :data:`CAMERA_AGREEMENT_MIN_PEOPLE`
    person-frames in >= :data:`CAMERA_AGREEMENT_MIN_FRAMES` frames."""
    return [(counts.shared[x, y] / counts.seen[x, y], int(counts.seen[x, y])) for x, y in ((a, b), (b, a))
            if counts.seen[x, y] >= CAMERA_AGREEMENT_MIN_PEOPLE and counts.frames[x, y] >= CAMERA_AGREEMENT_MIN_FRAMES]


def disagreeing_pairs(counts: AgreementCounts) -> list[tuple[int, int, float, int]]:
    """``(a, b, agreement, people)`` of each camera pair a < b whose agreement (the smaller share of its
    directions, :func:`pair_shares`) is below :data:`CAMERA_AGREEMENT_RATIO`, lowest first; ``people``: those
    counted in the weaker direction."""
    out = []
    V = counts.seen.shape[0]
    for a in range(V):
        for b in range(a + 1, V):
            shares = pair_shares(counts, a, b)
            if shares:
                share, people = min(shares)
                if share < CAMERA_AGREEMENT_RATIO:
                    out.append((a, b, float(share), people))
    return sorted(out, key=lambda x: x[2])


def disagreeing_cameras(frames: Sequence[Frame], preds: Sequence[FramePrediction]
                        ) -> list[tuple[str, str, float, int]]:
    """``(camera a, camera b, agreement, people)`` of the pairs of :func:`disagreeing_pairs`, every rig."""
    return [(names[a], names[b], share, people) for names, counts in agreement_counts(frames, preds).items()
            for a, b, share, people in disagreeing_pairs(counts)]


def disagreement_text(pairs: Sequence[tuple[str, str, float, int]]) -> str:
    """The warning about the pairs of :func:`disagreeing_cameras`."""
    listed = ", ".join(f"{a} and {b} ({100 * s:.0f} % of {n})" for a, b, s, n in pairs[:MAX_LISTED_PAIRS])
    more = f" and {len(pairs) - MAX_LISTED_PAIRS} more pairs" if len(pairs) > MAX_LISTED_PAIRS else ""
    return (f"camera pairs that see the same place rarely see the same people there: {listed}{more} (the share of "
            "the people found with one camera of the pair, inside the other's image while it has detections, that "
            "the other camera's detections join; on fitting rigs 86 % or more). Check that every detection file is "
            "its own camera's (files swapped or renamed among cameras) and those cameras' calibrations")


def warn_disagreeing_cameras(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> None:
    """Warn (:func:`disagreement_text`) when camera pairs of the run disagree (:func:`disagreeing_cameras`)."""
    pairs = disagreeing_cameras(frames, preds)
    if pairs:
        warnings.warn(disagreement_text(pairs), stacklevel=user_stacklevel())
