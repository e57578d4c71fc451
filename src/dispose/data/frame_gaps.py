"""Frames that no detection file mentions, between frames that some file does.

A COCO results file lists detections only, so a frame in which the detector found nobody in any
camera is in no file at all (likewise a VoxelPose pickle's keys); BODY25 files have a line per frame.
A recording's prediction file should still have an entry for such a frame (no people), so that it
is a time series of every frame of the recording, as its reader expects.

The frames to fill are the indices between the first and the last mentioned frame at the files'
step: the greatest common divisor of the gaps between mentioned indices (1 for detections of every
frame of a video, 10 for detections of every tenth frame), so that frames the detector never ran on
are not reported as empty. When the indices are far sparser than any frame sequence (e.g. COCO
``image_id`` values that are image ids, not frame positions), nothing is filled.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import gcd
from typing import Iterable, Sequence

from dispose.data.frames import Frame, ViewDetections

# ours: more unmentioned frames than this per mentioned frame means the indices are not frame
# positions (e.g. COCO image ids), and no frame is filled
MAX_EMPTY_PER_FRAME = 10


@dataclass(frozen=True)
class FrameGaps:
    """The unmentioned frames of a recording.

    Attributes:
        step: the mentioned indices' step (1 when fewer than two frames).
        unmentioned: how many indices at that step between the first and the last mentioned one no
            file mentions.
        filled: whether they get frames (False when there are more than ``MAX_EMPTY_PER_FRAME`` per
            mentioned frame).
        missing: those indices when ``filled`` (else empty).
        limit: the ``max_empty_per_frame`` they were judged by.
    """

    step: int
    unmentioned: int
    filled: bool
    missing: tuple[int, ...] = ()
    limit: int = MAX_EMPTY_PER_FRAME


def index_step(indices: Iterable[int]) -> int:
    """The step of frame ``indices`` (any order, repeats allowed): the greatest common divisor of the gaps
    between the distinct ones; 1 for fewer than two."""
    mentioned = sorted({int(i) for i in indices})
    step = 0
    for a, b in zip(mentioned, mentioned[1:]):
        step = gcd(step, b - a)
    return step or 1


def frame_gaps(indices: Sequence[int], max_empty_per_frame: int = MAX_EMPTY_PER_FRAME) -> FrameGaps:
    """The gaps of the mentioned frame ``indices`` (any order, distinct integers)."""
    mentioned = sorted({int(i) for i in indices})
    if len(mentioned) < 2:
        return FrameGaps(1, 0, True, limit=max_empty_per_frame)
    step = index_step(mentioned)
    unmentioned = (mentioned[-1] - mentioned[0]) // step + 1 - len(mentioned)
    if unmentioned > max_empty_per_frame * len(mentioned):
        return FrameGaps(step, unmentioned, False, limit=max_empty_per_frame)
    have = set(mentioned)
    missing = tuple(i for i in range(mentioned[0], mentioned[-1] + 1, step) if i not in have)
    return FrameGaps(step, unmentioned, True, missing, max_empty_per_frame)


def empty_frame(index: int, like: Frame) -> Frame:
    """A frame ``index`` of ``like``'s cameras in which no camera has a detection."""
    return Frame(index, like.cameras, tuple(ViewDetections.empty() for _ in like.views))


def with_unmentioned_frames(frames: Sequence[Frame], max_empty_per_frame: int = MAX_EMPTY_PER_FRAME
                            ) -> tuple[list[Frame], FrameGaps]:
    """``frames`` in index order with an :func:`empty_frame` at every index of :func:`frame_gaps`
    (each with the cameras of the mentioned frame before it), and the gaps."""
    ordered = sorted(frames, key=lambda f: f.index)
    gaps = frame_gaps([f.index for f in ordered], max_empty_per_frame)
    if not gaps.missing:
        return ordered, gaps
    out: list[Frame] = []
    todo = iter(gaps.missing)
    pending = next(todo, None)
    for frame in ordered:
        while pending is not None and pending < frame.index:
            out.append(empty_frame(pending, out[-1]))  # the first frame is mentioned, so out is not empty
            pending = next(todo, None)
        out.append(frame)
    return out, gaps


def gaps_note(gaps: FrameGaps, num_mentioned: int) -> str | None:
    """A line for the user about the unmentioned frames (None when there are none)."""
    if not gaps.filled:
        return (f"the detection files' {num_mentioned} frame indices leave {gaps.unmentioned} frames between them "
                f"unmentioned (more than {gaps.limit} per mentioned frame: image ids rather than frame "
                "positions?); only the frames they mention get entries")
    if not gaps.missing:
        return None
    every = "" if gaps.step == 1 else f" (at the files' step of {gaps.step} frames)"
    n = len(gaps.missing)
    return (f"{n} frame{'' if n == 1 else 's'} between the first and the last with detections{every} "
            f"{'is' if n == 1 else 'are'} in no detection file (nobody detected): written without people")
