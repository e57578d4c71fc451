"""Readers of the VoxelPose data layout's pickles (Shelf/Campus 2D predictions, Panoptic training poses).

VoxelPose ships its Shelf/Campus 2D detections as
``pred_<dataset>_maskrcnn_hrnet_coco.pkl``: a dict keyed ``"{camera}_{frame}"``
whose values are lists of ``{'pred': (17, 3) array}`` (COCO-17 ``x_px, y_px,
score``), and the synthetic-training pose bank ``panoptic_training_pose.pkl``: a
list of ``{'pose': (17, 3) mm, 'vis': (17, 3) bool}``.

Pickle is that layout's format, and unpickling can execute code. These files are
therefore loaded with :class:`SafeUnpickler`, which only resolves numpy array
reconstruction and plain containers; any other global in the file is rejected.
"""
from __future__ import annotations

import io
import pickle
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from dispose.data.frames import ViewDetections
from dispose.data.skeletons import COCO17, to_face5, to_panoptic15
from dispose.errors import DisposeInputError

# (module, name) globals a VoxelPose pickle may reference; everything else is refused.
_ALLOWED_GLOBALS = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("collections", "defaultdict"), ("collections", "OrderedDict"),
    ("builtins", "list"), ("builtins", "dict"), ("builtins", "tuple"), ("builtins", "set"),
    ("builtins", "frozenset"),
}


class SafeUnpickler(pickle.Unpickler):
    """An unpickler that only builds numpy arrays, dtypes and builtin containers."""

    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"global '{module}.{name}' is not allowed in a data pickle")
        if module.startswith("numpy.core") and hasattr(np, "_core"):
            module = module.replace("numpy.core", "numpy._core", 1)  # numpy 2 moved the module
        return super().find_class(module, name)


