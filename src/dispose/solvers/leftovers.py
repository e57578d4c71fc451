"""People among the detections that an association left over (e.g. people hidden below the waist).

The root-based associations (COMPOSE, Stage I) need each detection's root (mid-hip, or a hip): a person
whose lower body a desk or an operating table hides in all cameras but one, or in all, gives them no
multi-view root and is not found; the pipeline's attach step only completes people found elsewhere.
:func:`associate_leftovers` runs the MvPose matching (which uses every joint) on the detections no person
uses, and adds the people it finds there: clusters of one person that the matching split (no view in
common, poses within ``duplicate_mm``) are merged, and a new person that lies on a person already found
is that person (with detections that did not attach) and is left out. The pipeline then checks them like
every other person.

Legend: V views, P people, J joints (15, Panoptic). World mm, image px.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from dispose.assignment.types import DUSTBIN, Association
from dispose.data.frames import ViewDetections
from dispose.geometry import Cameras
from dispose.solvers.mvpose import MvPoseConfig, solve_mvpose
from dispose.solvers.pose_triangulation import PoseTriangulationConfig, TriangulatedPoses, triangulate_people

# the association whose left-overs are not re-associated: MvPose itself already matched every detection
MVPOSE_METHOD = "mvpose"


def _unused_rows(association: Association, views: Sequence[ViewDetections]) -> list[np.ndarray]:
    """Per view, the detection rows that no person of ``association`` uses."""
    out = []
    for v, det in enumerate(views):
        free = np.ones(det.num_detections, bool)
        used = association.edges[:, v].cpu().numpy()
        free[used[used >= 0]] = False
        out.append(np.nonzero(free)[0])
    return out


def _near_found(new: TriangulatedPoses, old: TriangulatedPoses, duplicate_mm: float) -> np.ndarray:
    """(P_new,) bool: the new person's median joint distance to some found person (joints valid in both)
    is below ``duplicate_mm``."""
    if old.poses.shape[0] == 0:
        return np.zeros(new.poses.shape[0], bool)
    d = np.linalg.norm(new.poses[:, None] - old.poses[None], axis=-1)  # (P_new, P_old, J) mm
    both = new.valid[:, None] & old.valid[None]
    med = np.array([[np.median(d[i, j][both[i, j]]) if both[i, j].any() else np.inf
                     for j in range(d.shape[1])] for i in range(d.shape[0])])
    return (med < duplicate_mm).any(1)


def _merge_split(cams: Cameras, views: Sequence[ViewDetections], edges: np.ndarray, scores: np.ndarray,
                 triangulation: PoseTriangulationConfig, duplicate_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge new people (P, V) without a view in common whose poses lie within ``duplicate_mm`` (the
    matching can split one person's few detections into two clusters), nearest pair first."""
    while edges.shape[0] > 1:
        assoc = Association(edges=torch.from_numpy(edges), scores=torch.from_numpy(scores), method="leftovers")
        tri = triangulate_people(cams, views, assoc, triangulation)
        best, pair = duplicate_mm, None
        for i in range(edges.shape[0]):
            for j in range(i + 1, edges.shape[0]):
                if ((edges[i] >= 0) & (edges[j] >= 0)).any():
                    continue
                both = tri.valid[i] & tri.valid[j]
                if both.any():
                    d = float(np.median(np.linalg.norm(tri.poses[i, both] - tri.poses[j, both], axis=-1)))
                    if d < best:
                        best, pair = d, (i, j)
        if pair is None:
            break
        i, j = pair
        edges[i] = np.maximum(edges[i], edges[j])  # disjoint views: DUSTBIN (-1) gives way
        scores[i] = max(scores[i], scores[j])
        edges, scores = np.delete(edges, j, 0), np.delete(scores, j)
    return edges, scores


def associate_leftovers(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                        mvpose: MvPoseConfig = MvPoseConfig(),
                        triangulation: PoseTriangulationConfig = PoseTriangulationConfig(),
                        duplicate_mm: float = 150.0, min_views: int = 3, tri: TriangulatedPoses | None = None
                        ) -> Association:
    """``association`` plus the people that MvPose finds among the detections it leaves unused.

    Args:
        cams: V cameras.
        views: V :class:`ViewDetections` (Panoptic-15 poses, px + score).
        association: P people (``edges`` (P, V) detection rows, -1 = none).
        mvpose: the matching's parameters (its clusters of >= ``min_cluster_views`` views are people).
        triangulation: how the new people are triangulated for the duplicate test.
        duplicate_mm: two new people without a common view whose median joint distance is below this
            are one (merged); a new person this near a found person is that person (its detections stay
            unused) (mm; 0 = neither test).
        min_views: a new person needs detections in at least this many views (two views of left-overs,
            e.g. a false positive and a misfit camera's detection, can meet by chance).
        tri: the triangulation of ``association`` (computed when None).

    Returns:
        A new :class:`Association` (the found people first, unchanged; then the new ones, each scored
        its MvPose affinity times the lowest score of the found people (when positive), so that it ranks
        below them), or
        ``association`` itself when nothing was added. An MvPose association is returned as it is.
    """
    if association.method == MVPOSE_METHOD:
        return association
    rows = _unused_rows(association, views)
    if sum(r.size > 0 for r in rows) < max(mvpose.min_cluster_views, min_views, 2):
        return association
    extra = solve_mvpose(cams, [det.take(r) for det, r in zip(views, rows)], mvpose)
    extra_edges = extra.edges.cpu().numpy()
    extra_edges, extra_scores = extra.edges.cpu().numpy(), extra.scores.cpu().numpy().astype(np.float64)
    edges = np.full(extra_edges.shape, DUSTBIN, dtype=np.int64)
    for v, r in enumerate(rows):
        has = extra_edges[:, v] >= 0
        edges[has, v] = r[extra_edges[has, v]]
    if duplicate_mm > 0:
        edges, extra_scores = _merge_split(cams, views, edges, extra_scores, triangulation, duplicate_mm)
    keep = (edges >= 0).sum(1) >= min_views
    if not keep.any():
        return association
    edges, extra_scores = edges[keep], extra_scores[keep]
    new = Association(edges=torch.from_numpy(edges), scores=torch.zeros(edges.shape[0], dtype=torch.float64),
                      method=association.method)
    if duplicate_mm > 0 and association.num_people:
        old_tri = tri if tri is not None else triangulate_people(cams, views, association, triangulation)
        fresh = ~_near_found(triangulate_people(cams, views, new, triangulation), old_tri, duplicate_mm)
        edges, extra_scores = edges[fresh], extra_scores[fresh]
        if not fresh.any():
            return association
    scores = association.scores.double().cpu()
    floor = float(scores.min()) if scores.numel() else 1.0
    # affinities are in [0, 1]: below every found person, in their order
    added = extra_scores * floor if floor > 0 else floor - 1.0 + extra_scores
    return Association(edges=torch.cat([association.edges.cpu(), torch.from_numpy(edges)]),
                       scores=torch.cat([scores, torch.as_tensor(added, dtype=torch.float64)]),
                       method=association.method)
