"""Triangulate the full 3D pose of every associated person.

Given an :class:`~dispose.assignment.types.Association` (which detection of each view
belongs to which person) the 2D detections are gathered into ``(V, P, J, 2)`` and every
joint of every person is triangulated at once by a confidence-weighted DLT
(:func:`dispose.geometry.triangulate`): a view takes part in a joint when its 2D score is
at least ``confidence_threshold`` (weight = score). Then, as the release's
``triangulate_final_poses_with_worst_view_dropout``, the view with the largest reprojection
error is dropped when that error exceeds ``dropout_threshold_px`` and more than
``min_views`` views remain, and the joint is re-triangulated
(:func:`dispose.geometry.triangulate_robust`, whose surviving per-view weights give
``joint_conf`` and ``num_views``).

When every view that has detections also carries face keypoints
(:attr:`~dispose.data.frames.ViewDetections.face`, FACE5: nose, eyes, ears), they are
triangulated in the same call into :attr:`TriangulatedPoses.face`, with their own score
threshold ``face_confidence_threshold``; they are used only to synthesize the Shelf/Campus head.

:func:`drop_outlier_views` removes, per person, the view whose detection as a whole
disagrees with the person's triangulation (median joint reprojection error above
``view_outlier_px``): an association error rather than a joint-level 2D error.
:func:`drop_inconsistent_pairs` removes the people of two views that are not one person (their
detections do not fit one pose, or one of them is another person's), e.g. an onlooker whom one
camera alone sees, paired with another person's detection; :func:`attach_unassociated_detections`
gives a view's left-over detection to the person whose projection it matches.

Legend: V views, P people, J joints (15, Panoptic), F = 5 face keypoints. World mm, image px.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from dispose.data.frames import ViewDetections
from dispose.data.skeletons import FACE5, PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, reprojection_error, triangulate_robust
from dispose.assignment.types import Association

# pose_distances: fewer joints valid in both people than this give no distance (inf): one or two joints
# cannot say that two partial poses are one person
MIN_COMMON_JOINTS = 3
# attach_unassociated_detections: the cost of a pair that does not match (px); larger than any sum of
# matched costs, so that the one-to-one assignment keeps as many matching pairs as it can
UNMATCHED_COST = 1e9


@dataclass(frozen=True)
class PoseTriangulationConfig:
    """Parameters of :func:`triangulate_people`."""

    confidence_threshold: float = 0.3  # release: triangulate_final_poses_with_worst_view_dropout, conf >= 0.3
    # release: worst view dropped when its squared error >= 16^2 px^2 (PrepareConfig also lists 64^2)
    dropout_threshold_px: float = 16.0
    min_views: int = 2  # release: drop only while more than 2 views remain
    max_drops: int = 1  # release: one dropout, then re-triangulate
    # ours: face keypoints (not in the release) only place the head, whose fallback without both ears
    # (the nose) is worse than a low-score ear; so every view that detects them takes part, weighted by score
    face_confidence_threshold: float = 0.0
    # ours (drop_outlier_views): a person's view whose median joint reprojection error exceeds this is a
    # wrong detection for that person and leaves it (2x dropout_threshold_px; 0 = off)
    view_outlier_px: float = 32.0
    view_outlier_min_joints: int = 3  # ours: the median needs at least this many joints of the view
    # ours (attach_unassociated_detections): a left-over detection joins a person only when every other
    # person's projection is more than this many times farther from it (median px; 0 = no such test):
    # in crowds it is often the detection of an overlapping person whose association took another one.
    # 1.5 removed the one wrong of 197 attachments on crowded synthetic frames (roots >= 35 cm apart)
    # and changed no score on Shelf, Panoptic or the synthetic test set (docs/results.md)
    attach_ambiguity_ratio: float = 1.5
    # ours (drop_inconsistent_pairs): a person of only min_views views whose median joint reprojection
    # error exceeds this is two people's detections (e.g. an onlooker that one camera alone sees, with
    # another person's detection) and is removed (px; 0 = off). Real two-view people on Shelf: <= 10.2 px
    pair_outlier_px: float = 16.0
    # ours (drop_inconsistent_pairs): such a person is also removed when a person of more views, without
    # a detection in that view, matches one of its detections (it is that person's)
    pair_reclaim: bool = True
    # ours: ... only when that person is nearer to the camera than the pair's point (it would hide the
    # point there). Off: fewer ghosts and no true person lost on any measured set, but a real two-view
    # person right in front of another one may go (docs/results.md, "Two-view people")
    pair_reclaim_nearer_only: bool = False
    # ours (drop_inconsistent_pairs): such a person is also removed when each of its detections matches a
    # different person of at least as many views without a detection in that view: two people that the
    # association split into pairs, crossed with a third pair made of their missing detections (Stage I
    # on three neighbouring cameras; docs/results.md, "Two-view people")
    pair_cross_reclaim: bool = True
    # ours, opt-in (drop_unseen_pairs, after the left-over steps): a person of min_views views is removed when
    # it lies wholly inside the image, in front, of at least this many other cameras, none of which has a
    # detection within view_outlier_px of its projection (median joint error): no camera that should see it
    # does, e.g. the detections of two cameras whose files were swapped. Off (0) by default: a real person
    # hidden by objects (shelves, equipment) from all but two cameras looks the same; with 2 it removed 4-11
    # people of two views on Shelf, none near an annotated actor (docs/results.md, "Two-view people")
    pair_unseen_views: int = 0
    # ours (merge_split_people): two people without a view in common whose poses lie within this median joint
    # distance are one person whose detections the association split (MvPose's z-scored affinity does so
    # with a lone person: two clusters of its views) and are merged (mm; 0 = off)
    merge_split_mm: float = 150.0


@dataclass(frozen=True)
class TriangulatedPoses:
    """3D poses of P people.

    Attributes:
        poses: (P, J, 3) world mm (0 where not ``valid``).
        joint_conf: (P, J) mean 2D score over the views used (0 where not ``valid``).
        num_views: (P, J) number of views used.
        valid: (P, J) True where at least ``min_views`` views were used.
        reproj_error: (P, J) mean reprojection error over the views used, px (0 where not valid).
        weights: (V, P, J) the final per-view weights (2D score, 0 = view not used).
        face: optional (P, 5, 3) world mm face keypoints (FACE5 order; 0 where not valid), None when
            the detections have no face keypoints.
        face_valid: optional (P, 5) bool, as ``valid``.
        face_conf: optional (P, 5), as ``joint_conf``.
    """

    poses: np.ndarray
    joint_conf: np.ndarray
    num_views: np.ndarray
    valid: np.ndarray
    reproj_error: np.ndarray
    weights: np.ndarray
    face: np.ndarray | None = None
    face_valid: np.ndarray | None = None
    face_conf: np.ndarray | None = None

    @property
    def num_people(self) -> int:
        return int(self.poses.shape[0])


def gather_person_detections(views: Sequence[ViewDetections], association: Association,
                             num_joints: int = 15, face: bool = False) -> np.ndarray:
    """(V, P, J, 3) the 2D detection (x_px, y_px, score) of each person in each view; zeros at dustbins.

    With ``face=True`` the face keypoints (V, P, 5, 3) instead (every view with detections must have them).
    """
    edges = association.edges.cpu().numpy()
    P, V = edges.shape
    if V != len(views):
        raise DisposeInputError(f"association has {V} views but {len(views)} views of detections were given",
                                field="association.edges", fix="pass the views the association was solved on")
    out = np.zeros((V, P, FACE5.num_joints if face else num_joints, 3))
    for v, det in enumerate(views):
        has = edges[:, v] >= 0
        if has.any():
            if edges[has, v].max() >= det.num_detections:
                raise DisposeInputError(f"association refers to detection {edges[has, v].max()} of view {v}, "
                                        f"which has {det.num_detections}", field="association.edges",
                                        fix="pass the views the association was solved on")
            out[v, has] = (det.face if face else det.poses)[edges[has, v]]
    return out


def has_face(views: Sequence[ViewDetections]) -> bool:
    """True when every view with detections carries (N, 5, 3) face keypoints (and some view has detections)."""
    used = [v for v in views if v.num_detections > 0]
    return bool(used) and all(v.face is not None and v.face.shape == (v.num_detections, FACE5.num_joints, 3)
                              for v in used)


def triangulate_weighted(cams: Cameras, uv: torch.Tensor, weights: torch.Tensor,
                         cfg: PoseTriangulationConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted DLT with worst-view dropout.

    Args:
        cams: V cameras; uv: (V, *, 2) px; weights: (V, *) >= 0 (0 = view unused).

    Returns:
        points (*, 3) mm, valid (*,), the final weights (V, *).
    """
    res = triangulate_robust(cams, uv, weights, cfg.dropout_threshold_px, cfg.min_views, cfg.max_drops)
    return res.points, res.valid, res.weights


