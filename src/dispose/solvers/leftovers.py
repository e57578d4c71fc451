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

from dataclasses import replace
from typing import Sequence

import numpy as np
import torch

from dispose.assignment.types import DUSTBIN, Association
from dispose.data.frames import ViewDetections
from dispose.geometry import Cameras
from dispose.solvers.mvpose import MvPoseConfig, solve_mvpose
from dispose.solvers.pose_triangulation import (PoseTriangulationConfig, TriangulatedPoses, merge_split_people,
                                                pose_distances, triangulate_people, unused_detections,
                                                without_people)

# the association whose left-overs are not re-associated: MvPose itself already matched every detection
MVPOSE_METHOD = "mvpose"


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
    rows = unused_detections(association, views)
    if sum(r.size > 0 for r in rows) < max(mvpose.min_cluster_views, min_views, 2):
        return association
    extra = solve_mvpose(cams, [det.take(r) for det, r in zip(views, rows)], mvpose)
    extra_edges, extra_scores = extra.edges.cpu().numpy(), extra.scores.cpu().numpy().astype(np.float64)
    edges = np.full(extra_edges.shape, DUSTBIN, dtype=np.int64)
    for v, r in enumerate(rows):
        has = extra_edges[:, v] >= 0
        edges[has, v] = r[extra_edges[has, v]]
    new = Association(edges=torch.from_numpy(edges), scores=torch.from_numpy(extra_scores), method=association.method)
    if duplicate_mm > 0:
        new = merge_split_people(cams, views, new, replace(triangulation, merge_split_mm=duplicate_mm))
    new = without_people(new, new.views_per_person().numpy() < min_views)
    if duplicate_mm > 0 and association.num_people and new.num_people:
        old_tri = tri if tri is not None else triangulate_people(cams, views, association, triangulation)
        new_tri = triangulate_people(cams, views, new, triangulation)
        new = without_people(new, (pose_distances(new_tri, old_tri) < duplicate_mm).any(1))
    if not new.num_people:
        return association
    edges, extra_scores = new.edges.numpy(), new.scores.numpy()
    scores = association.scores.double().cpu()
    floor = float(scores.min()) if scores.numel() else 1.0
    # affinities are in [0, 1]: below every found person, in their order
    added = extra_scores * floor if floor > 0 else floor - 1.0 + extra_scores
    return Association(edges=torch.cat([association.edges.cpu(), torch.from_numpy(edges)]),
                       scores=torch.cat([scores, torch.as_tensor(added, dtype=torch.float64)]),
                       method=association.method)
