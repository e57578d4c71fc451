"""Pseudo-label generation: associate, triangulate, filter and curate frames, then write them.

The file format is :mod:`dispose.solvers.pseudo_label_format` (see ``docs/pseudo_labels.md``).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.solvers.anatomy import AnatomyConfig, filter_skeletons
from dispose.solvers.pose_triangulation import (PoseTriangulationConfig, merge_split_people,
                                                retriangulate_without_worst_view, triangulate_people)
from dispose.solvers.pseudo_label_format import (FORMAT_NAME, FORMAT_VERSION, NUM_JOINTS, PseudoLabelFrame,
                                                 PseudoLabels, PseudoLabelWriter, read_pseudo_labels)
from dispose.solvers.registry import Solver

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "PseudoLabelFrame", "PseudoLabels", "PseudoLabelWriter",
           "read_pseudo_labels", "CurationConfig", "curate_pseudo_2d", "PseudoLabelConfig", "PseudoLabelSummary",
           "label_frame", "labelling_config", "generate_pseudo_labels"]


# --------------------------------------------------------------------------- curation
@dataclass(frozen=True)
class CurationConfig:
    """Parameters of :func:`curate_pseudo_2d` (release ``process_pseudo_2d``)."""

    confidence_threshold: float = 0.3  # release: 2D and 3D joints count as confident at >= 0.3
    agreement_px: float = 16.0  # release: reprojection within 16^2 px^2 of the 2D joint = agreement


def curate_pseudo_2d(cams: Cameras, poses2d: Sequence[np.ndarray], edges: np.ndarray, poses3d: np.ndarray,
                     conf3d: np.ndarray, cfg: CurationConfig = CurationConfig()) -> tuple[np.ndarray, ...]:
    """Reconcile 2D detections with the pseudo-3D reprojection, per joint (release ``process_pseudo_2d``).

    For each detection assigned to a person, per joint: keep the 2D joint if it and the 3D joint
    are confident and the reprojection is inside the image and within ``agreement_px``; otherwise,
    if the 3D joint is confident and its reprojection inside the image, replace the 2D joint by
    the reprojection with the 3D score; if both are confident but the reprojection is outside the
    image and disagrees, drop the joint (zeros). Unassigned detections and other joints are unchanged.

    Args:
        cams: V cameras; poses2d: V arrays (N_v, 15, 3) px + score; edges: (P, V), -1 = dustbin;
        poses3d: (P, 15, 3) mm; conf3d: (P, 15) (0 for people to ignore).

    Returns:
        V curated arrays (N_v, 15, 3).
    """
    out = tuple(np.array(p, dtype=np.float64, copy=True) for p in poses2d)
    if edges.shape[0] == 0:
        return out
    uv, depth = cams.project(torch.as_tensor(poses3d, dtype=cams.dtype))
    inside = (cams.inside_image(uv) & (depth > 0)).cpu().numpy()  # (V, P, J)
    uv = uv.cpu().numpy()
    ok3d = conf3d >= cfg.confidence_threshold  # (P, J)
    for v in range(cams.num_views):
        people = np.nonzero(edges[:, v] >= 0)[0]
        if not len(people):
            continue
        d = out[v][edges[people, v]]  # (p, J, 3)
        ok2d = d[..., 2] >= cfg.confidence_threshold
        agree = ((uv[v, people] - d[..., :2]) ** 2).sum(-1) <= cfg.agreement_px ** 2
        ins, c3 = inside[v, people], ok3d[people]
        keep = ok2d & c3 & ins & agree
        replace = ~keep & c3 & ins
        drop = ok2d & c3 & ~ins & ~agree
        new = d.copy()
        new[replace] = np.concatenate([uv[v, people][replace], conf3d[people][replace][:, None]], axis=-1)
        new[drop] = 0.0
        out[v][edges[people, v]] = new
    return out


# --------------------------------------------------------------------------- generation
@dataclass(frozen=True)
class PseudoLabelConfig:
    """Settings of :func:`generate_pseudo_labels`."""

    triangulation: PoseTriangulationConfig = field(default_factory=PoseTriangulationConfig)
    anatomy: AnatomyConfig = field(default_factory=AnatomyConfig)
    curation: CurationConfig = field(default_factory=CurationConfig)
    anatomical_filter: bool = True  # release: compose.process_frame with an AnatomicalFilter
    repair_by_retriangulation: bool = True  # ours: implausible joints first lose their worst view
    curate_2d: bool = True  # release: process_pseudo_2d (applied at training time there)
    chunk_size: int = 256  # ours: frames per chunk file


@dataclass(frozen=True)
class PseudoLabelSummary:
    """Statistics of one :func:`generate_pseudo_labels` call (over the frames it processed).

    Attributes:
        num_frames: frames processed now; num_skipped: frames already in the directory.
        people_per_frame: histogram {number of accepted people: frames}.
        camera_use: (4, V) per camera, over the frames where some person was accepted and it has
            detections: its detections that an accepted person uses, its detections, those frames, and
            the accepted people in them.
        views_per_person: histogram {views: accepted people}.
        num_people: accepted people; rejected_skeletons: people rejected by the anatomical filter.
        seconds: wall time.
    """

    num_frames: int
    num_skipped: int
    people_per_frame: dict[int, int]
    views_per_person: dict[int, int]
    num_people: int
    rejected_skeletons: int
    seconds: float
    camera_use: np.ndarray = field(default_factory=lambda: np.zeros((4, 0), np.int64))


class LabellingInterrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during :func:`generate_pseudo_labels`; ``saved`` frames are in ``path``."""

    def __init__(self, saved: int, path: Path):
        super().__init__(f"{saved} labelled frame{'' if saved == 1 else 's'} saved in {path}; run the same "
                         "command again to resume")
        self.saved = saved
        self.path = path


