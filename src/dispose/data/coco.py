"""COCO keypoint result files: one JSON per camera, converted to Panoptic-15 detections.

Layout: a directory with one file per camera, named after it (``00_03.json``,
``0.json``), each a COCO *results* list::

    [{"image_id": <frame index>, "category_id": 1, "keypoints": [x1, y1, s1, ... x17, y17, s17],
      "score": <detection score>}, ...]

Keypoints are COCO-17 in original-image pixels with per-keypoint scores. Entries
with a ``category_id`` other than 1 (person) are skipped.
"""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from dispose.checks import number_array
from dispose.data.frames import ViewDetections
from dispose.data.skeletons import COCO17, to_face5, to_panoptic15
from dispose.errors import DisposeInputError
from dispose.fileio import read_json

PERSON_CATEGORY = 1  # COCO category id of "person"
KEYPOINT_LENGTH = COCO17.num_joints * 3  # 51
# ours (head_spreads): COCO-17's first five keypoints are the head's (nose, eyes, ears); their largest distance over
# the diagonal of the keypoints' box, for detections with >= HEAD_CHECK_MIN_JOINTS joints: a median of 0.13 (at
# most 0.25) on Panoptic's projected ground truth, 0.55 for the same people written in Human3.6M order; a file
# whose median exceeds HEAD_SPREAD_LIMIT over >= HEAD_CHECK_MIN_DETECTIONS detections is in another joint order
HEAD_SPREAD_LIMIT = 0.35
HEAD_CHECK_MIN_JOINTS = 12
HEAD_CHECK_MIN_DETECTIONS = 10
HEAD = slice(0, 5)


def _camera_file(directory: Path, name: str) -> Path:
    path = directory / f"{name}.json"
    if not path.is_file():
        present = sorted(p.stem for p in directory.glob("*.json"))
        raise DisposeInputError(f"no detections for camera '{name}' (found {present})", file=path,
                                field="camera_names", fix="name one JSON file per camera after the camera")
    return path


