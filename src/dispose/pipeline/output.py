"""The prediction file written by ``dispose predict`` (documented in docs/formats.md).

JSON::

    {"format": "dispose.predictions", "version": 1, "method": "...",
     "joint_names": [15 Panoptic-15 names], "units": "mm",
     "face_joint_names": [5 FACE5 names],                      (only when faces were predicted)
     "cameras": [V camera names],                              (when known)
     "frames": [{"frame": int, "people": [{"id": int, "score": float,
                                           "joints": [[x, y, z] or null, x 15],
                                           "completed": [[x, y, z] or null, x 15],   (optional)
                                           "face": [[x, y, z] or null, x 5],         (optional)
                                           "detections": [int or null, x V],         (optional)
                                           "track": int}]}]}                         (optional)

Coordinates are in the calibration's world frame, millimetres. A joint that
could not be triangulated (fewer than two views) is ``null`` in ``joints``, never a made-up value;
``completed`` (only for people that have one) holds the joints seen in a single camera, placed on
its ray (:mod:`dispose.solvers.completion`), ``null`` elsewhere.
``face`` (nose, l_eye, r_eye, l_ear, r_ear) is written when the detector had face
keypoints (BODY25, COCO-17); readers that do not know it may ignore it.
``detections`` names, per camera (in ``cameras`` order), the 2D detection the person was
triangulated from, by its number in the detection file (COCO: the entry's index in
``<camera>.json``; VoxelPose: its index in the ``"<camera>_<frame>"`` list; BODY25: the order of
the people dispose groups from the frame's candidates), ``null`` where the person has none.
``track`` (``dispose predict`` writes it) is the person's identity across the file's frames
(:mod:`dispose.solvers.tracking`); ``id`` is the person's position in its frame.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from itertools import chain
from pathlib import Path
from typing import Sequence

import numpy as np

from dispose.data.skeletons import FACE5, PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write_text, read_json
from dispose.regression.prior import MEAN_POSE_P15_MM
from dispose.solvers.pseudo_label_format import short_repr

J = PANOPTIC15.num_joints  # every prediction is a Panoptic-15 pose

FORMAT_NAME = "dispose.predictions"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class FramePrediction:
    """3D people of one frame.

    Attributes:
        frame: frame index.
        poses: (P, 15, 3) world mm, Panoptic-15.
        scores: (P,) confidences in [0, 1].
        valid: (P, 15) bool, joints that were triangulated; the others hold an estimate (a single-view
            completion, else :func:`impute_missing_joints`) so that metrics can be computed, and are
            ``null`` in the file's ``joints``.
        edges: optional (P, V) detection index per view (-1 = not seen) behind each person.
        face: optional (P, 5, 3) world mm face keypoints (FACE5: nose, l_eye, r_eye, l_ear, r_ear),
            used for the standard Shelf/Campus head; None when the detector had none.
        face_valid: optional (P, 5) bool, the face keypoints that were triangulated (required with ``face``).
        completed: optional (P, 15) bool, joints not triangulated that hold a single-view completion
            (seen in one camera, placed on its ray; :mod:`dispose.solvers.completion`), not ``valid``;
            the file keeps them apart, in ``completed``.
        detections: optional (P, V) int, the number of each person's detection per view in its detection
            file (:attr:`~dispose.data.frames.ViewDetections.detection_numbers`; -1 = none): ``edges``
            in the files' numbering, written as the file's ``detections``.
        track: optional (P,) int, each person's identity across frames (:func:`dispose.pipeline.run.assign_tracks`),
            written as the file's ``track``.
    """

    frame: int
    poses: np.ndarray
    scores: np.ndarray
    valid: np.ndarray | None = None
    edges: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    face: np.ndarray | None = None
    face_valid: np.ndarray | None = None
    completed: np.ndarray | None = None
    detections: np.ndarray | None = None
    track: np.ndarray | None = None

    def triangulated(self) -> np.ndarray:
        """(P, 15) bool: ``valid``, or every joint when it is None."""
        return self.valid if self.valid is not None else np.ones(self.poses.shape[:2], bool)

    def views_used(self) -> np.ndarray | None:
        """(P, V) detection index per view (-1 = none): ``edges``, else ``detections`` (a prediction read back
        from a file has only the latter; the same -1 pattern), else None."""
        return self.edges if self.edges is not None else self.detections

    @staticmethod
    def empty(frame: int, num_views: int | None = None) -> "FramePrediction":
        """A frame without people; with ``num_views`` its ``edges``, ``detections`` (0, V) and ``completed``
        (0, 15) are empty arrays like a frame's with people (else None)."""
        none = None if num_views is None else np.zeros((0, num_views), np.int64)
        return FramePrediction(frame, np.zeros((0, J, 3)), np.zeros((0,)), np.zeros((0, J), bool), edges=none,
                               completed=None if num_views is None else np.zeros((0, J), bool), detections=none)


