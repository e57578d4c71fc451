"""Triangulation of many points at once: weighted DLT, midpoint, worst-view dropout.

Shapes: V views, ``*`` any batch of points (e.g. persons x joints).
All functions are differentiable in ``uv`` and ``weights`` (float32 or float64); the DLT's 4 x 4
system is solved in float64 whatever the inputs' precision (in float32 a view weighted 1e-4 of
another is lost in the rounding of the squared system).

The DLT is solved on undistorted, normalised image coordinates against a
world frame re-centred on the cameras and scaled to unit spread (Hartley
normalisation), so its smallest singular value (the *residual*) is comparable
across rigs and units.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch

from dispose.geometry.cameras import Cameras

# Tikhonov term of the midpoint solver, as in the authors' release (graph.py).
MIDPOINT_TIKHONOV = 1e-6
# A view takes part in a triangulation when its weight exceeds this, and when its share of the point's
# summed weight does too (weights of 1e300 and 1 are one view).
MIN_WEIGHT = 1e-8
# ours: a point is triangulated (``valid``) only when a used view's ray meets its highest-weight view's ray at
# this angle or more:
# coincident cameras, rays from cameras millimetres apart or parallel rays (a point at infinity) fix no
# depth (1 px of noise at f = 1000 px turns a ray by ~0.057 deg; at 0.1 deg the depth is uncertain by
# ~60 % per pixel). Real rigs see people at 10 deg and more.
MIN_RAY_ANGLE_DEG = 0.1
# ours: a normalised image coordinate beyond this (a ray 89.994 deg off the optical axis; 1e7 px at f = 1000 px)
# is no observation: such a view is left out (1e300 px made the squared system overflow)
MAX_NORMALIZED_COORD = 1e4
# the DLT's world normalisation: camera centres spread less than MIN_CENTRE_SPREAD_MM around their mean (one
# camera, or centres that coincide) take FALLBACK_SCALE_MM as the unit instead (any positive scale works)
MIN_CENTRE_SPREAD_MM = 1.0
FALLBACK_SCALE_MM = 1000.0


class TriangulationResult(NamedTuple):
    """Result of a triangulation of points ``*``.

    points: (*, 3) world mm (zeros where not ``valid``).
    residual: (*,) smallest singular value of the weighted, normalised DLT system.
    valid: (*,) True where at least two views take part (:func:`used_views`) and one's ray meets the
        highest-weight view's ray at ``MIN_RAY_ANGLE_DEG`` or more.
    """

    points: torch.Tensor
    residual: torch.Tensor
    valid: torch.Tensor


def _normalization(cams: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
    """Centre (3,) and scale () that map world mm to a unit-spread frame around the cameras."""
    C = cams.centers()
    c = C.mean(dim=0)
    s = (C - c).norm(dim=-1).mean()
    s = torch.where(s > MIN_CENTRE_SPREAD_MM, s, torch.full_like(s, FALLBACK_SCALE_MM))
    return c, s


def triangulate(cams: Cameras, uv: torch.Tensor, weights: torch.Tensor | None = None) -> TriangulationResult:
    """Weighted algebraic (DLT) triangulation of many points.

    Args:
        cams: V cameras.
        uv: (V, *, 2) pixel observations (distorted, as detected).
        weights: (V, *) non-negative view weights (e.g. detection scores); 0 drops a view.

    Returns:
        :class:`TriangulationResult` for the points ``*``.
    """
    V = cams.num_views
    if uv.dim() < 2 or uv.shape[0] != V or uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (V={V}, *, 2), got {tuple(uv.shape)}")
    batch = uv.shape[1:-1]
    dtype = cams.dtype
    if weights is None:
        weights = torch.ones(uv.shape[:-1], dtype=dtype, device=uv.device)
    if tuple(weights.shape) != tuple(uv.shape[:-1]):
        raise ValueError(f"weights must have shape {tuple(uv.shape[:-1])}, got {tuple(weights.shape)}")
    out_dtype = uv.dtype if uv.dtype in (torch.float32, torch.float64) else dtype  # integer pixels: no truncated mm
    xy = cams.pixels_to_normalized(uv.to(dtype)).reshape(V, -1, 2)  # (V, P, 2)
    w = weights.to(dtype).reshape(V, -1).clamp(min=0)  # (V, P)
    seen = torch.isfinite(xy).all(-1) & (xy.abs() <= MAX_NORMALIZED_COORD).all(-1)
    w = torch.where(torch.isfinite(w) & seen, w, torch.zeros_like(w))
    xy = torch.where(seen[..., None], xy, torch.zeros_like(xy))
    used = used_views(w)  # (V, P)
    w = w / w.sum(0, keepdim=True).clamp(min=MIN_WEIGHT)
    valid = (used.sum(0) >= 2) & _rays_meet(cams, xy, w, used)  # (P,)

    c, s = _normalization(cams)
    t_n = (torch.einsum("vij,j->vi", cams.R, c) + cams.t) / s  # (V, 3)
    P = torch.cat([cams.R, t_n[..., None]], dim=-1).double()  # (V, 3, 4)
    xy64, w64 = xy.double(), w.double()
    rows_x = xy64[..., 0, None] * P[:, None, 2, :] - P[:, None, 0, :]  # (V, P, 4)
    rows_y = xy64[..., 1, None] * P[:, None, 2, :] - P[:, None, 1, :]
    A = torch.cat([rows_x * w64[..., None], rows_y * w64[..., None]], dim=0)  # (2V, P, 4)
    M = torch.einsum("kpi,kpj->pij", A, A)  # (P, 4, 4)
    # invalid points get a well-conditioned stand-in so that eigh stays differentiable
    safe = torch.diag(torch.arange(1, 5, dtype=M.dtype, device=M.device))
    M = torch.where(valid[:, None, None], M, safe)
    evals, evecs = torch.linalg.eigh(M)
    h = evecs[..., 0]  # (P, 4), eigenvector of the smallest eigenvalue
    denom = h[..., 3]
    denom = torch.where(denom.abs() < 1e-12, torch.full_like(denom, 1e-12), denom)
    X = (h[..., :3] / denom[..., None]).to(dtype) * s + c
    X = torch.where(valid[:, None], X, torch.zeros_like(X))
    # |A h| = sqrt(lambda_min), but with a bounded gradient (sqrt's is infinite at 0, e.g. for exact data)
    residual = torch.linalg.vector_norm(torch.einsum("kpi,pi->kp", A, h), dim=0).to(dtype)
    residual = torch.where(valid, residual, torch.zeros_like(residual))
    return TriangulationResult(X.reshape(*batch, 3).to(out_dtype), residual.reshape(batch).to(out_dtype),
                               valid.reshape(batch))


def used_views(weights: torch.Tensor) -> torch.Tensor:
    """(V, *) bool: the views that take part in a point's triangulation, from its (V, *) non-negative weights:
    above ``MIN_WEIGHT`` and above ``MIN_WEIGHT`` of the point's summed weight (weights 1e300 and 1 are one view)."""
    share = weights / weights.sum(0, keepdim=True).clamp(min=MIN_WEIGHT)
    return (weights > MIN_WEIGHT) & (share > MIN_WEIGHT)