def triangulate_people(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                       cfg: PoseTriangulationConfig = PoseTriangulationConfig(),
                       extra_mask: np.ndarray | None = None) -> TriangulatedPoses:
    """Triangulate every joint of every associated person (vectorised over people and joints).

    Args:
        cams: V cameras.
        views: V :class:`ViewDetections`, (N_v, J, 3) px + score.
        association: (P, V) detection of each person per view.
        cfg: thresholds.
        extra_mask: optional (V, P, J) bool; False removes a view from a joint (used to
            re-triangulate joints without a given view).

    Returns:
        :class:`TriangulatedPoses`.
    """
    if len(views) != cams.num_views:
        raise DisposeInputError(f"{len(views)} views of detections for {cams.num_views} cameras", field="views",
                                fix="pass one ViewDetections per camera")
    J = views[0].poses.shape[1] if views else PANOPTIC15.num_joints
    det = gather_person_detections(views, association, J)  # (V, P, J, 3)
    P = det.shape[1]
    if P == 0:
        z = np.zeros((0, J))
        return TriangulatedPoses(np.zeros((0, J, 3)), z, z.astype(np.int64), z.astype(bool), z,
                                 np.zeros((cams.num_views, 0, J)))
    score = det[..., 2]
    w_np = np.where(score >= cfg.confidence_threshold, score, 0.0)
    if extra_mask is not None:
        w_np = np.where(extra_mask, w_np, 0.0)
    with_face = has_face(views)
    if with_face:  # one triangulation call for body and face: (V, P, J + 5, ...)
        fdet = gather_person_detections(views, association, face=True)
        det = np.concatenate([det, fdet], axis=2)
        score = det[..., 2]
        fw = np.where((fdet[..., 2] >= cfg.face_confidence_threshold) & (fdet[..., 2] > 0), fdet[..., 2], 0.0)
        w_np = np.concatenate([w_np, fw], 2)
    uv = torch.as_tensor(det[..., :2], dtype=cams.dtype)
    points, valid, w = triangulate_weighted(cams, uv, torch.as_tensor(w_np, dtype=cams.dtype), cfg)
    used = (w > 0) & valid[None]
    err = torch.where(used, reprojection_error(cams, points, uv), torch.zeros_like(w))
    n_used = used.sum(0)
    denom = n_used.clamp(min=1).to(w.dtype)
    conf = torch.where(used, torch.as_tensor(score, dtype=w.dtype), torch.zeros_like(w)).sum(0) / denom
    points = torch.where(valid[..., None], points, torch.zeros_like(points))
    points, conf, valid = points.cpu().numpy(), conf.cpu().numpy(), valid.cpu().numpy()
    weights = torch.where(used, w, torch.zeros_like(w)).cpu().numpy()
    face = {}
    if with_face:
        face = dict(face=points[:, J:], face_valid=valid[:, J:], face_conf=conf[:, J:])
    return TriangulatedPoses(poses=points[:, :J], joint_conf=conf[:, :J],
                             num_views=n_used.cpu().numpy().astype(np.int64)[:, :J], valid=valid[:, :J],
                             reproj_error=(err.sum(0) / denom).cpu().numpy()[:, :J], weights=weights[:, :, :J],
                             **face)