def _frame_index(value, path: Path, n: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value != int(value) or value < 0:
        raise DisposeInputError(f"image_id must be a non-negative integer frame index, got {value!r}", file=path,
                                field=f"[{n}].image_id", fix="set image_id to the frame index")
    return int(value)


# the keys of a COCO keypoint result (cocodataset.org "results format"), and those common tools add
COCO_RESULT_KEYS = frozenset({"image_id", "category_id", "keypoints", "score", "bbox", "area", "id", "track_id",
                              "iscrowd", "num_keypoints", "box_score", "keypoint_scores"})


def head_spreads(joints: np.ndarray) -> np.ndarray:
    """(N, 17, 3) COCO-17 keypoints -> (N,) the head keypoints' largest distance over the scored keypoints' box
    diagonal; NaN for detections with fewer than :data:`HEAD_CHECK_MIN_JOINTS` scored joints, not all five
    head ones scored, or a box of no size (one call per file: per detection it doubled the reading time)."""
    seen = joints[..., 2] > 0
    xy = joints[..., :2]
    lo = np.where(seen[..., None], xy, np.inf).min(1)
    hi = np.where(seen[..., None], xy, -np.inf).max(1)
    counted = (seen.sum(1) >= HEAD_CHECK_MIN_JOINTS) & seen[:, HEAD].all(1)
    diag = np.where(counted, np.linalg.norm(np.where(counted[:, None], hi - lo, 0.0), axis=-1), 0.0)
    head = xy[:, HEAD]
    spread = np.linalg.norm(head[:, :, None] - head[:, None], axis=-1).max((1, 2))
    return np.where(counted & (diag > 0), spread / np.where(diag > 0, diag, 1.0), np.nan)


@dataclass
class _CameraEntries:
    """The person entries of one camera's file, in file order (what :func:`_read_camera` gives)."""

    numbers: np.ndarray  # (M,) int64 each entry's index in the file's list
    frames: np.ndarray  # (M,) each entry's frame (int64; object for indices beyond int64)
    joints: np.ndarray  # (M, 17, 3) COCO-17 keypoints, non-finite and (0, 0)-with-a-score ones set missing
    kept: np.ndarray  # (M,) bool, score >= min_score


@dataclass
class _Counts:
    """What the file-level warnings of :func:`_read_camera` count."""

    other_category: int = 0
    negative: int = 0
    above_one: int = 0
    origin_keypoints: int = 0
    unscored: int = 0
    unknown: dict = field(default_factory=dict)  # keys of no COCO result (a typo of "score" would go unnoticed)


_NO_SCORE = object()
_KEYPOINT_TYPES = frozenset({int, float, type(None)})  # null: NaN for numpy, a missing joint
_EXACT_INT = 2 ** 53  # int scores up to this compare as float64 exactly as in Python


def _frame_array(frames: list) -> np.ndarray:
    try:
        return np.array(frames, dtype=np.int64)
    except OverflowError:  # an image_id beyond int64 (kept as the Python int the per-entry check gives)
        return np.array(frames, dtype=object)


def _fixed_joints(joints: np.ndarray, counts: _Counts) -> np.ndarray:
    """(M, 17, 3) keypoints with NaN / inf / null keypoints missing (0) and those at pixel (0, 0) with a score
    given score 0 (counted in ``counts.origin_keypoints``), in place."""
    joints[~np.isfinite(joints).all(-1)] = 0.0  # a NaN / inf / null keypoint is a missing joint (score 0)
    at_origin = (joints[..., 0] == 0) & (joints[..., 1] == 0) & (joints[..., 2] > 0)
    if at_origin.any():  # "missing" written as (0, 0) with a score: taken as missing, counted for a warning
        counts.origin_keypoints += int(at_origin.sum())
        joints[at_origin, 2] = 0.0
    return joints


def _entries_at_once(entries: list, min_score: float) -> tuple[_CameraEntries, _Counts] | None:
    """:func:`_entries_one_by_one`'s result for a file of well-formed entries, with the per-entry work done on
    whole lists and arrays; None when some entry is not plainly well-formed (an error, or a case only the
    per-entry reading handles), so that it reads the file and gives its exact error or result."""
    if not all(type(e) is dict and "image_id" in e and "keypoints" in e for e in entries):
        return None
    counts = _Counts()
    for entry in entries:
        if not COCO_RESULT_KEYS.issuperset(entry):
            for key in entry:
                if key not in COCO_RESULT_KEYS:
                    counts.unknown[key] = counts.unknown.get(key, 0) + 1
    counts.unscored = sum("score" not in e for e in entries)
    person = [e.get("category_id", PERSON_CATEGORY) == PERSON_CATEGORY for e in entries]
    counts.other_category = len(entries) - sum(person)
    people = [e for e, p in zip(entries, person) if p]
    frames = [e["image_id"] for e in people]
    raw = [e["keypoints"] for e in people]
    scores = [e.get("score", _NO_SCORE) for e in people]
    if not all(type(f) is int and f >= 0 for f in frames) \
            or not all(type(k) is list and len(k) == KEYPOINT_LENGTH for k in raw) \
            or not _KEYPOINT_TYPES.issuperset(map(type, chain.from_iterable(raw))) \
            or not all(s is _NO_SCORE or type(s) is float or (type(s) is int and -_EXACT_INT <= s <= _EXACT_INT)
                       for s in scores):
        return None
    try:
        frame_array = np.array(frames, dtype=np.int64)
        joints = np.array(raw, dtype=np.float64).reshape(len(people), COCO17.num_joints, 3)
    except (TypeError, ValueError, OverflowError):
        return None
    joints = _fixed_joints(joints, counts)
    score = np.array([float(joints[k][:, 2].mean()) if s is _NO_SCORE else s for k, s in enumerate(scores)],
                     dtype=np.float64)
    if not np.isfinite(score).all():
        return None
    counts.negative = int((score < 0).sum())
    counts.above_one = int((score > 1).sum())
    numbers = np.flatnonzero(person).astype(np.int64)
    return _CameraEntries(numbers, frame_array, joints, score >= min_score), counts


def _entries_one_by_one(entries: list, path: Path, min_score: float) -> tuple[_CameraEntries, _Counts]:
    """The person entries of a file and the counts of its warnings, checking entry by entry (the first wrong
    entry is the error)."""
    counts = _Counts()
    unknown = counts.unknown
    numbers: list[int] = []
    frames: list[int] = []
    person_joints: list[np.ndarray] = []  # (17, 3) of every person entry, for the joint-order check
    kept: list[bool] = []
    for n, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise DisposeInputError(f"entry is a {type(entry).__name__}, not an object", file=path, field=f"[{n}]",
                                    fix="each entry is {\"image_id\": ..., \"keypoints\": [...], \"score\": ...}")
        missing = [k for k in ("image_id", "keypoints") if k not in entry]
        if missing:
            raise DisposeInputError(f"entry without {' or '.join(missing)} (it has {sorted(entry)[:8]})", file=path,
                                    field=f"[{n}]", fix="each entry needs image_id, keypoints and score")
        for key in entry:
            if key not in COCO_RESULT_KEYS:
                unknown[key] = unknown.get(key, 0) + 1
        counts.unscored += "score" not in entry
        if entry.get("category_id", PERSON_CATEGORY) != PERSON_CATEGORY:
            counts.other_category += 1
            continue
        frame = _frame_index(entry["image_id"], path, n)
        kps = number_array(entry["keypoints"], path, f"[{n}].keypoints", "write 51 numbers x, y, score")
        if kps.size != KEYPOINT_LENGTH:
            raise DisposeInputError(f"expected {KEYPOINT_LENGTH} numbers (17 x (x, y, score)), got {kps.size}",
                                    file=path, field=f"[{n}].keypoints", fix="write COCO-17 keypoints")
        joints = _fixed_joints(kps.reshape(1, COCO17.num_joints, 3), counts)[0]
        score = entry.get("score", float(joints[:, 2].mean()))
        if isinstance(score, bool) or not isinstance(score, (int, float)):
            raise DisposeInputError(f"score is not a number: {score!r:.40}", file=path, field=f"[{n}].score",
                                    fix="write the detection confidence as a number in [0, 1]")
        if not math.isfinite(score):
            raise DisposeInputError("the detection score is NaN or inf", file=path, field=f"[{n}].score",
                                    fix="drop or repair that detection")
        numbers.append(n)
        frames.append(frame)
        person_joints.append(joints)
        counts.negative += score < 0
        counts.above_one += score > 1
        kept.append(score >= min_score)
    joints = np.stack(person_joints) if person_joints else np.zeros((0, COCO17.num_joints, 3))
    return _CameraEntries(np.array(numbers, dtype=np.int64), _frame_array(frames), joints,
                          np.array(kept, dtype=bool)), counts


def _read_camera(path: Path, min_score: float) -> _CameraEntries:
    """The person entries of one camera's file (checked; the file-level warnings given)."""
    entries = read_json(path, fix="write a COCO results list")
    if not isinstance(entries, list):
        raise DisposeInputError("expected a list of detections", file=path, field="<root>",
                                fix="write a COCO results list [{image_id, keypoints, score}, ...]")
    # the whole file at once when it is well-formed (the common case); else entry by entry, which finds the error
    read = _entries_at_once(entries, min_score) or _entries_one_by_one(entries, path, min_score)
    people, counts = read
    other_category, negative, above_one = counts.other_category, counts.negative, counts.above_one
    origin_keypoints, unscored, unknown = counts.origin_keypoints, counts.unscored, counts.unknown
    if entries and other_category == len(entries):
        warnings.warn(f"{path}: all {len(entries)} entries have a category_id other than {PERSON_CATEGORY} (person) "
                      "and were skipped", stacklevel=3)
    elif other_category:
        warnings.warn(f"{path}: {other_category} of {len(entries)} entries have a category_id other than "
                      f"{PERSON_CATEGORY} (person) and were skipped", stacklevel=3)
    if negative:
        warnings.warn(f"{path}: {negative} of {len(entries)} entries have a negative detection score (logits?)"
                      f"{f', below --min-score {min_score:g}, so they were dropped' if min_score >= 0 else ''}: "
                      "write scores in [0, 1]", stacklevel=3)
    if above_one:
        warnings.warn(f"{path}: {above_one} of {len(entries)} entries have a detection score above 1 (percent, or a "
                      "detector's own scale such as AlphaPose's proposal scores): --min-score compares with the scores "
                      "as they are", stacklevel=3)
    if origin_keypoints:
        warnings.warn(f"{path}: {origin_keypoints} keypoints lie exactly at pixel (0, 0) with a positive score "
                      "(a detector's \"missing\"): they were taken as missing; give missing keypoints score 0",
                      stacklevel=3)
    if unscored:
        extra = f" (it has other keys: {', '.join(repr(k) for k in sorted(unknown))})" if unknown else ""
        warnings.warn(f"{path}: {unscored} of {len(entries)} entries have no 'score'{extra}: their detection score is "
                      "taken as the mean keypoint score (--min-score filters on it)", stacklevel=3)
    elif unknown:
        warnings.warn(f"{path}: keys that COCO results do not have were ignored: "
                      f"{', '.join(f'{k!r} ({c} entries)' for k, c in sorted(unknown.items()))}", stacklevel=3)
    spreads = head_spreads(people.joints) if len(people.joints) else np.zeros(0)
    spreads = spreads[np.isfinite(spreads)]
    if len(spreads) >= HEAD_CHECK_MIN_DETECTIONS and float(np.median(spreads)) > HEAD_SPREAD_LIMIT:
        warnings.warn(f"{path}: the keypoints do not look like COCO-17's order: its first five (nose, eyes, ears) lie "
                      f"a median {float(np.median(spreads)):.2f} of the person's size apart (COCO-17 people: about "
                      "0.1-0.25). "
                      "Is the file in another joint order (Human3.6M, OpenPose COCO-18, ...)? dispose reads COCO-17 "
                      "keypoints in COCO's order (docs/formats.md)", stacklevel=3)
    return people


def read_coco_detections(directory: str | Path, camera_names: Sequence[str], min_score: float = 0.0,
                         index_range: range | None = None) -> dict[int, tuple[ViewDetections, ...]]:
    """Read one COCO results file per camera into per-frame Panoptic-15 detections.

    Args:
        directory: folder holding ``<camera>.json`` for every camera.
        camera_names: cameras in view order.
        min_score: detections with ``score`` below this are dropped.
        index_range: only the frames in it are returned (every entry of the files is still checked, and
            the files' warnings count them all); None: every frame.

    Returns:
        ``{frame: (ViewDetections per view)}`` for every frame any camera has; a view without
        detections in that frame gets an empty one. Poses (N, 15, 3) px + score; ``face``
        (N, 5, 3) the COCO nose, eyes and ears; ``source_index`` (N,) each entry's index in its
        camera's list.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DisposeInputError("detection directory not found", file=directory, fix="check the path")
    per_cam = [_read_camera(_camera_file(directory, str(name)), min_score) for name in camera_names]
    frames = sorted(set().union(*[set(c.frames.tolist()) for c in per_cam])) if per_cam else []
    if index_range is not None:
        frames = [f for f in frames if f in index_range]
    # per camera, its kept detections of those frames converted at once, ordered by frame (file order within one)
    views_of: list[dict[int, ViewDetections]] = []
    for cam in per_cam:
        take = cam.kept if index_range is None else \
            cam.kept & np.array([f in index_range for f in cam.frames.tolist()], dtype=bool)
        order = np.flatnonzero(take)
        order = order[np.argsort(cam.frames[order], kind="stable")]
        coco = cam.joints[order]
        poses, face, numbers = to_panoptic15(coco, "coco17"), to_face5(coco, "coco17"), cam.numbers[order]
        held = cam.frames[order].tolist()
        by_frame: dict[int, ViewDetections] = {}
        start = 0
        while start < len(held):
            f, stop = held[start], start + 1
            while stop < len(held) and held[stop] == f:
                stop += 1
            by_frame[f] = ViewDetections(poses=poses[start:stop], source_joint_set="coco17", face=face[start:stop],
                                         source_index=numbers[start:stop])
            start = stop
        views_of.append(by_frame)
    out = {}
    for f in frames:
        out[f] = tuple(by_frame[f] if f in by_frame else _empty_view() for by_frame in views_of)
    return out


def _empty_view() -> ViewDetections:
    """A camera's detections in a frame where it has none (as the COCO-17 reader gives them)."""
    coco = np.zeros((0, COCO17.num_joints, 3))
    return ViewDetections(poses=to_panoptic15(coco, "coco17"), source_joint_set="coco17", face=to_face5(coco, "coco17"),
                          source_index=np.zeros(0, dtype=np.int64))


def write_coco_detections(directory: str | Path, camera_names: Sequence[str],
                          poses: Mapping[int, Sequence[np.ndarray]]) -> None:
    """Write COCO-17 detections as one COCO results file per camera.

    Args:
        directory: created if missing.
        camera_names: V names; ``<name>.json`` is written for each.
        poses: ``{frame: [per view (N, 17, 3) px + score]}``; the detection score written is the
            mean keypoint score.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for v, name in enumerate(camera_names):
        entries = []
        for frame in sorted(poses):
            for det in np.asarray(poses[frame][v], dtype=np.float64).reshape(-1, COCO17.num_joints, 3):
                entries.append({"image_id": int(frame), "category_id": PERSON_CATEGORY,
                                "keypoints": [float(x) for x in det.ravel()], "score": float(det[:, 2].mean())})
        (directory / f"{name}.json").write_text(json.dumps(entries))
