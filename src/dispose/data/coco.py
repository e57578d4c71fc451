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
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from dispose.checks import first_text_or_bool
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


def _read_camera(path: Path, min_score: float) -> dict[int, list[tuple[int, np.ndarray]]]:
    """``{frame: [(the entry's index in the file's list, (17, 3) keypoints), ...]}``, file order."""
    entries = read_json(path, fix="write a COCO results list")
    if not isinstance(entries, list):
        raise DisposeInputError("expected a list of detections", file=path, field="<root>",
                                fix="write a COCO results list [{image_id, keypoints, score}, ...]")
    by_frame: dict[int, list[tuple[int, np.ndarray]]] = {}
    other_category = negative = above_one = origin_keypoints = 0
    person_joints: list[np.ndarray] = []  # (17, 3) of every person entry, for the joint-order check
    unknown: dict[str, int] = {}  # keys of no COCO result (a typo of "score" would go unnoticed)
    unscored = 0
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
        unscored += "score" not in entry
        if entry.get("category_id", PERSON_CATEGORY) != PERSON_CATEGORY:
            other_category += 1
            continue
        frame = _frame_index(entry["image_id"], path, n)
        raw = entry["keypoints"]
        odd = first_text_or_bool(raw) if isinstance(raw, list) else None
        if odd is not None:  # numpy would read "12.5" as a number: as image_id, a quoted value is refused
            raise DisposeInputError(f"keypoint value {odd[0]} is {odd[1]!r:.20}, not a number", file=path,
                                    field=f"[{n}].keypoints", fix="write 51 numbers x, y, score (unquoted)")
        try:
            kps = np.asarray(raw, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise DisposeInputError("keypoints are not numbers", file=path, field=f"[{n}].keypoints",
                                    fix="write 51 numbers x, y, score") from None
        if kps.size != KEYPOINT_LENGTH:
            raise DisposeInputError(f"expected {KEYPOINT_LENGTH} numbers (17 x (x, y, score)), got {kps.size}",
                                    file=path, field=f"[{n}].keypoints", fix="write COCO-17 keypoints")
        joints = kps.reshape(COCO17.num_joints, 3)
        joints[~np.isfinite(joints).all(1)] = 0.0  # a NaN / inf / null keypoint is a missing joint (score 0)
        at_origin = (joints[:, 0] == 0) & (joints[:, 1] == 0) & (joints[:, 2] > 0)
        if at_origin.any():  # "missing" written as (0, 0) with a score: taken as missing, counted for a warning
            origin_keypoints += int(at_origin.sum())
            joints[at_origin, 2] = 0.0
        score = entry.get("score", float(joints[:, 2].mean()))
        if isinstance(score, bool) or not isinstance(score, (int, float)):
            raise DisposeInputError(f"score is not a number: {score!r:.40}", file=path, field=f"[{n}].score",
                                    fix="write the detection confidence as a number in [0, 1]")
        if not math.isfinite(score):
            raise DisposeInputError("the detection score is NaN or inf", file=path, field=f"[{n}].score",
                                    fix="drop or repair that detection")
        person_joints.append(joints)
        kept = by_frame.setdefault(frame, [])  # a frame stays, with no people, when all fall below min_score
        negative += score < 0
        above_one += score > 1
        if score >= min_score:
            kept.append((n, joints))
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
    spreads = head_spreads(np.stack(person_joints)) if person_joints else np.zeros(0)
    spreads = spreads[np.isfinite(spreads)]
    if len(spreads) >= HEAD_CHECK_MIN_DETECTIONS and float(np.median(spreads)) > HEAD_SPREAD_LIMIT:
        warnings.warn(f"{path}: the keypoints do not look like COCO-17's order: its first five (nose, eyes, ears) lie "
                      f"a median {float(np.median(spreads)):.2f} of the person's size apart (COCO-17 people: about "
                      "0.1-0.25). "
                      "Is the file in another joint order (Human3.6M, OpenPose COCO-18, ...)? dispose reads COCO-17 "
                      "keypoints in COCO's order (docs/formats.md)", stacklevel=3)
    return by_frame


def read_coco_detections(directory: str | Path, camera_names: Sequence[str], min_score: float = 0.0
                         ) -> dict[int, tuple[ViewDetections, ...]]:
    """Read one COCO results file per camera into per-frame Panoptic-15 detections.

    Args:
        directory: folder holding ``<camera>.json`` for every camera.
        camera_names: cameras in view order.
        min_score: detections with ``score`` below this are dropped.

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
    frames = sorted(set().union(*[set(c) for c in per_cam])) if per_cam else []
    out = {}
    for f in frames:
        views = []
        for cam in per_cam:
            kept = cam.get(f, [])
            coco = np.stack([j for _, j in kept]) if kept else np.zeros((0, COCO17.num_joints, 3))
            views.append(ViewDetections(poses=to_panoptic15(coco, "coco17"), source_joint_set="coco17",
                                        face=to_face5(coco, "coco17"),
                                        source_index=np.array([n for n, _ in kept], dtype=np.int64)))
        out[f] = tuple(views)
    return out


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
