"""Per-frame JSON folders: OpenPose ``--write_json`` output and EasyMocap ``annots``, one folder per camera.

Layouts (docs/formats.md)::

    detections/                                        detections/      (EasyMocap's annots/)
        <camera name or index>/                            <camera name or index>/
            <anything>_000000000000_keypoints.json             000000.json     # frame 0
            <anything>_000000000001_keypoints.json             000001.json     # frame 1
            ...                                                ...

Each file is OpenPose's per-frame document ``{"version": ..., "people": [{"pose_keypoints_2d": [x1, y1,
c1, ...], ...}, ...]}``; other tools' files of the same documents and names (``*_keypoints.json``) work
too (files of other names in a camera's folder are not read). The frame index is the last run of digits in
the file name (OpenPose numbers the frames of a video with 12 digits; for an image folder the image's own
name is used). Keypoints are BODY_25 (75 numbers, OpenPose's default model) or COCO-18 (54 numbers,
``--model_pose COCO``), in image pixels (OpenPose's default ``--keypoint_scale 0``); a joint at (0, 0) with
confidence 0 is missing, as OpenPose writes it. Face, hand and 3D keypoints are ignored.

An EasyMocap annotation file (its ``annots/<camera>/<frame:06d>.json``, read when a camera's folder holds no
``*_keypoints.json``: every ``*.json`` whose name is a frame number) is ``{"filename", "height", "width",
"annots": [{"personID", "bbox", "keypoints": [[x, y, c] x 25 (BODY_25) or 17 (COCO-17)], ...}]}``; the
``personID`` (EasyMocap's own tracking) is not used, hand and face keypoints are ignored.
"""
from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from dispose.checks import number_array
from dispose.data.frames import ViewDetections
from dispose.data.skeletons import BODY25, COCO17, to_face5, to_panoptic15
from dispose.errors import DisposeInputError
from dispose.fileio import read_json

SUFFIX = "_keypoints.json"  # OpenPose names every file <name>_keypoints.json
FRAME_GLOB = f"*{SUFFIX}"  # a camera folder's frame files (other files there, e.g. a meta.json, are not read)
ANNOT_GLOB = "*.json"  # EasyMocap's annots/<camera>/<frame:06d>.json: those whose name is a frame number
KEYPOINT_KEYS = ("pose_keypoints_2d", "pose_keypoints")  # the second: OpenPose 1.0-1.1
# OpenPose COCO-18 (--model_pose COCO) joint of each COCO-17 joint: nose, l_eye, r_eye, l_ear, r_ear, l/r shoulder,
# elbow, wrist, hip, knee, ankle (COCO-18 is nose, neck, r_sho, r_elb, r_wri, l_sho, l_elb, l_wri, r_hip, r_knee,
# r_ank, l_hip, l_knee, l_ank, r_eye, l_eye, r_ear, l_ear)
COCO18_TO_COCO17 = (0, 15, 14, 17, 16, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10)
COCO18_JOINTS = 18
MODELS = {BODY25.num_joints * 3: "body25", COCO18_JOINTS * 3: "coco18"}  # keypoint-list length -> model
ANNOT_MODELS = {BODY25.num_joints * 3: "body25", COCO17.num_joints * 3: COCO17.name}  # EasyMocap keypoints
_DIGITS = re.compile(r"\d+")


def frame_number(path: Path) -> int:
    """The frame index of an OpenPose file: the last run of digits in its name before ``_keypoints.json``
    (``video_000000000012_keypoints.json`` -> 12, ``cam1_frame0042_keypoints.json`` -> 42)."""
    stem = path.name[: -len(SUFFIX)] if path.name.endswith(SUFFIX) else path.stem
    runs = _DIGITS.findall(stem)
    if not runs:
        raise DisposeInputError("the file name holds no frame number", file=path, field="file name",
                                fix="name the files as OpenPose does, <name>_<frame number>_keypoints.json")
    return int(runs[-1])


def _annot_files(folder: Path) -> Iterator[Path]:
    """The EasyMocap-named frame files of a folder: ``*.json`` whose name is a frame number (ASCII digits)."""
    return (p for p in folder.glob(ANNOT_GLOB) if p.stem.isascii() and p.stem.isdigit())