def safe_load_pickle(path: str | Path):
    """Load a data pickle with :class:`SafeUnpickler`; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise DisposeInputError("pickle file not found", file=path, fix="check the path")
    try:
        return SafeUnpickler(io.BytesIO(path.read_bytes()), encoding="latin1").load()
    except pickle.UnpicklingError as exc:
        raise DisposeInputError(f"refused or corrupt pickle ({exc})", file=path, field="<pickle>",
                                fix="only numpy arrays, lists and dicts are accepted") from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError) as exc:
        raise DisposeInputError(f"unreadable pickle ({type(exc).__name__}: {exc})", file=path, field="<pickle>",
                                fix="re-create the file") from None


def _parse_key(key, path: Path) -> tuple[int, int]:
    parts = str(key).split("_")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise DisposeInputError(f"key {key!r} is not '<camera>_<frame>'", file=path, field="keys",
                                fix="use VoxelPose keys such as '0_300'")
    return int(parts[0]), int(parts[1])


def _coco_poses(entries, path: Path, key: str) -> np.ndarray:
    if not isinstance(entries, (list, tuple)):
        raise DisposeInputError(f"expected a list of detections, got {type(entries).__name__}", file=path,
                                field=key, fix="each value must be a list of {'pred': (17, 3)}")
    poses = []
    for n, entry in enumerate(entries):
        if not isinstance(entry, dict) or "pred" not in entry:
            raise DisposeInputError("detection without 'pred'", file=path, field=f"{key}[{n}]",
                                    fix="each detection must be {'pred': (17, 3) array}")
        try:
            pred = np.asarray(entry["pred"], dtype=np.float64)
        except (TypeError, ValueError):
            raise DisposeInputError(f"pred is not an array of numbers ({type(entry['pred']).__name__})", file=path,
                                    field=f"{key}[{n}].pred",
                                    fix="store COCO-17 (x, y, score) rows of numbers") from None
        if pred.shape != (COCO17.num_joints, 3):
            raise DisposeInputError(f"pred has shape {pred.shape}, expected (17, 3)", file=path,
                                    field=f"{key}[{n}].pred", fix="store COCO-17 (x, y, score) rows")
        if not np.isfinite(pred).all():
            raise DisposeInputError("pred contains NaN or inf", file=path, field=f"{key}[{n}].pred",
                                    fix="drop or repair that detection")
        poses.append(pred)
    return np.stack(poses) if poses else np.zeros((0, COCO17.num_joints, 3))


def read_voxelpose_predictions(path: str | Path, num_views: int | Sequence[int], frames: Iterable[int] | None = None
                               ) -> dict[int, tuple[ViewDetections, ...]]:
    """Read ``pred_*_maskrcnn_hrnet_coco.pkl`` into per-frame, per-view Panoptic-15 detections.

    Args:
        path: the pickle.
        num_views: an int V reads cameras ``0..V-1``; a sequence of camera ids reads those, in that
            view order (a subset of the rig). A missing ``"{camera}_{frame}"`` key is an error.
        frames: frame indices to read (default: every frame present in the file's keys).

    Returns:
        ``{frame: (ViewDetections per view)}``; poses (N, 15, 3) pixels + score, ``face``
        (N, 5, 3) the COCO nose, eyes and ears, ``source_joint_set = "coco17"``.
    """
    path = Path(path)
    data = safe_load_pickle(path)
    if not isinstance(data, dict):
        raise DisposeInputError(f"expected a dict, got {type(data).__name__}", file=path, field="<root>",
                                fix="use the VoxelPose layout {'<camera>_<frame>': [...]}")
    keys = {_parse_key(k, path): k for k in data}
    available = sorted({f for _, f in keys})
    cameras = list(range(num_views)) if isinstance(num_views, int) else [int(c) for c in num_views]
    others = sorted({c for c, _ in keys} - set(cameras))
    if others and isinstance(num_views, int):  # a subset of the rig leaves the other cameras out on purpose
        warnings.warn(f"{path}: keys of camera(s) {others} beyond the {num_views} cameras of the calibration were "
                      "ignored (is it the pickle of another rig, or the calibration of a subset?)", stacklevel=2)
    wanted = available if frames is None else [int(f) for f in frames]
    out: dict[int, tuple[ViewDetections, ...]] = {}
    for frame in wanted:
        views = []
        for cam in cameras:
            key = keys.get((cam, frame))
            if key is None:
                span = f"{available[0]}..{available[-1]}" if available else "none"
                raise DisposeInputError(f"no detections for camera {cam}, frame {frame} (file frames: {span})",
                                        file=path, field=f"'{cam}_{frame}'",
                                        fix="ask for frames the file covers")
            coco = _coco_poses(data[key], path, key)
            views.append(ViewDetections(poses=to_panoptic15(coco, "coco17"), source_joint_set="coco17",
                                        face=to_face5(coco, "coco17")))
        out[frame] = tuple(views)
    return out


@dataclass(frozen=True)
class TrainingPoses:
    """VoxelPose's pose bank: poses (M, 17, 3) COCO-17 world mm, visible (M, 17) bool."""

    poses: np.ndarray
    visible: np.ndarray


def read_panoptic_training_poses(path: str | Path) -> TrainingPoses:
    """Read ``panoptic_training_pose.pkl`` (list of ``{'pose': (17, 3) mm, 'vis': (17, 3) or (17,)}``).

    A joint is visible where its ``vis`` entry (first column if 2D) is non-zero.
    """
    path = Path(path)
    data = safe_load_pickle(path)
    if not isinstance(data, (list, tuple)):
        raise DisposeInputError(f"expected a list, got {type(data).__name__}", file=path, field="<root>",
                                fix="use a list of {'pose', 'vis'} entries")
    poses, vis = [], []
    for n, entry in enumerate(data):
        if not isinstance(entry, dict) or "pose" not in entry:
            raise DisposeInputError("entry without 'pose'", file=path, field=f"[{n}]",
                                    fix="each entry must have 'pose' (17, 3) mm")
        pose = np.asarray(entry["pose"], dtype=np.float64)
        if pose.shape != (COCO17.num_joints, 3) or not np.isfinite(pose).all():
            raise DisposeInputError(f"pose must be finite (17, 3), got shape {pose.shape}", file=path,
                                    field=f"[{n}].pose", fix="store COCO-17 joints in mm")
        v = np.asarray(entry.get("vis", np.ones((COCO17.num_joints, 3))))
        v = v[:, 0] if v.ndim == 2 else v
        if v.shape != (COCO17.num_joints,):
            raise DisposeInputError(f"vis has shape {v.shape}", file=path, field=f"[{n}].vis",
                                    fix="store (17, 3) or (17,) visibility flags")
        poses.append(pose)
        vis.append(v != 0)
    if not poses:
        return TrainingPoses(np.zeros((0, COCO17.num_joints, 3)), np.zeros((0, COCO17.num_joints), dtype=bool))
    return TrainingPoses(np.stack(poses), np.stack(vis))