def _rays_meet(cams: Cameras, xy: torch.Tensor, w: torch.Tensor, used: torch.Tensor) -> torch.Tensor:
    """(P,) whether a ``used`` (V, P) view's ray through the undistorted normalised point ``xy`` (V, P, 2) meets
    the ray of the point's highest-weight view (``w``) at ``MIN_RAY_ANGLE_DEG`` or more (the sine of the angle
    between their world directions); O(V) per point (all pairs cost ~75 % of a 31-camera triangulation)."""
    with torch.no_grad():
        d = torch.cat([xy, torch.ones_like(xy[..., :1])], dim=-1)  # (V, P, 3) camera frame
        d = torch.nn.functional.normalize(torch.einsum("vji,vpj->vpi", cams.R, d), dim=-1)  # world: R^T d
        ref = d.gather(0, w.argmax(0)[None, :, None].expand(1, -1, 3))  # (1, P, 3) the highest-weight view's ray
        sines = torch.linalg.cross(d, ref.expand_as(d), dim=-1).norm(dim=-1)  # (V, P)
        sines = torch.where(used, sines, torch.zeros_like(sines))
        return sines.amax(0) >= math.sin(math.radians(MIN_RAY_ANGLE_DEG))


class RobustTriangulation(NamedTuple):
    """Result of :func:`triangulate_robust`: as :class:`TriangulationResult`, plus the final
    per-view weights (V, *) after the dropout (0 = view not used)."""

    points: torch.Tensor
    residual: torch.Tensor
    valid: torch.Tensor
    weights: torch.Tensor


