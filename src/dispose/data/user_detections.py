"""A user's detection folder -> frames, whatever detector wrote it.

Supported layouts (see docs/formats.md), detected from the folder's content:

- ``coco``: one COCO keypoint-results JSON per camera, named after the camera
  (``<camera name>.json`` or ``<view index>.json``), ``image_id`` = frame index.
- ``body25``: one 4D-Association BODY25 text file per camera (``<name>.txt`` or
  ``<index>.txt``); file frame i is frame ``first_frame + i``; people are assembled
  by part-affinity grouping.
- ``voxelpose``: a ``pred_*.pkl`` with keys ``"{view}_{frame}"``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from dispose.checks import check_choice
from dispose.data.body25 import read_body25
from dispose.data.coco import read_coco_detections
from dispose.data.frames import Frame, ViewDetections
from dispose.data.paf_grouping import PafGroupingConfig, group_body25
from dispose.data.skeletons import to_face5, to_panoptic15
from dispose.data.voxelpose_pkl import read_voxelpose_predictions
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

LAYOUTS = ("auto", "coco", "body25", "voxelpose")


def _per_camera_files(directory: Path, cams: Cameras, suffix: str) -> list[Path] | None:
    for names in (list(cams.names), [str(v) for v in range(cams.num_views)]):
        files = [directory / f"{n}{suffix}" for n in names]
        if all(f.is_file() for f in files):
            return files
    return None


def detect_layout(directory: Path, cams: Cameras) -> str:
    """The layout of a detection folder (one of :data:`LAYOUTS` except ``auto``)."""
    if not directory.is_dir():
        raise DisposeInputError("detections folder does not exist", file=directory, field="--detections",
                                fix="pass the folder holding one detection file per camera")
    if sorted(directory.glob("pred_*.pkl")):
        return "voxelpose"
    if _per_camera_files(directory, cams, ".json"):
        return "coco"
    if _per_camera_files(directory, cams, ".txt"):
        return "body25"
    raise DisposeInputError(
        f"no detection files for cameras {list(cams.names)}", file=directory, field="--detections",
        fix="put one COCO JSON (<camera>.json) or BODY25 text file (<camera>.txt) per camera there, "
            "or a VoxelPose pred_*.pkl")


def load_user_frames(directory: str | Path, cams: Cameras, layout: str = "auto", min_score: float = 0.0,
                     frames: Sequence[int] | None = None, first_frame: int = 0,
                     grouping: PafGroupingConfig = PafGroupingConfig()) -> list[Frame]:
    """Frames (sorted by index) of a detection folder for the rig ``cams``.

    A frame index present for some cameras only gets empty views for the others.
    """
    directory = Path(directory)
    check_choice(layout, LAYOUTS, "layout", "detection layout")
    if layout == "auto":
        layout = detect_layout(directory, cams)
    V = cams.num_views
    if layout == "coco":
        per_frame = read_coco_detections(directory, _coco_names(directory, cams), min_score=min_score)
    elif layout == "voxelpose":
        pkl = sorted(directory.glob("pred_*.pkl"))[0]
        per_frame = read_voxelpose_predictions(pkl, V, frames)
    else:
        files = _per_camera_files(directory, cams, ".txt")
        if files is None:
            raise DisposeInputError("missing BODY25 files", file=directory, field="--detections",
                                    fix=f"one <camera>.txt per camera {list(cams.names)}")
        seqs = [read_body25(f, tuple(cams.image_size[v].tolist()), first_frame) for v, f in enumerate(files)]
        indices = sorted(set().union(*(set(s.frame_indices) for s in seqs)))
        per_frame = {}
        for f in indices:
            views = []
            for s in seqs:
                if f not in s.frame_indices:
                    views.append(ViewDetections.empty())
                    continue
                bf = s.frame(f)
                people = group_body25(bf.candidates, bf.pafs, grouping)
                views.append(ViewDetections(poses=to_panoptic15(people, "body25"), candidates=bf.candidates,
                                            pafs=bf.pafs, source_joint_set="body25",
                                            face=to_face5(people, "body25")))
            per_frame[f] = tuple(views)
    wanted = sorted(per_frame) if frames is None else list(frames)
    missing = [f for f in wanted if f not in per_frame]
    if missing:
        raise DisposeInputError(f"frame(s) {missing[:5]} have no detections", file=directory, field="frames",
                                fix=f"ask for frames among {sorted(per_frame)[:3]}...{sorted(per_frame)[-3:]}")
    return [Frame(index=int(f), cameras=cams, views=_min_score(per_frame[f], min_score),
                  meta={"detections": layout}) for f in wanted]


def _coco_names(directory: Path, cams: Cameras) -> list[str]:
    if all((directory / f"{n}.json").is_file() for n in cams.names):
        return list(cams.names)
    return [str(v) for v in range(cams.num_views)]


def _min_score(views: tuple[ViewDetections, ...], min_score: float) -> tuple[ViewDetections, ...]:
    if min_score <= 0:
        return views
    out = []
    for v in views:
        poses = v.poses.copy()
        poses[poses[..., 2] < min_score] = 0.0
        keep = (poses[..., 2] > 0).any(-1)
        face = None
        if v.face is not None:
            face = v.face.copy()
            face[face[..., 2] < min_score] = 0.0
            face = face[keep]
        out.append(ViewDetections(poses=poses[keep], candidates=v.candidates, pafs=v.pafs,
                                  source_joint_set=v.source_joint_set, face=face))
    return tuple(out)