# x * 10**digits within this of a half (or beyond ROUND_EXACT_LIMIT) is rounded by Python's round itself: there
# the error of the product could decide it
ROUND_HALF_MARGIN = 1e-6
ROUND_EXACT_LIMIT = 1e9  # the product's error stays below 1e9 * 2**-53 ~ 1.1e-7 < ROUND_HALF_MARGIN


def _rounded(values, digits: int) -> np.ndarray:
    """``round(float(x), digits)`` of every value (Python's correctly rounded decimal rounding: the double
    nearest to the decimal ``x`` rounds to, half to even), as a float64 array, vectorised: where ``x *
    10**digits`` is clearly off a half, its nearest integer over ``10**digits`` is that double (the division is
    correctly rounded); the other values (near a half, huge, not finite) go through ``round``."""
    a = np.asarray(values, dtype=np.float64)
    scale = 10.0 ** digits
    t = a * scale
    out = np.rint(t) / scale
    with np.errstate(invalid="ignore"):
        unsure = ~(np.abs(t) < ROUND_EXACT_LIMIT) | ~(np.abs(t - np.floor(t) - 0.5) > ROUND_HALF_MARGIN)
    if unsure.any():
        out[unsure] = [round(x, digits) for x in a[unsure].tolist()]
    return out


def _joint_list(poses: np.ndarray, valid: np.ndarray) -> list:
    """(J, 3) mm, (J,) bool -> [[x, y, z] or None] * J."""
    return _joint_rows(_rounded(poses, 2).tolist(), np.asarray(valid).tolist())


def _joint_rows(rows: list, valid: list) -> list:
    """:func:`_joint_list` of rows already rounded (lists of floats) and their (J,) flags."""
    return [row if ok else None for row, ok in zip(rows, valid)]


def frame_entry(p: FramePrediction) -> dict:
    """One frame of the file's ``frames`` list (joints that were not triangulated are ``null``)."""
    valid = p.triangulated()
    num = p.poses.shape[0]
    people = []
    if not num:
        return {"frame": int(p.frame), "people": people}
    # the frame's values rounded at once (each person's lists cut from them; no list is shared)
    joints = _rounded(p.poses, 2).tolist()
    flags = np.asarray(valid).tolist()
    scores = _rounded(p.scores[:num], 5).tolist()
    if p.face is not None:
        face, face_flags = _rounded(p.face[:num], 2).tolist(), np.asarray(p.face_valid[:num]).tolist()
    if p.completed is not None:
        single = p.completed[:num] & ~valid
        has_single = single.any(1).tolist()
        single_flags = single.tolist()
    detections = np.asarray(p.detections[:num]).tolist() if p.detections is not None else None
    tracks = np.asarray(p.track[:num]).tolist() if p.track is not None else None
    for i in range(num):
        person = {"id": i, "score": scores[i], "joints": _joint_rows(joints[i], flags[i])}
        if p.face is not None:
            person["face"] = _joint_rows(face[i], face_flags[i])
        if p.completed is not None and has_single[i]:
            person["completed"] = _joint_rows(joints[i], single_flags[i])  # rows joints leaves null
        if detections is not None:
            person["detections"] = [int(n) if n >= 0 else None for n in detections[i]]
        if tracks is not None:
            person["track"] = int(tracks[i])
        people.append(person)
    return {"frame": int(p.frame), "people": people}


def as_written(preds: Sequence[FramePrediction]) -> list[FramePrediction]:
    """``preds`` as the prediction file gives them back (:func:`read_predictions`: rounded to 0.01 mm, the
    joints written ``null`` estimated again), e.g. so that predictions saved by an interrupted run and new ones
    are treated alike."""
    return frames_from_entries([frame_entry(p) for p in preds], "<in memory>")


def entry_with_tracks(entry: dict, track: np.ndarray | None) -> dict:
    """A copy of a frame entry (:func:`frame_entry`) whose people carry these (P,) track ids (None: as it is)."""
    if track is None:
        return entry
    if len(track) != len(entry["people"]):
        raise ValueError(f"frame {entry['frame']}: {len(track)} track ids for {len(entry['people'])} people")
    return {**entry, "people": [{**person, "track": int(t)} for person, t in zip(entry["people"], track)]}