def frame_files(folder: Path) -> list[Path]:
    """The frame files of one camera's folder: its ``*_keypoints.json`` (OpenPose), else its ``*.json`` named by a
    frame number (EasyMocap annots, ``000012.json``); other files there (a ``meta.json``) are not read."""
    files = sorted(folder.glob(FRAME_GLOB), key=lambda p: p.name)
    return files or sorted(_annot_files(folder), key=lambda p: p.name)


def holds_frame_files(folder: Path) -> bool:
    """Whether ``folder`` is a folder with at least one frame file (:func:`frame_files`; stops at the first)."""
    return folder.is_dir() and (next(folder.glob(FRAME_GLOB), None) is not None
                                or next(_annot_files(folder), None) is not None)


def camera_frame_files(folder: Path) -> dict[int, Path]:
    """``{frame index: file}`` of one camera's folder (:func:`frame_files`); two files of one frame index are an
    error naming both."""
    out: dict[int, Path] = {}
    files = frame_files(folder)
    ignored = sorted(p.name for p in _annot_files(folder)) if files and files[0].name.endswith(SUFFIX) else []
    if ignored:
        warnings.warn(f"{folder}: {len(ignored)} EasyMocap-named frame file(s) (e.g. {ignored[0]}) beside "
                      "OpenPose's *_keypoints.json are not read: keep one detector's files per camera folder",
                      stacklevel=4)
    for path in files:
        frame = frame_number(path)
        if frame in out:
            raise DisposeInputError(f"gives frame {frame} as {out[frame].name} does", file=path, field="file name",
                                    fix="keep one file per frame in each camera's folder (frame number = the last "
                                        "digits of the name)")
        out[frame] = path
    return out


def _person_keypoints(person, path: Path, n: int) -> tuple[np.ndarray, str]:
    """(J, 3) keypoints of ``people[n]`` and its model (``body25`` / ``coco18``)."""
    if not isinstance(person, dict):
        raise DisposeInputError(f"person is a {type(person).__name__}, not an object", file=path,
                                field=f"people[{n}]", fix="write OpenPose's {\"pose_keypoints_2d\": [...]} objects")
    key = next((k for k in KEYPOINT_KEYS if k in person), None)
    if key is None:
        raise DisposeInputError(f"person without pose_keypoints_2d (it has {sorted(person)[:6]})", file=path,
                                field=f"people[{n}]", fix="run OpenPose with its body model (not --body 0)")
    kps = number_array(person[key], path, f"people[{n}].{key}", "write numbers x, y, confidence")
    model = MODELS.get(kps.size)
    if model is None:
        raise DisposeInputError(f"{kps.size} keypoint numbers: neither BODY_25 (75) nor COCO-18 (54)", file=path,
                                field=f"people[{n}].{key}",
                                fix="run OpenPose with --model_pose BODY_25 (its default) or COCO")
    joints = kps.reshape(-1, 3)
    joints[~np.isfinite(joints).all(1)] = 0.0  # a NaN / inf keypoint is a missing joint
    return joints, model


def _annot_keypoints(annot, path: Path, n: int) -> tuple[np.ndarray, str]:
    """(J, 3) keypoints of EasyMocap's ``annots[n]`` and their model (``body25`` / ``coco17``)."""
    field = f"annots[{n}].keypoints"
    if not isinstance(annot, dict) or "keypoints" not in annot:
        raise DisposeInputError("an annotation without keypoints", file=path, field=f"annots[{n}]",
                                fix="write EasyMocap's {\"personID\": ..., \"keypoints\": [[x, y, c], ...]} objects")
    rows = annot["keypoints"]
    if not isinstance(rows, list) or not all(isinstance(r, list) and len(r) == 3 for r in rows):
        raise DisposeInputError("keypoints are not one [x, y, confidence] per joint", file=path, field=field,
                                fix="write a list of [x, y, confidence] lists, as EasyMocap does")
    kps = number_array(rows, path, field, "write [x, y, confidence] per joint")
    model = ANNOT_MODELS.get(kps.size)
    if model is None:
        raise DisposeInputError(f"{kps.size} keypoint numbers: neither BODY_25 (25 x 3) nor COCO-17 (17 x 3)",
                                file=path, field=field, fix="extract the keypoints with a BODY_25 or COCO-17 model")
    joints = kps.reshape(-1, 3)
    joints[~np.isfinite(joints).all(1)] = 0.0
    return joints, model