def label_frame(frame: Frame, solve: Solver, cfg: PseudoLabelConfig = PseudoLabelConfig()) -> PseudoLabelFrame:
    """Associate, triangulate, filter and curate one frame."""
    cams, views = frame.cameras, tuple(frame.views)
    for v, det in enumerate(views):
        if det.poses.ndim != 3 or det.poses.shape[1:] != (NUM_JOINTS, 3):
            raise DisposeInputError(f"frame {frame.index} view {v}: poses have shape {det.poses.shape}",
                                    field="poses", fix="convert detections to Panoptic-15 (N, 15, 3) first")
    # one person that the solver split into clusters of disjoint views is one person (MvPose's z-scored
    # affinity does so with a lone person; PoseTriangulationConfig.merge_split_mm)
    found = solve(cams, views)
    tri = triangulate_people(cams, views, found, cfg.triangulation)
    assoc = merge_split_people(cams, views, found, cfg.triangulation, tri)
    if assoc is not found:
        tri = triangulate_people(cams, views, assoc, cfg.triangulation)
    poses, conf = tri.poses, tri.joint_conf * tri.valid
    keep = np.ones(assoc.num_people, dtype=bool)
    if cfg.anatomical_filter and assoc.num_people:
        def retriangulate(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            new = retriangulate_without_worst_view(cams, views, assoc, tri, joints, cfg.triangulation)
            return new.poses, new.joint_conf * new.valid
        poses, conf, keep, _ = filter_skeletons(poses, conf, cfg.anatomy,
                                                retriangulate if cfg.repair_by_retriangulation else None)
    edges = assoc.edges.cpu().numpy()
    poses2d = tuple(det.poses for det in views)
    if cfg.curate_2d:
        poses2d = curate_pseudo_2d(cams, poses2d, edges, poses, conf * keep[:, None], cfg.curation)
    return PseudoLabelFrame(index=int(frame.index), poses2d=tuple(poses2d), correspondences=edges, poses3d=poses,
                            joint_conf=conf, person_valid=keep, person_score=assoc.scores.cpu().numpy())


def _histogram(values: Iterable[int]) -> dict[int, int]:
    vals, counts = np.unique(np.fromiter(values, dtype=np.int64), return_counts=True)
    return {int(v): int(c) for v, c in zip(vals, counts)}


def labelling_config(cfg: PseudoLabelConfig = PseudoLabelConfig(), run: dict | None = None) -> dict:
    """The settings stored in ``index.json["config"]``, compared on resume: ``cfg`` (less ``chunk_size``)
    and, when given, ``run`` (the solver and where the frames and detections came from)."""
    settings = asdict(cfg)
    settings.pop("chunk_size")  # storage only: resuming with another chunk size is fine
    return {"pseudo_labels": settings} if run is None else {"pseudo_labels": settings, "run": run}


def generate_pseudo_labels(frames: Sequence[Frame], solve: Solver, out_path: str | Path,
                           cfg: PseudoLabelConfig = PseudoLabelConfig(), resume: bool = True,
                           progress: bool = True, run: dict | None = None) -> PseudoLabelSummary:
    """Label ``frames`` with ``solve`` (e.g. ``functools.partial(solve_mvpose, cfg=...)``) into ``out_path``.

    Frames whose index the directory already holds are skipped when ``resume`` (an interrupted
    run loses at most its last unflushed chunk). All frames must share one camera rig size V.
    ``run``: a JSON-serialisable description of the other settings that change the labels (the
    solver and its settings, the data, the detection seed); ``solve`` itself cannot be compared,
    so pass ``run`` to have a resume with another solver or data refused.
    """
    if not frames:
        raise DisposeInputError("no frames to label", field="frames", fix="pass at least one Frame")
    V = frames[0].num_views
    start = time.perf_counter()
    people, views_pp, rejected, skipped = [], [], 0, 0
    camera_use = np.zeros((4, V), np.int64)
    writer = PseudoLabelWriter(out_path, V, frames[0].cameras.names, labelling_config(cfg, run),
                               cfg.chunk_size, resume)
    try:
        with writer:
            for frame in tqdm(frames, desc="pseudo-labels", disable=not progress):
                if frame.num_views != V:
                    raise DisposeInputError(f"frame {frame.index} has {frame.num_views} views, the first has {V}",
                                            field="views", fix="write each camera rig to its own directory")
                if frame.index in writer:
                    skipped += 1
                    continue
                rec = label_frame(frame, solve, cfg)
                writer.add(rec)
                people.append(int(rec.person_valid.sum()))
                views_pp.extend((rec.correspondences[rec.person_valid] >= 0).sum(1).tolist())
                rejected += int((~rec.person_valid).sum())
                if rec.person_valid.any():
                    n = np.array([len(v.poses) for v in frame.views])
                    people_now = int(rec.person_valid.sum())
                    camera_use += np.stack([(rec.correspondences[rec.person_valid] >= 0).sum(0), n, n > 0,
                                            np.where(n > 0, people_now, 0)])
    except KeyboardInterrupt:  # leaving the with block flushed the buffered frames
        raise LabellingInterrupted(len(writer.written), Path(out_path)) from None
    return PseudoLabelSummary(num_frames=len(people), num_skipped=skipped, people_per_frame=_histogram(people),
                              views_per_person=_histogram(views_pp), num_people=int(sum(people)),
                              rejected_skeletons=rejected, seconds=time.perf_counter() - start,
                              camera_use=camera_use)