def reprojection_error(cams: Cameras, points_world: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Pixel distance (V, *) between projections of (*, 3) world points and observations (V, *, 2).

    Views where the point is behind the camera get ``inf``.
    """
    proj, depth = cams.project(points_world)
    err = (proj - uv.to(proj.dtype)).norm(dim=-1)
    return torch.where(depth > 0, err, torch.full_like(err, float("inf")))


def triangulate_robust(cams: Cameras, uv: torch.Tensor, weights: torch.Tensor, max_error_px: float,
                       min_views: int = 2, max_drops: int = 1) -> RobustTriangulation:
    """DLT, then drop the worst view of each point while its error exceeds ``max_error_px``.

    A view is only dropped when more than ``min_views`` views remain, so the point stays
    triangulable. Repeats at most ``max_drops`` times.

    Args:
        cams, uv, weights: as :func:`triangulate`.
        max_error_px: reprojection error (pixels) above which the worst view is dropped.
        min_views: never go below this many views.
        max_drops: maximum number of views dropped per point.

    Returns:
        :class:`RobustTriangulation`; ``valid`` also requires ``min_views`` views left.
    """
    w = weights.clone()
    res = triangulate(cams, uv, w)
    for _ in range(max_drops):
        err = reprojection_error(cams, res.points, uv)  # (V, *)
        active = used_views(w)
        err = torch.where(active, err, torch.zeros_like(err))
        worst_err, worst = err.max(dim=0)
        drop = (worst_err > max_error_px) & (active.sum(0) > min_views) & res.valid
        if not bool(drop.any()):
            break
        onehot = torch.nn.functional.one_hot(worst, cams.num_views).movedim(-1, 0).bool()
        w = torch.where(onehot & drop.unsqueeze(0), torch.zeros_like(w), w)
        res = triangulate(cams, uv, w)
    valid = res.valid & (used_views(w).sum(0) >= min_views)
    return RobustTriangulation(res.points, res.residual, valid, w)


def triangulate_midpoint(centers: torch.Tensor, dirs: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted least-squares point closest to V rays (the release's pairwise pre-filter).

    Args:
        centers: (V, 3) ray origins in mm (camera centres), or (V, *, 3) per-ray origins.
        dirs: (V, *, 3) unit ray directions.
        weights: (V, *) non-negative weights (a negative or non-finite one counts as 0).

    Returns:
        (*, 3) the point minimising ``sum_v w_v |(I - d d^T)(X - C_v)|^2 + eps |X|^2`` (eps =
        ``MIDPOINT_TIKHONOV``), from the 3x3 normal equations without (V, *, 3, 3) temporaries.
    """
    V = dirs.shape[0]
    batch = dirs.shape[1:-1]
    d = dirs.reshape(V, -1, 3)
    c = centers.to(d.dtype)
    c = (c[:, None, :] if c.dim() == 2 else c.reshape(V, -1, 3)).expand_as(d)
    w = weights.to(d.dtype).reshape(V, -1)
    w = torch.where(torch.isfinite(w), w, torch.zeros_like(w)).clamp(min=0)
    wd = w[..., None] * d
    eye = torch.eye(3, dtype=d.dtype, device=d.device)
    A = (w.sum(0) + MIDPOINT_TIKHONOV)[:, None, None] * eye - torch.einsum("vpi,vpj->pij", wd, d)
    b = (w[..., None] * c).sum(0) - (wd * (d * c).sum(-1, keepdim=True)).sum(0)
    X = torch.linalg.solve(A, b[..., None])[..., 0]
    return X.reshape(*batch, 3)