def _read_frame(path: Path) -> tuple[list[np.ndarray], str | None]:
    """The (J, 3) keypoints of each person of one file (OpenPose's ``people`` or EasyMocap's ``annots``), in file
    order, and their model (None: nobody)."""
    doc = read_json(path, fix="write OpenPose's JSON (--write_json) or EasyMocap's annots")
    if isinstance(doc, dict) and "annots" in doc and "people" in doc:
        raise DisposeInputError("holds both 'people' (OpenPose) and 'annots' (EasyMocap): which is meant?", file=path,
                                field="people", fix="keep one of the two lists")
    if isinstance(doc, dict) and isinstance(doc.get("annots"), list):
        entries, key, parse = doc["annots"], "annots", _annot_keypoints
    elif isinstance(doc, dict) and isinstance(doc.get("people"), list):
        entries, key, parse = doc["people"], "people", _person_keypoints
    else:
        raise DisposeInputError("expected an object with a 'people' list (OpenPose --write_json output) or an "
                                "'annots' list (EasyMocap)", file=path, field="people",
                                fix="write OpenPose's per-frame JSON files, or EasyMocap's annots")
    people, models = [], set()
    for n, entry in enumerate(entries):
        joints, model = parse(entry, path, n)
        people.append(joints)
        models.add(model)
    if len(models) > 1:
        raise DisposeInputError(f"people of two keypoint models ({', '.join(sorted(models))}) in one file", file=path,
                                field=key, fix="write every person with one model")
    return people, (models.pop() if models else None)


def _view(people: list[np.ndarray], model: str | None) -> ViewDetections:
    """Panoptic-15 detections of one camera's frame (``source_index`` = the person's place in ``people``)."""
    if not people:
        return ViewDetections.empty()
    joints = np.stack(people)
    if model == "coco18":
        joints, model = joints[:, list(COCO18_TO_COCO17)], COCO17.name
    return ViewDetections(poses=to_panoptic15(joints, model), source_joint_set=model, face=to_face5(joints, model),
                          source_index=np.arange(len(people), dtype=np.int64))


def read_openpose_folders(folders: Sequence[Path], index_range: range | None = None
                          ) -> dict[int, tuple[ViewDetections, ...]]:
    """Read one OpenPose JSON folder per camera (view order) into per-frame Panoptic-15 detections.

    Returns ``{frame: (ViewDetections per view)}`` for every frame index any camera has a file for (only
    those in ``index_range`` when given; the others are not read); a camera without a file for a frame
    gets an empty view there. Poses (N, 15, 3) px + confidence; ``face`` (N, 5, 3); ``source_index`` (N,)
    each person's index in the file's ``people`` (OpenPose) or ``annots`` (EasyMocap) list.
    """
    per_cam = [camera_frame_files(Path(f)) for f in folders]
    frames = sorted(set().union(*[set(c) for c in per_cam])) if per_cam else []
    if index_range is not None:
        frames = [f for f in frames if f in index_range]
    out = {}
    for f in frames:
        out[f] = tuple(_view(*_read_frame(cam[f])) if f in cam else ViewDetections.empty() for cam in per_cam)
    return out


def write_openpose_folders(directory: str | Path, camera_names: Sequence[str],
                           poses: dict[int, Sequence[np.ndarray]], name: str = "video") -> None:
    """Write BODY_25 or COCO-18 keypoints as OpenPose does: ``directory/<camera>/<name>_<frame:012d>_keypoints.json``.

    ``poses``: ``{frame: [per view (N, 25 or 18, 3) px + confidence]}``.
    """
    directory = Path(directory)
    for v, cam in enumerate(camera_names):
        folder = directory / str(cam)
        folder.mkdir(parents=True, exist_ok=True)
        for frame in sorted(poses):
            people = [{"person_id": [-1], "pose_keypoints_2d": [float(x) for x in p.ravel()]}
                      for p in np.asarray(poses[frame][v], dtype=np.float64)]
            (folder / f"{name}_{int(frame):012d}{SUFFIX}").write_text(json.dumps({"version": 1.3, "people": people}))
