"""The prediction file written by ``dispose predict`` (documented in docs/formats.md).

JSON::

    {"format": "dispose.predictions", "version": 1, "method": "...",
     "joint_names": [15 Panoptic-15 names], "units": "mm",
     "frames": [{"frame": int, "people": [{"id": int, "score": float,
                                           "joints": [[x, y, z] or null, x 15]}]}]}

Coordinates are in the calibration's world frame, millimetres. A joint that
could not be triangulated (fewer than two views) is ``null``, never a made-up value.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write_text

FORMAT_NAME = "dispose.predictions"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class FramePrediction:
    """3D people of one frame.

    Attributes:
        frame: frame index.
        poses: (P, 15, 3) world mm, Panoptic-15.
        scores: (P,) confidences in [0, 1].
        valid: (P, 15) bool, joints that were triangulated.
        edges: optional (P, V) detection index per view (-1 = not seen) behind each person.
    """

    frame: int
    poses: np.ndarray
    scores: np.ndarray
    valid: np.ndarray | None = None
    edges: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @staticmethod
    def empty(frame: int) -> "FramePrediction":
        return FramePrediction(frame, np.zeros((0, 15, 3)), np.zeros((0,)), np.zeros((0, 15), bool))


def predictions_to_json(preds: list[FramePrediction], method: str) -> dict:
    frames = []
    for p in preds:
        valid = p.valid if p.valid is not None else np.ones(p.poses.shape[:2], bool)
        people = []
        for i in range(p.poses.shape[0]):
            joints = [[round(float(c), 2) for c in p.poses[i, j]] if valid[i, j] else None
                      for j in range(p.poses.shape[1])]
            people.append({"id": i, "score": round(float(p.scores[i]), 5), "joints": joints})
        frames.append({"frame": int(p.frame), "people": people})
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "method": method,
            "joint_names": list(PANOPTIC15.joints), "units": "mm", "frames": frames}


def write_predictions(path: str | Path, preds: list[FramePrediction], method: str) -> None:
    """Write predictions as JSON, atomically."""
    atomic_write_text(path, json.dumps(predictions_to_json(preds, method)))


def read_predictions(path: str | Path) -> list[FramePrediction]:
    """Read a file written by :func:`write_predictions` (validates format and shapes)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DisposeInputError(f"cannot read predictions: {e}", file=path) from None
    if doc.get("format") != FORMAT_NAME:
        raise DisposeInputError("not a dispose predictions file", file=path, field="format",
                                fix=f"expected format '{FORMAT_NAME}'")
    if doc.get("version") != FORMAT_VERSION:
        raise DisposeInputError(f"unsupported version {doc.get('version')}", file=path, field="version",
                                fix=f"this dispose reads version {FORMAT_VERSION}")
    out = []
    for k, fr in enumerate(doc["frames"]):
        people = fr["people"]
        poses = np.zeros((len(people), 15, 3))
        valid = np.zeros((len(people), 15), bool)
        for i, person in enumerate(people):
            if len(person["joints"]) != 15:
                raise DisposeInputError(f"person {i} has {len(person['joints'])} joints", file=path,
                                        field=f"frames[{k}].people[{i}].joints", fix="15 joints expected")
            for j, xyz in enumerate(person["joints"]):
                if xyz is not None:
                    poses[i, j] = xyz
                    valid[i, j] = True
        scores = np.array([p["score"] for p in people], dtype=np.float64)
        out.append(FramePrediction(int(fr["frame"]), poses, scores, valid))
    return out