def predictions_document(entries: list[dict], method: str, cameras: Sequence[str] | None = None,
                         settings: dict | None = None) -> dict:
    """The whole file from its frame entries (:func:`frame_entry`), in the given order; ``cameras``: the
    rig's camera names in view order (the order of each person's ``detections``); ``settings``: JSON-able
    record of how the predictions were made (``dispose predict``: the pipeline's config, the checkpoints,
    the input files and flags), stored as it is and not read back."""
    doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "method": method,
           "joint_names": list(PANOPTIC15.joints), "units": "mm"}
    if cameras is not None:
        doc["cameras"] = [str(c) for c in cameras]
    if settings is not None:
        doc["settings"] = settings
    doc["frames"] = entries
    if any("face" in person for e in entries for person in e["people"]):
        doc["face_joint_names"] = list(FACE5.joints)
    return doc


_NUMBER_TYPES = frozenset({int, float})
_LIST_TYPE, _THREE = frozenset({list}), frozenset({3})


def _read_joints(entries, n: int, path: Path, where: str) -> tuple[np.ndarray, np.ndarray]:
    if type(entries) is list and len(entries) == n:  # the common case, checked on the whole list at once
        present = [xyz for xyz in entries if xyz is not None]
        if _LIST_TYPE.issuperset(map(type, present)) and _THREE.issuperset(map(len, present)) \
                and _NUMBER_TYPES.issuperset(map(type, chain.from_iterable(present))):
            try:
                values = np.array(present, dtype=np.float64).reshape(len(present), 3)
            except OverflowError:  # an integer beyond float: the check below names it
                values = None
            if values is not None and np.isfinite(values).all():
                valid = np.array([xyz is not None for xyz in entries], dtype=bool)
                poses = np.zeros((n, 3))
                poses[valid] = values
                return poses, valid
    if not isinstance(entries, list) or len(entries) != n:
        raise DisposeInputError(f"{where} must be a list of {n} joints", file=path, field=where,
                                fix=f"{n} entries, each [x, y, z] or null")
    poses, valid = np.zeros((n, 3)), np.zeros(n, bool)
    for j, xyz in enumerate(entries):
        if xyz is not None:
            ok = isinstance(xyz, list) and len(xyz) == 3 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) for c in xyz)
            try:
                ok = ok and bool(np.isfinite(np.asarray(xyz, dtype=np.float64)).all())
            except OverflowError:  # an integer beyond any float (10**400)
                ok = False
            if not ok:
                raise DisposeInputError(f"joint {j} is {xyz!r}", file=path, field=f"{where}[{j}]",
                                        fix="each joint is [x, y, z] in mm (finite numbers) or null")
            poses[j] = xyz
            valid[j] = True
    return poses, valid


def _read_detections(value, path: Path, where: str) -> list[int]:
    """A person's ``detections``: a list of detection numbers (int >= 0) or null, one per camera; -1 for null."""
    ok = isinstance(value, list) and all(
        n is None or (isinstance(n, int) and not isinstance(n, bool) and n >= 0) for n in value)
    if not ok:
        raise DisposeInputError(f"detections is {short_repr(value)}", file=path, field=where,
                                fix="one entry per camera: the detection's number in its file (an integer >= 0) "
                                    "or null")
    return [-1 if n is None else n for n in value]


def _read_tracks(people: list, path: Path, where: str) -> np.ndarray | None:
    """The (P,) ``track`` ids of a frame's people (integers >= 0), or None when no person has one."""
    if not any(isinstance(person, dict) and "track" in person for person in people):
        return None
    ids = []
    for i, person in enumerate(people):
        t = person.get("track")
        if not (isinstance(t, int) and not isinstance(t, bool) and t >= 0):
            raise DisposeInputError(f"track is {short_repr(t)}", file=path, field=f"{where}[{i}].track",
                                    fix="either every person of a frame has a track (an integer >= 0) or none has")
        ids.append(t)
    return np.array(ids, dtype=np.int64)


def write_predictions(path: str | Path, preds: Sequence[FramePrediction], method: str,
                      cameras: Sequence[str] | None = None, settings: dict | None = None) -> None:
    """Write predictions (:class:`FramePrediction` of each frame, or of one) as JSON, atomically (``cameras``
    and ``settings`` as :func:`predictions_document`)."""
    preds = [preds] if isinstance(preds, FramePrediction) else list(preds)  # one frame's prediction: that frame
    other = next((p for p in preds if not isinstance(p, FramePrediction)), None)
    if other is not None:
        raise DisposeInputError(f"expected FramePrediction objects, got a {type(other).__name__} (nothing written)",
                                file=path, field="preds", fix="pass the predictions of a method, one per frame")
    write_prediction_entries(path, [frame_entry(p) for p in preds], method, cameras, settings)


