"""Shelf and Campus (Belagiannis et al., CVPR 2014): ground truth, splits and a frame loader.

A Shelf/Campus data directory holds ``calibration_<dataset>.json`` (VoxelPose
layout, mm), optionally ``actorsGT.mat`` (metres, 14 joints), optionally 2D
detections, either ``openpose_body25/{0..V-1}.txt`` (4D Association BODY25
candidates + PAFs, test frames only) or a VoxelPose ``pred_*.pkl``, and
optionally the images ``Camera{v}/...``. See ``docs/formats.md``.

>>> len(SHELF_TEST_FRAMES), len(CAMPUS_TEST_FRAMES)
(301, 222)
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import scipy.io

from dispose.checks import check_choice
from dispose.data.body25 import read_body25
from dispose.data.calibration import M_TO_MM, read_voxelpose_calibration
from dispose.data.frames import Frame, GroundTruth, ViewDetections
from dispose.data.paf_grouping import PafGroupingConfig, group_body25
from dispose.data.skeletons import SHELF14, to_face5, to_panoptic15
from dispose.data.voxelpose_pkl import read_voxelpose_predictions
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

# release: shelf_utils.py / configs (test 300..600 inclusive; train = the rest)
SHELF_TEST_FRAMES = range(300, 601)
# release: Campus test 350..470 and 650..750 inclusive
CAMPUS_TEST_FRAMES = tuple(range(350, 471)) + tuple(range(650, 751))


@dataclass(frozen=True)
class ShelfCampusSpec:
    """Fixed facts of one dataset (release: shelf_utils.py, configs/data/*.yaml)."""

    name: str
    num_views: int
    image_size: tuple[int, int]  # (W, H) px
    num_frames: int
    test_frames: tuple[int, ...]
    image_pattern: str  # relative to the data dir; {cam}, {frame}
    body25_first_frame: int  # dataset index of the first frame in openpose_body25/*.txt


SPECS = {
    "shelf": ShelfCampusSpec("shelf", 5, (1032, 776), 3200, tuple(SHELF_TEST_FRAMES),
                             "Camera{cam}/img_{frame:06d}.png", SHELF_TEST_FRAMES.start),
    "campus": ShelfCampusSpec("campus", 3, (360, 288), 2000, CAMPUS_TEST_FRAMES,
                              "Camera{cam}/campus4-c{cam}-{frame:05d}.png", CAMPUS_TEST_FRAMES[0]),
}
DETECTION_SOURCES = ("auto", "body25", "voxelpose", "none")


def get_spec(dataset: str) -> ShelfCampusSpec:
    check_choice(dataset, SPECS, "dataset")
    return SPECS[dataset]


def split_frames(dataset: str, split: str, num_frames: int | None = None) -> tuple[int, ...]:
    """Frame indices of ``split`` (``"test"``, ``"train"`` or ``"all"``) of ``dataset``."""
    spec = get_spec(dataset)
    n = spec.num_frames if num_frames is None else num_frames
    test = set(spec.test_frames)
    if split == "test":
        return spec.test_frames
    if split == "train":
        return tuple(f for f in range(n) if f not in test)
    if split == "all":
        return tuple(range(n))
    raise DisposeInputError(f"unknown split '{split}'", field="split", fix="use 'test', 'train' or 'all'")


# ----------------------------------------------------------------------------- ground truth
def read_actors_gt(path: str | Path) -> list[GroundTruth]:
    """Read ``actorsGT.mat``: one :class:`GroundTruth` per frame, (P, 14, 3) mm, SHELF14 order.

    ``actor3D`` is a 1xA cell of actors, each a cell with one (14, 3) pose in metres per
    frame, empty where the actor is absent; absent actors are dropped. ``ids`` are actor
    indices ``0..A-1``; all joints of a present actor are visible.
    """
    path = Path(path)
    if not path.is_file():
        raise DisposeInputError("ground-truth file not found", file=path, fix="check the data directory")
    try:
        mat = scipy.io.loadmat(str(path))
    except (ValueError, OSError, NotImplementedError, IndexError, TypeError,
            scipy.io.matlab.MatReadError) as exc:  # what scipy raises on damaged or foreign files
        raise DisposeInputError(f"not a readable MATLAB file ({exc})", file=path, fix="use the original actorsGT.mat"
                                ) from None
    if "actor3D" not in mat:
        raise DisposeInputError("missing variable", file=path, field="actor3D", fix="use the original actorsGT.mat")
    actors = np.asarray(mat["actor3D"]).reshape(-1)
    cells = [np.asarray(a).reshape(-1) for a in actors]
    lengths = {len(c) for c in cells}
    if len(lengths) != 1:
        raise DisposeInputError(f"actors have different frame counts {sorted(lengths)}", file=path,
                                field="actor3D", fix="use the original actorsGT.mat")
    J = SHELF14.num_joints
    frames = []
    for f in range(lengths.pop()):
        poses, ids = [], []
        for a, cell in enumerate(cells):
            pose = np.asarray(cell[f], dtype=np.float64)
            if pose.size == 0:
                continue
            if pose.shape != (J, 3) or not np.isfinite(pose).all():
                bad = int((~np.isfinite(pose)).sum()) if pose.shape == (J, 3) else 0
                got = f"{bad} NaN/inf values" if bad else f"shape {pose.shape}"
                raise DisposeInputError(f"actor {a}, frame {f}: expected a finite ({J}, 3) pose, got {got}",
                                        file=path, field="actor3D", fix="use the original actorsGT.mat")
            poses.append(pose * M_TO_MM)
            ids.append(a)
        P = len(poses)
        frames.append(GroundTruth(poses=np.stack(poses) if P else np.zeros((0, J, 3)),
                                  visible=np.ones((P, J), dtype=bool), ids=np.asarray(ids, dtype=np.int64),
                                  joint_set=SHELF14.name))
    return frames


# ----------------------------------------------------------------------------- detections
def _detect_source(data_dir: Path, spec: ShelfCampusSpec, detections: str) -> str:
    check_choice(detections, DETECTION_SOURCES, "detections", "detection source")
    if detections != "auto":
        return detections
    body25 = [(data_dir / "openpose_body25" / f"{v}.txt").is_file() for v in range(spec.num_views)]
    if all(body25):
        return "body25"
    if any(body25):  # not "no detections": name the missing files
        missing = [f"{v}.txt" for v, there in enumerate(body25) if not there]
        raise DisposeInputError(f"BODY25 detection file(s) {missing} are missing (the other cameras' are there)",
                                file=data_dir / "openpose_body25", field="detections",
                                fix=f"put one BODY25 file per camera, 0.txt..{spec.num_views - 1}.txt, there")
    if sorted(data_dir.glob("pred_*.pkl")):
        return "voxelpose"
    return "none"


def _body25_views(data_dir: Path, cams: Cameras, spec: ShelfCampusSpec, frames: Sequence[int],
                  grouping: PafGroupingConfig) -> dict[int, tuple[ViewDetections, ...]]:
    seqs = []
    for v in range(cams.num_views):
        seqs.append(read_body25(data_dir / "openpose_body25" / f"{v}.txt", tuple(cams.image_size[v].tolist()),
                                spec.body25_first_frame))
        for f in frames:  # fail on a missing frame before parsing the other cameras
            seqs[-1].frame(f)
    out = {}
    for f in frames:
        views = []
        for seq in seqs:
            bf = seq.frame(f)
            people = group_body25(bf.candidates, bf.pafs, grouping)
            views.append(ViewDetections(poses=to_panoptic15(people, "body25"), candidates=bf.candidates,
                                        pafs=bf.pafs, source_joint_set="body25", face=to_face5(people, "body25")))
        out[f] = tuple(views)
    return out


def _voxelpose_views(data_dir: Path, spec: ShelfCampusSpec, frames: Sequence[int]
                     ) -> dict[int, tuple[ViewDetections, ...]]:
    preferred = data_dir / f"pred_{spec.name}_maskrcnn_hrnet_coco.pkl"
    pkls = [preferred] if preferred.is_file() else sorted(data_dir.glob("pred_*.pkl"))
    if not pkls:
        raise DisposeInputError("no VoxelPose prediction pickle", file=data_dir, field="pred_*.pkl",
                                fix=f"put pred_{spec.name}_maskrcnn_hrnet_coco.pkl in the data directory")
    return read_voxelpose_predictions(pkls[0], spec.num_views, frames)


def load_shelf_campus(data_dir: str | Path, dataset: str = "shelf", split: str = "test", detections: str = "auto",
                      frames: Iterable[int] | None = None,
                      grouping: PafGroupingConfig = PafGroupingConfig()) -> list[Frame]:
    """Load Shelf or Campus frames with cameras, 2D detections and ground truth where available.

    Args:
        data_dir: the dataset directory (see the module docstring).
        dataset: ``"shelf"`` or ``"campus"``.
        split: ``"test"``, ``"train"`` or ``"all"``; ignored when ``frames`` is given.
        detections: ``"auto"`` (BODY25 files if present, else a ``pred_*.pkl``, else none),
            ``"body25"``, ``"voxelpose"`` or ``"none"`` (empty views).
        frames: explicit frame indices; each must exist in the ground truth (or the
            dataset's frame count without it) and in the detection source.
        grouping: thresholds of the BODY25 PAF grouping.

    Returns:
        One :class:`Frame` per index. BODY25 views carry the grouped people as Panoptic-15
        ``poses`` (and their eyes and ears as ``face``) plus the raw ``candidates`` and ``pafs``;
        VoxelPose views carry ``face`` too; ``gt`` is SHELF14 mm or None.
    """
    data_dir = Path(data_dir)
    spec = get_spec(dataset)
    cams = read_voxelpose_calibration(data_dir / f"calibration_{spec.name}.json", image_size=spec.image_size)
    if cams.num_views != spec.num_views:
        raise DisposeInputError(f"{cams.num_views} cameras, {spec.name} has {spec.num_views}",
                                file=data_dir / f"calibration_{spec.name}.json", field="cameras",
                                fix="use the dataset's own calibration")
    gt_path = data_dir / "actorsGT.mat"
    gts = read_actors_gt(gt_path) if gt_path.is_file() else None
    num_frames = len(gts) if gts is not None else spec.num_frames
    wanted = split_frames(spec.name, split) if frames is None else tuple(int(f) for f in frames)
    bad = [f for f in wanted if not 0 <= f < num_frames]
    if bad:
        raise DisposeInputError(f"frame(s) {bad[:5]}{'...' if len(bad) > 5 else ''} do not exist "
                                f"({spec.name} here has frames 0..{num_frames - 1})",
                                file=gt_path if gts is not None else data_dir, field="frames",
                                fix="ask for existing frames (a cut dataset renumbers its frames from 0)")
    source = _detect_source(data_dir, spec, detections)
    if source == "body25":
        views = _body25_views(data_dir, cams, spec, wanted, grouping)
    elif source == "voxelpose":
        views = _voxelpose_views(data_dir, spec, wanted)
    else:
        views = {f: tuple(ViewDetections.empty() for _ in range(spec.num_views)) for f in wanted}
    out = []
    for f in wanted:
        paths = tuple(data_dir / spec.image_pattern.format(cam=v, frame=f) for v in range(spec.num_views))
        out.append(Frame(index=f, cameras=cams, views=views[f], gt=None if gts is None else gts[f],
                         image_paths=tuple(p if p.is_file() else None for p in paths),
                         meta={"dataset": spec.name, "split": split if frames is None else "custom",
                               "detections": source}))
    return out