def retriangulate_without_worst_view(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                                     tri: TriangulatedPoses, joints: np.ndarray,
                                     cfg: PoseTriangulationConfig = PoseTriangulationConfig()) -> TriangulatedPoses:
    """Re-triangulate the flagged joints without the view whose reprojection error is largest.

    Args:
        tri: a previous :func:`triangulate_people` result for the same inputs.
        joints: (P, J) bool, the joints to repair (others keep their values).

    Returns:
        :class:`TriangulatedPoses` where flagged joints used one view fewer (invalid if fewer
        than ``min_views`` remain).
    """
    J = tri.poses.shape[1]
    det = gather_person_detections(views, association, J)
    uv = torch.as_tensor(det[..., :2], dtype=cams.dtype)
    err = reprojection_error(cams, torch.as_tensor(tri.poses, dtype=cams.dtype), uv).cpu().numpy()
    err = np.where(tri.weights > 0, err, -np.inf)
    worst = np.argmax(err, axis=0)  # (P, J)
    mask = np.ones_like(tri.weights, dtype=bool)
    mask &= ~((np.arange(cams.num_views)[:, None, None] == worst[None]) & joints[None])
    cfg_no_drop = PoseTriangulationConfig(cfg.confidence_threshold, cfg.dropout_threshold_px, cfg.min_views, 0)
    new = triangulate_people(cams, views, association, cfg_no_drop, extra_mask=mask & (tri.weights > 0))
    pick = joints[..., None]
    return TriangulatedPoses(
        poses=np.where(pick, new.poses, tri.poses), joint_conf=np.where(joints, new.joint_conf, tri.joint_conf),
        num_views=np.where(joints, new.num_views, tri.num_views), valid=np.where(joints, new.valid, tri.valid),
        reproj_error=np.where(joints, new.reproj_error, tri.reproj_error),
        weights=np.where(joints[None], new.weights, tri.weights), face=tri.face, face_valid=tri.face_valid,
        face_conf=tri.face_conf)