def write_prediction_entries(path: str | Path, entries: list[dict], method: str,
                             cameras: Sequence[str] | None = None, settings: dict | None = None) -> None:
    """Write the file of these frame entries (:func:`frame_entry`), atomically; refuses what
    :func:`read_predictions` would refuse: a frame number given twice, people whose ``detections`` do not
    have one entry per camera of ``cameras``."""
    seen: set[int] = set()
    for e in entries:
        if e["frame"] in seen:
            raise DisposeInputError(f"frame {e['frame']} is given twice (nothing written)", file=path, field="frames",
                                    fix="give each frame its own index (Frame.index) before predicting")
        seen.add(e["frame"])
        wrong = next((len(p["detections"]) for p in e["people"] if cameras is not None and "detections" in p
                      and len(p["detections"]) != len(cameras)), None)
        if wrong is not None:
            raise DisposeInputError(f"frame {e['frame']}: a person's detections name {wrong} cameras, cameras lists "
                                    f"{len(cameras)} (nothing written)", file=path, field="cameras",
                                    fix="give the names of the frames' cameras, in their order (frame.cameras.names)")
    atomic_write_text(path, json.dumps(predictions_document(entries, method, cameras, settings)))


def impute_missing_joints(poses: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill joints that could not be triangulated, for evaluation only.

    A missing joint is placed at its mean-pose offset (:data:`MEAN_POSE_P15_MM`) from the
    person's valid joints: the offsets are aligned on the centroid of the valid joints.
    The output file still marks these joints ``null`` (:func:`read_predictions` fills them with this
    estimate); metrics need a value for every joint.

    Args:
        poses: (P, 15, 3) mm; valid: (P, 15) bool (each person has >= 1 valid joint).

    Returns:
        (P, 15, 3) mm with every joint filled.
    """
    prior = np.asarray(MEAN_POSE_P15_MM)  # (15, 3)
    w = valid.astype(np.float64)[..., None]  # (P, 15, 1)
    n = np.maximum(w.sum(1), 1.0)  # (P, 1)
    shift = ((poses - prior[None]) * w).sum(1) / n  # (P, 3) aligns the prior on the valid joints
    filled = prior[None] + shift[:, None, :]
    return np.where(valid[..., None], poses, filled)


def read_predictions(path: str | Path) -> list[FramePrediction]:
    """Read a file written by :func:`write_predictions` (validates format and shapes); joints stored as
    ``null`` are ``valid`` False and hold their single-view completion where the file has one
    (``completed``, as in-process), else :func:`impute_missing_joints`'s estimate."""
    path = Path(path)
    try:
        doc = read_json(path, fix="read a file written by dispose predict (docs/formats.md)")
    except OSError as e:
        raise DisposeInputError(f"cannot read predictions: {e.strerror or e}", file=path) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise DisposeInputError("not a dispose predictions file (a JSON object with a \"frames\" list)", file=path,
                                field="frames", fix="read a file written by dispose predict (docs/formats.md)")
    if doc.get("format") != FORMAT_NAME:
        raise DisposeInputError("not a dispose predictions file", file=path, field="format",
                                fix=f"expected format '{FORMAT_NAME}'")
    if doc.get("version") != FORMAT_VERSION:
        raise DisposeInputError(f"unsupported version {doc.get('version')!r}", file=path, field="version",
                                fix=f"this dispose reads version {FORMAT_VERSION} (the integer)")
    if doc.get("units", "mm") != "mm":
        raise DisposeInputError(f"units {doc.get('units')!r}: dispose predictions are in mm", file=path, field="units",
                                fix="convert the joints to mm and write \"units\": \"mm\"")
    if "joint_names" in doc and doc["joint_names"] != list(PANOPTIC15.joints):
        raise DisposeInputError(f"joint_names {short_repr(doc['joint_names'])} are not the Panoptic-15 joints in "
                                "their order", file=path, field="joint_names",
                                fix=f"write the joints in the order {list(PANOPTIC15.joints)}")
    preds = frames_from_entries(doc["frames"], path)
    cameras = doc.get("cameras")
    if cameras is not None:
        if not isinstance(cameras, list) or not all(isinstance(c, str) for c in cameras):
            raise DisposeInputError("cameras must be a list of camera names", file=path, field="cameras",
                                    fix="write the rig's camera names in view order")
        wrong = next((p for p in preds if p.detections is not None and p.detections.shape[1] != len(cameras)), None)
        if wrong is not None:
            raise DisposeInputError(f"frame {wrong.frame}: detections has {wrong.detections.shape[1]} entries per "
                                    f"person for {len(cameras)} cameras", file=path,
                                    field="frames[].people[].detections",
                                    fix="one entry per camera of \"cameras\"")
        if any(p.detections is not None for p in preds):  # a frame without people: (0, V), as the others' (P, V)
            none = np.zeros((0, len(cameras)), dtype=np.int64)
            preds = [replace(p, detections=none) if not p.poses.shape[0] else p for p in preds]
    if any(p.track is not None for p in preds):  # a frame without people: (0,), as the others' (P,)
        preds = [replace(p, track=np.zeros(0, np.int64)) if not p.poses.shape[0] else p for p in preds]
    return preds


def _check_entry(fr, path: Path, where: str) -> None:
    """A frame entry's structure: ``{"frame": int, "people": [{"score": number, "joints": [...]}, ...]}``."""
    fix = "each frame is {\"frame\": int, \"people\": [{\"score\": number, \"joints\": [...]}]} (docs/formats.md)"
    if not isinstance(fr, dict) or not isinstance(fr.get("frame"), int) or isinstance(fr.get("frame"), bool):
        raise DisposeInputError("a frame entry needs an integer \"frame\"", file=path, field=where, fix=fix)
    if not isinstance(fr.get("people"), list):
        raise DisposeInputError("a frame entry needs a \"people\" list", file=path, field=where + ".people", fix=fix)
    for i, person in enumerate(fr["people"]):
        score = person.get("score") if isinstance(person, dict) else None
        ok = isinstance(person, dict) and "joints" in person and isinstance(score, (int, float))
        if not ok or isinstance(score, bool) or not np.isfinite(score):
            raise DisposeInputError("a person needs a finite numeric \"score\" and \"joints\"", file=path,
                                    field=f"{where}.people[{i}]", fix=fix)


def frames_from_entries(entries: list, path: str | Path, where: str = "frames") -> list[FramePrediction]:
    """:class:`FramePrediction` of frame entries read from ``path`` (a predictions file's ``frames`` or a
    part of a resumable run); ``null`` joints are filled as in :func:`read_predictions`."""
    path = Path(path)
    if not isinstance(entries, list):
        raise DisposeInputError(f"{where} must be a list of frames", file=path, field=where,
                                fix="write it with dispose predict (format in docs/formats.md)")
    out = []
    F = FACE5.num_joints
    seen: set[int] = set()
    for k, fr in enumerate(entries):
        _check_entry(fr, path, f"{where}[{k}]")
        if fr["frame"] in seen:
            raise DisposeInputError(f"frame {fr['frame']} appears twice", file=path, field=f"{where}[{k}].frame",
                                    fix="one entry per frame")
        seen.add(fr["frame"])
        people = fr["people"]
        poses = np.zeros((len(people), J, 3))
        valid = np.zeros((len(people), J), bool)
        with_face = bool(people) and all("face" in person for person in people)
        face, face_valid = np.zeros((len(people), F, 3)), np.zeros((len(people), F), bool)
        completed = np.zeros((len(people), J), bool)
        numbers = [_read_detections(person["detections"], path, f"{where}[{k}].people[{i}].detections")
                   for i, person in enumerate(people) if "detections" in person]
        if numbers and (len(numbers) != len(people) or len({len(n) for n in numbers}) != 1):
            raise DisposeInputError("either every person of a frame has detections, of one length, or none has",
                                    file=path, field=f"{where}[{k}].people",
                                    fix="one entry per camera for every person (or drop detections everywhere)")
        for i, person in enumerate(people):
            at = f"{where}[{k}].people[{i}]"
            poses[i], valid[i] = _read_joints(person["joints"], J, path, at + ".joints")
            if with_face:
                face[i], face_valid[i] = _read_joints(person["face"], F, path, at + ".face")
            if "completed" in person:
                single, completed[i] = _read_joints(person["completed"], J, path, at + ".completed")
                if (completed[i] & valid[i]).any():
                    raise DisposeInputError(f"{at}: a joint is both in joints and in completed", file=path,
                                            field=at + ".completed", fix="completed holds only joints that are null")
                poses[i][completed[i]] = single[completed[i]]
        scores = np.array([p["score"] for p in people], dtype=np.float64)
        poses = impute_missing_joints(poses, valid | completed)  # as in-process: metrics see no joint at 0
        out.append(FramePrediction(int(fr["frame"]), poses, scores, valid,
                                   face=face if with_face else None, face_valid=face_valid if with_face else None,
                                   completed=completed,
                                   detections=np.array(numbers, dtype=np.int64) if numbers else None,
                                   track=_read_tracks(people, path, f"{where}[{k}].people")))
    return out