def _masked_median(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median over the last axis of the entries where ``mask`` (0 where none)."""
    n = mask.sum(-1)
    vals = np.sort(np.where(mask, x, np.inf), axis=-1)
    lo = np.take_along_axis(vals, np.maximum(n - 1, 0)[..., None] // 2, -1)[..., 0]
    hi = np.take_along_axis(vals, np.maximum(n, 1)[..., None] // 2 - (n[..., None] == 0), -1)[..., 0]
    return np.where(n > 0, 0.5 * (lo + hi), 0.0)


def _median_view_error(err: np.ndarray, score: np.ndarray, joints_ok: np.ndarray, cfg: PoseTriangulationConfig,
                       fill: float) -> np.ndarray:
    """Median of ``err`` (..., J) px over a detection's confident joints (score >= ``confidence_threshold``
    and > 0, where ``joints_ok``); ``fill`` where fewer than ``view_outlier_min_joints`` of them (the
    statistic of :func:`drop_outlier_views` and :func:`attach_unassociated_detections`)."""
    used = (score >= cfg.confidence_threshold) & (score > 0) & joints_ok
    return np.where(used.sum(-1) >= cfg.view_outlier_min_joints, _masked_median(err, used), fill)


def drop_outlier_views(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                       cfg: PoseTriangulationConfig = PoseTriangulationConfig(),
                       tri: TriangulatedPoses | None = None) -> Association:
    """Remove from each person its worst view when that whole detection disagrees with the person.

    The person is triangulated (or ``tri`` reused); for each view v of person p, the median
    reprojection error over its detected joints (score >= ``confidence_threshold``, also those
    the joint-level dropout removed; at least
    ``view_outlier_min_joints`` of them) is compared with ``view_outlier_px``. The view with the
    largest such median above the threshold leaves the person (edge set to -1), provided more
    than ``min_views`` views remain. One view per person per call.

    Returns:
        A new :class:`Association` (same people, scores and method), or ``association`` itself
        when no view was dropped.
    """
    if cfg.view_outlier_px <= 0 or association.num_people == 0:
        return association
    if tri is None:
        tri = triangulate_people(cams, views, association, cfg)
    det = gather_person_detections(views, association, tri.poses.shape[1])  # (V, P, J, 3)
    err = reprojection_error(cams, torch.as_tensor(tri.poses, dtype=cams.dtype),
                             torch.as_tensor(det[..., :2], dtype=cams.dtype)).cpu().numpy()  # (V, P, J)
    # every detected joint counts, also those the joint-level dropout removed
    med = _median_view_error(err, det[..., 2], tri.valid[None], cfg, -np.inf)  # (V, P)
    edges = association.edges.clone()
    worst = np.argmax(med, axis=0)  # (P,)
    worst_med = med[worst, np.arange(med.shape[1])]
    n_views = (edges >= 0).sum(1).cpu().numpy()
    drop = (worst_med > cfg.view_outlier_px) & (n_views > cfg.min_views)
    if not drop.any():
        return association
    for p in np.nonzero(drop)[0]:
        edges[p, int(worst[p])] = -1
    return Association(edges=edges, scores=association.scores, method=association.method)


def used_views(tri: TriangulatedPoses) -> np.ndarray:
    """(P, V) bool: the views whose detection gave at least one of the person's body joints a weight (a
    detection whose joints all lie below ``confidence_threshold`` is associated but not used)."""
    return (tri.weights > 0).any(-1).T


def drop_unused_views(association: Association, tri: TriangulatedPoses) -> Association:
    """Take from each person the detections of which its triangulation used no body joint
    (:func:`used_views`: all their joints below ``confidence_threshold``, e.g. a detector's
    low-score false positive that an association joined): they carry no evidence for the person, so
    that view counts as unseen (a left-over detection may then fill it).

    Returns:
        A new :class:`Association` (same people, scores and method), or ``association`` itself.
    """
    edges = association.edges.cpu().numpy()
    unused = (edges >= 0) & ~used_views(tri)
    if not unused.any():
        return association
    return Association(edges=torch.as_tensor(np.where(unused, -1, edges), dtype=association.edges.dtype),
                       scores=association.scores, method=association.method)


def drop_inconsistent_pairs(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                            tri: TriangulatedPoses, cfg: PoseTriangulationConfig = PoseTriangulationConfig()
                            ) -> Association:
    """Remove the people of only ``min_views`` used views (:func:`used_views`) that are not one person.

    With more views, :func:`drop_outlier_views` removes a disagreeing view; with ``min_views`` views
    none can go, and every pair of detections triangulates to *some* point: e.g. an onlooker whom
    one camera alone sees, paired with another person's detection in a second camera. Such a
    person is removed when

    - its median joint reprojection error (``tri.reproj_error`` over its valid joints) exceeds
      ``pair_outlier_px`` (the two detections do not fit one pose), or
    - (``pair_reclaim``) one of its detections belongs to a person of more views who has none in
      that view: that person's projection matches it (median joint error within ``view_outlier_px``,
      every other person ``attach_ambiguity_ratio`` times farther, as
      :func:`attach_unassociated_detections`); with ``pair_reclaim_nearer_only``, only when that
      person lies nearer to that camera (the pair's point would be hidden behind it), or
    - (``pair_cross_reclaim``) each of its used detections belongs in that sense to a different
      person of at least as many views: e.g. people ``(a0, a1, -)`` and ``(b0, -, b2)`` with the
      "person" ``(-, b1, a2)`` made of their missing detections.

    The removed people's detections are left over; :func:`attach_unassociated_detections` may give
    them to people without that view.

    Args:
        cams, views: the frame; association: (P, V) people; tri: their :func:`triangulate_people` result.

    Returns:
        A new :class:`Association` without those people (their scores too), or ``association`` itself.
    """
    if association.num_people == 0:
        return association
    edges = association.edges.cpu().numpy()
    used, pair = _two_view_people(tri, cfg)
    if not pair.any():
        return association
    drop = np.zeros_like(pair)
    if cfg.pair_outlier_px > 0:
        drop |= pair & (_masked_median(tri.reproj_error, tri.valid) > cfg.pair_outlier_px)
    if (cfg.pair_reclaim or cfg.pair_cross_reclaim) and cfg.view_outlier_px > 0 and len(edges) > 1:
        drop |= _pairs_explained_by_others(cams, views, edges, used, tri, pair & ~drop, drop, association.scores, cfg)
    return without_people(association, drop)


def _two_view_people(tri: TriangulatedPoses, cfg: PoseTriangulationConfig) -> tuple[np.ndarray, np.ndarray]:
    """(P, V) :func:`used_views` (a detection none of whose joints the triangulation used does not count)
    and (P,) bool: the people of at most ``min_views`` such views."""
    used = used_views(tri)
    return used, used.sum(1) <= cfg.min_views


def unused_detections(association: Association, views: Sequence[ViewDetections]) -> list[np.ndarray]:
    """Per view, the detection rows that no person of ``association`` uses (ascending)."""
    out = []
    for v, det in enumerate(views):
        free = np.ones(det.num_detections, bool)
        used = association.edges[:, v].cpu().numpy()
        free[used[used >= 0]] = False
        out.append(np.nonzero(free)[0])
    return out


def without_people(association: Association, drop: np.ndarray) -> Association:
    """``association`` without the people of (P,) bool ``drop`` (their scores too), or itself when none is."""
    if not drop.any():
        return association
    keep = torch.as_tensor(~drop)
    return Association(edges=association.edges[keep], scores=association.scores[keep], method=association.method)


def pose_distances(a: TriangulatedPoses, b: TriangulatedPoses) -> np.ndarray:
    """(P_a, P_b) median distance (mm) between the joints valid in both of each pair of people (inf when
    fewer than ``MIN_COMMON_JOINTS`` are)."""
    d = np.linalg.norm(a.poses[:, None] - b.poses[None], axis=-1)  # (P_a, P_b, J)
    both = a.valid[:, None] & b.valid[None]
    return np.where(both.sum(-1) >= MIN_COMMON_JOINTS, _masked_median(d, both), np.inf)


def merge_split_people(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                       cfg: PoseTriangulationConfig = PoseTriangulationConfig(),
                       tri: TriangulatedPoses | None = None) -> Association:
    """Merge people without a view in common whose poses lie within ``cfg.merge_split_mm`` (median joint
    distance, :func:`pose_distances`): one person whose detections the association split. Nearest pair
    first, one merge at a time (re-triangulated); the merged person keeps the higher score.

    Returns:
        A new :class:`Association`, or ``association`` itself when nothing was merged (or the test is off).
    """
    if cfg.merge_split_mm <= 0 or association.num_people < 2:
        return association
    current = association
    while current.num_people > 1:
        if tri is None:
            tri = triangulate_people(cams, views, current, cfg)
        edges = current.edges.cpu().numpy()
        d = pose_distances(tri, tri)
        shared = ((edges[:, None] >= 0) & (edges[None] >= 0)).any(-1)
        d[shared | np.tri(len(d), dtype=bool)] = np.inf  # pairs i < j without a common view
        if not (d < cfg.merge_split_mm).any():
            break
        i, j = np.unravel_index(np.argmin(d), d.shape)
        merged = edges.copy()
        merged[i] = np.maximum(edges[i], edges[j])  # disjoint views: the dustbin (-1) gives way
        scores = current.scores.clone()
        scores[i] = torch.maximum(scores[i], scores[j])
        keep = torch.as_tensor(np.arange(len(edges)) != j)
        current = Association(edges=torch.from_numpy(merged)[keep], scores=scores[keep], method=current.method)
        tri = None
    return current


def _pairs_explained_by_others(cams: Cameras, views: Sequence[ViewDetections], edges: np.ndarray,
                               used: np.ndarray, tri: TriangulatedPoses, pair: np.ndarray, removed: np.ndarray,
                               scores: torch.Tensor, cfg: PoseTriangulationConfig) -> np.ndarray:
    """(P,) bool: the people of ``pair`` with a detection that a person of more views (a nearer one with
    ``pair_reclaim_nearer_only``), without a detection in that view, matches unambiguously, or (with
    ``pair_cross_reclaim``) each of whose used detections a different person of at least as many
    views matches so (:func:`drop_inconsistent_pairs`); ``used``: (P, V) :func:`used_views`.

    A person removed already (``removed``, by the error test) or by this test claims nothing: the pairs
    are decided one at a time, lowest association score first, so that two pairs cannot remove each
    other and a pair that goes cannot take a real one with it.
    """
    P = len(edges)
    n_views = used.sum(1)
    proj, depth = cams.project(torch.as_tensor(tri.poses, dtype=cams.dtype))  # (V, P, J, 2), (V, P, J)
    proj, depth = proj.cpu().numpy(), depth.cpu().numpy()
    joint_depth = np.where(tri.valid[None], depth, np.nan)  # (V, P, J): a person's depth = its joints' median
    with warnings.catch_warnings():  # all-NaN rows (no valid joint) give NaN, which no comparison passes
        warnings.simplefilter("ignore", RuntimeWarning)
        person_depth = np.nanmedian(joint_depth, axis=-1)  # (V, P) mm
    claims: dict[int, dict[int, int]] = {}  # pair -> view -> the person that matches its detection there
    for g in np.nonzero(pair)[0]:
        claims[int(g)] = {}
        for v in np.nonzero(edges[g] >= 0)[0]:
            d = np.asarray(views[v].poses)[edges[g, v]]  # (J, 3)
            err = np.linalg.norm(proj[v] - d[None, :, :2], axis=-1)  # (P, J)
            med = _median_view_error(err, d[None, :, 2], tri.valid & (depth[v] > 0), cfg, np.inf)  # (P,)
            med[g] = np.inf
            q = int(np.argmin(med))
            others = np.delete(med, [g, q])
            unambiguous = cfg.attach_ambiguity_ratio <= 0 or not len(others) or \
                others.min() > cfg.attach_ambiguity_ratio * med[q]
            if (med[q] <= cfg.view_outlier_px and not used[q, v] and unambiguous
                    and (person_depth[v, q] < person_depth[v, g] or not cfg.pair_reclaim_nearer_only)):
                claims[int(g)][int(v)] = q
    out = np.zeros(P, bool)
    gone = removed.copy()
    for g in sorted(claims, key=lambda g: (float(scores[g]), g)):
        claimants = {v: q for v, q in claims[g].items() if not gone[q]}
        if cfg.pair_reclaim and any(n_views[q] > n_views[g] for q in claimants.values()):
            out[g] = True
        elif cfg.pair_cross_reclaim:
            seen = np.nonzero(used[g])[0]
            cross = [claimants.get(int(v)) for v in seen]
            out[g] = (len(seen) > 1 and None not in cross and len(set(cross)) == len(cross)
                      and all(n_views[q] >= n_views[g] for q in cross))
        gone[g] |= out[g]
    return out


def drop_unseen_pairs(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                      tri: TriangulatedPoses, cfg: PoseTriangulationConfig = PoseTriangulationConfig()
                      ) -> Association:
    """Remove the people of only ``min_views`` used views whom at least ``pair_unseen_views`` other cameras
    should see (all valid joints inside the image, in front) but none of them has a detection near
    (:func:`_unseen_views`): a pair of detections that fits one pose by chance, e.g. of two cameras whose
    detection files were swapped. Run it after the left-over steps, which may complete a real person.

    Returns:
        A new :class:`Association` without those people, or ``association`` itself.
    """
    if association.num_people == 0 or cfg.pair_unseen_views <= 0 or cfg.view_outlier_px <= 0:
        return association
    used, pair = _two_view_people(tri, cfg)
    if not pair.any():
        return association
    return without_people(association, pair & (_unseen_views(cams, views, used, tri, cfg) >= cfg.pair_unseen_views))


def _unseen_views(cams: Cameras, views: Sequence[ViewDetections], used: np.ndarray, tri: TriangulatedPoses,
                  cfg: PoseTriangulationConfig) -> np.ndarray:
    """(P,) number of cameras a person does not use in whose image all its valid joints lie, in front of the
    camera, while no detection of that camera is within ``view_outlier_px`` of its projection (median joint
    error, the statistic of :func:`attach_unassociated_detections`); ``used``: (P, V) :func:`used_views`."""
    proj, depth = cams.project(torch.as_tensor(tri.poses, dtype=cams.dtype))  # (V, P, J, 2), (V, P, J)
    seen = (cams.inside_image(proj) & (depth > 0)).cpu().numpy() | ~tri.valid[None]  # (V, P, J)
    seen = seen.all(-1) & tri.valid.any(-1)[None] & ~used.T  # (V, P): should see the person, does not use it
    proj, depth = proj.cpu().numpy(), depth.cpu().numpy()
    count = np.zeros(len(tri.poses), np.int64)
    for v in np.nonzero(seen.any(1))[0]:
        d = np.asarray(views[v].poses)  # (N, J, 3)
        if not len(d):
            count += seen[v]
            continue
        err = np.linalg.norm(proj[v][:, None] - d[None, :, :, :2], axis=-1)  # (P, N, J)
        med = _median_view_error(err, d[None, :, :, 2], (tri.valid & (depth[v] > 0))[:, None], cfg, np.inf)
        count += seen[v] & (med.min(1) > cfg.view_outlier_px)
    return count


def attach_unassociated_detections(cams: Cameras, views: Sequence[ViewDetections], association: Association,
                                   cfg: PoseTriangulationConfig = PoseTriangulationConfig(),
                                   tri: TriangulatedPoses | None = None) -> Association:
    """Give each person the left-over detection of a view that its projection matches.

    Per view, the detections no person uses are matched one to one (Hungarian) to the people
    without a detection in that view. The cost of a pair is the median reprojection error of the
    person's triangulated joints over the detection's joints (score >= ``confidence_threshold``,
    at least ``view_outlier_min_joints`` of them, in front of the camera), the statistic of
    :func:`drop_outlier_views`; only pairs within ``view_outlier_px`` are assigned, so an attached
    view passes the test that would drop it, and only when every other person (also those with a
    detection there) is more than ``attach_ambiguity_ratio`` times farther from the detection. Off
    when ``view_outlier_px`` <= 0.

    Returns:
        A new :class:`Association` (same people, scores and method), or ``association`` itself
        when nothing was attached.
    """
    if cfg.view_outlier_px <= 0 or association.num_people == 0:
        return association
    if tri is None:
        tri = triangulate_people(cams, views, association, cfg)
    edges = association.edges.clone()
    proj, depth = cams.project(torch.as_tensor(tri.poses, dtype=cams.dtype))  # (V, P, J, 2), (V, P, J)
    proj, depth = proj.cpu().numpy(), depth.cpu().numpy()
    changed = False
    # each view's step changes only that view's column, so the left-overs can be listed up front
    for v, (det, cand) in enumerate(zip(views, unused_detections(association, views))):
        people = np.nonzero(edges[:, v].cpu().numpy() < 0)[0]
        if not len(people) or not len(cand):
            continue
        d = np.asarray(det.poses)[cand]  # (C, J, 3)
        err = np.linalg.norm(proj[v, :, None] - d[None, :, :, :2], axis=-1)  # (P, C, J), every person
        med_all = _median_view_error(err, d[None, :, :, 2], (tri.valid & (depth[v] > 0))[:, None], cfg, np.inf)
        med = med_all[people]  # (P', C)
        match = med <= cfg.view_outlier_px
        if cfg.attach_ambiguity_ratio > 0 and len(med_all) > 1:
            # the nearest other person of each (person, detection) pair: the second smallest error of the
            # detection when the person itself is the nearest, else the smallest
            order = np.sort(med_all, axis=0)
            nearest_other = np.where(med == order[0][None], order[1][None], order[0][None])
            match &= nearest_other > cfg.attach_ambiguity_ratio * med
        if not match.any():
            continue
        rows, cols = linear_sum_assignment(np.where(match, med, UNMATCHED_COST))
        for r, c in zip(rows, cols):
            if match[r, c]:
                edges[people[r], v] = int(cand[c])
                changed = True
    if not changed:
        return association
    return Association(edges=edges, scores=association.scores, method=association.method)
