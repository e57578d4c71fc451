"""Triangulation: DLT against a per-point numpy SVD oracle, weights, residuals, dropout, midpoint, gradients."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dispose.geometry import (
    Cameras,
    reprojection_error,
    triangulate,
    triangulate_midpoint,
    triangulate_robust,
)


def _rig(V=4) -> Cameras:
    a = torch.arange(V, dtype=torch.float64) * (2 * torch.pi / V)
    eye = torch.stack([4000 * torch.cos(a), 4000 * torch.sin(a), 1500 + 200 * torch.sin(3 * a)], -1)
    cams = Cameras.from_lookat(eye, torch.tensor([[0.0, 0, 1000]]).expand(V, 3), 1000.0, (1000, 800))
    dist = torch.tensor([-0.2, 0.05, 1e-3, 1e-3, 0, 0, 0, 0], dtype=torch.float64).expand(V, 8).clone()
    return Cameras(K=cams.K, R=cams.R, t=cams.t, dist=dist, image_size=cams.image_size)


def _oracle(cams: Cameras, uv: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per-point weighted DLT on undistorted normalised coordinates with numpy's SVD, in the
    documented normalised world frame (centred on the cameras, unit mean distance)."""
    xy = cams.pixels_to_normalized(torch.as_tensor(uv)).numpy()
    C = cams.centers().numpy()
    c = C.mean(0)
    s = np.linalg.norm(C - c, axis=1).mean()
    R, t = cams.R.numpy(), cams.t.numpy()
    P = np.concatenate([R, ((R @ c + t) / s)[..., None]], -1)
    out = []
    for p in range(uv.shape[1]):
        rows = []
        for v in range(uv.shape[0]):
            rows.append(w[v, p] * (xy[v, p, 0] * P[v, 2] - P[v, 0]))
            rows.append(w[v, p] * (xy[v, p, 1] * P[v, 2] - P[v, 1]))
        A = np.stack(rows)
        A = A / np.abs(A).max()
        h = np.linalg.svd(A)[2][-1]
        out.append(h[:3] / h[3] * s + c)
    return np.stack(out)


def test_exact_without_noise_and_zero_residual():
    cams = _rig()
    X = torch.randn(6, 15, 3, dtype=torch.float64) * 300 + torch.tensor([0.0, 0, 1000])
    uv, _ = cams.project(X)
    res = triangulate(cams, uv)
    assert res.points.shape == (6, 15, 3) and res.valid.all()
    assert (res.points - X).abs().max() < 1e-6
    assert res.residual.max() < 1e-8


def test_matches_numpy_oracle_with_noise_and_weights(rng):
    cams = _rig()
    X = torch.as_tensor(rng.normal([0, 0, 1000], 300, (20, 3)))
    uv = cams.project(X)[0] + torch.as_tensor(rng.normal(0, 2.0, (4, 20, 2)))
    w = torch.as_tensor(rng.uniform(0.2, 1.0, (4, 20)))
    ours = triangulate(cams, uv, w).points.numpy()
    ref = _oracle(cams, uv.numpy(), w.numpy())
    assert np.abs(ours - ref).max() < 1e-6
    assert triangulate(cams, uv, w).residual.min() > 0


def test_zero_weight_drops_a_view_and_single_view_is_invalid():
    cams = _rig()
    X = torch.tensor([[100.0, -200, 900]], dtype=torch.float64)
    uv = cams.project(X)[0]
    bad = uv.clone()
    bad[0] += 80.0  # a wrong view
    w = torch.ones(4, 1, dtype=torch.float64)
    w[0] = 0
    assert (triangulate(cams, bad, w).points - X).abs().max() < 1e-6
    w1 = torch.zeros(4, 1, dtype=torch.float64)
    w1[2] = 1
    r = triangulate(cams, uv, w1)
    assert not r.valid.any() and (r.points == 0).all()


def test_reprojection_error_and_robust_dropout():
    cams = _rig()
    X = torch.tensor([[100.0, -200, 900], [-300.0, 250, 1300]], dtype=torch.float64)
    uv = cams.project(X)[0]
    assert reprojection_error(cams, X, uv).max() < 1e-6
    bad = uv.clone()
    bad[1, 0] += 120.0  # view 1 of point 0 is an outlier
    w = torch.ones(4, 2, dtype=torch.float64)
    plain = triangulate(cams, bad, w)
    robust = triangulate_robust(cams, bad, w, max_error_px=16.0)
    assert (plain.points[0] - X[0]).norm() > 20
    assert (robust.points - X).abs().max() < 1e-6
    # never drops below min_views
    w2 = torch.zeros(4, 2, dtype=torch.float64)
    w2[:2] = 1
    two = triangulate_robust(cams, bad, w2, max_error_px=16.0)
    assert two.valid.all()


def test_midpoint_matches_dlt_without_noise():
    cams = _rig(3)
    X = torch.randn(7, 3, dtype=torch.float64) * 400 + torch.tensor([0.0, 0, 1000])
    uv = cams.project(X)[0]
    mid = triangulate_midpoint(cams.centers(), cams.pixels_to_rays(uv), torch.ones(3, 7, dtype=torch.float64))
    assert (mid - X).abs().max() < 1e-2


def test_gradients_finite_and_correct(rng):
    cams = _rig()
    X = torch.as_tensor(rng.normal([0, 0, 1000], 300, (3, 3)))
    uv = (cams.project(X)[0] + torch.as_tensor(rng.normal(0, 1.0, (4, 3, 2)))).requires_grad_(True)
    w = torch.as_tensor(rng.uniform(0.3, 1.0, (4, 3))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: triangulate(cams, a, b).points, (uv, w), eps=1e-5, atol=1e-4)
    # exactly consistent views: the residual's gradient stays finite
    exact = cams.project(X)[0].requires_grad_(True)
    triangulate(cams, exact).residual.sum().backward()
    assert torch.isfinite(exact.grad).all()


def test_float32_and_shape_errors():
    cams = _rig()
    X = torch.randn(5, 3, dtype=torch.float64) * 300 + torch.tensor([0.0, 0, 1000])
    uv = cams.project(X)[0].float()
    r = triangulate(cams, uv)
    assert r.points.dtype == torch.float32 and (r.points.double() - X).abs().max() < 0.5
    with pytest.raises(ValueError, match="uv"):
        triangulate(cams, uv[:2])
    with pytest.raises(ValueError, match="weights"):
        triangulate(cams, uv, torch.ones(4, 3))


def test_midpoint_normal_equations_and_per_ray_origins(ring_cameras):
    """Oracle: the projector-matrix form sum_v w_v (I - d d^T) (X - C_v) = 0; per-ray origins = shared centres."""
    from dispose.geometry.triangulation import MIDPOINT_TIKHONOV
    g = torch.Generator().manual_seed(0)
    dirs = torch.nn.functional.normalize(torch.randn(5, 7, 3, generator=g, dtype=torch.float64), dim=-1)
    w = torch.rand(5, 7, generator=g, dtype=torch.float64)
    C = ring_cameras.centers()
    eye = torch.eye(3, dtype=torch.float64)
    proj = eye - dirs[..., :, None] * dirs[..., None, :]  # (V, P, 3, 3)
    A = (w[..., None, None] * proj).sum(0) + MIDPOINT_TIKHONOV * eye
    b = (w[..., None, None] * proj @ C[:, None, :, None]).sum(0)
    ref = torch.linalg.solve(A, b)[..., 0]
    torch.testing.assert_close(triangulate_midpoint(C, dirs, w), ref)
    torch.testing.assert_close(triangulate_midpoint(C[:, None, :].expand(5, 7, 3), dirs, w), ref)


# ----------------------------------------------------------------------------- degenerate geometry and inputs

def _pair(separation_mm: float, dtype=torch.float64) -> Cameras:
    eye = torch.tensor([[0.0, -3000, 1500], [separation_mm, -3000, 1500]], dtype=dtype)
    return Cameras.from_lookat(eye, torch.tensor([[0.0, 0, 1000]], dtype=dtype), 1000.0, (1000, 800), dtype=dtype)


@pytest.mark.parametrize("separation_mm, valid", [(0.0, False), (1e-3, False), (1.0, False), (500.0, True)])
def test_rays_that_meet_at_no_angle_fix_no_point(separation_mm, valid):
    """Coincident cameras or cameras millimetres apart: the DLT's "solution" lies anywhere on the ray (6.5e7 mm
    away with a residual of 1e-17), so the point is not valid; 500 mm apart at 3 m (~9 deg) it is, and exact."""
    cams = _pair(separation_mm)
    X = torch.tensor([[100.0, 200, 900]], dtype=torch.float64)
    res = triangulate(cams, cams.project(X)[0])
    assert bool(res.valid[0]) is valid
    if valid:
        assert (res.points - X).abs().max() < 1e-6
    else:
        assert (res.points == 0).all()


def test_parallel_rays_a_point_at_infinity_is_not_valid():
    eye = torch.tensor([[0.0, -3000, 1500], [1000, -3000, 1500]], dtype=torch.float64)
    cams = Cameras.from_lookat(eye, eye + torch.tensor([0.0, 1, 0], dtype=torch.float64), 1000.0, (1000, 800))
    centre = torch.tensor([[[499.5, 399.5]], [[499.5, 399.5]]], dtype=torch.float64)  # both optical axes
    res = triangulate(cams, centre)
    assert not bool(res.valid[0]) and torch.isfinite(res.points).all()


def test_a_view_of_a_negligible_share_of_the_weight_does_not_count():
    cams = _rig()
    X = torch.tensor([[100.0, 200, 900]], dtype=torch.float64)
    uv = cams.project(X)[0]
    lone = torch.tensor([[1e300], [1.0], [1.0], [1.0]], dtype=torch.float64)  # one view, in effect
    assert not bool(triangulate(cams, uv, lone).valid[0])
    assert bool(triangulate(cams, uv, torch.tensor([[1.0], [1e-6], [0.0], [0.0]])).valid[0])


def test_float32_cameras_solve_unequal_weights_in_float64():
    """In float32 a view weighted 1e-4 of another vanished in the squared system's rounding (the point came
    out ~900 mm off); the 4 x 4 system is solved in float64, so it gives the float64 point."""
    X = torch.tensor([[100.0, 200, 900]], dtype=torch.float64)
    c64 = _pair(500.0)
    uv = c64.project(X)[0] + torch.tensor([[[0.7, -0.4]], [[-0.5, 0.9]]], dtype=torch.float64)
    w = torch.tensor([[1.0], [1e-4]])
    want = triangulate(c64, uv, w.double()).points
    got = triangulate(c64.to(dtype=torch.float32), uv.float(), w).points
    assert got.dtype == torch.float32 and (got.double() - want).abs().max() < 1.0


def test_observations_far_off_any_image_and_integer_pixels():
    cams = _rig()
    X = torch.tensor([[100.0, 200, 900]], dtype=torch.float64)
    uv = cams.project(X)[0]
    far = uv.clone()
    far[0] = 1e300  # overflowed the squared system: LinAlgError from eigh
    res = triangulate(cams, far)
    assert bool(res.valid[0]) and (res.points - X).abs().max() < 1e-6  # the other three views
    rounded = triangulate(cams, uv.round().long())  # integer pixels: points in the cameras' dtype, not truncated mm
    assert rounded.points.dtype == torch.float64 and (rounded.points - X).abs().max() < 20
    assert (rounded.points != rounded.points.round()).any()


def test_midpoint_ignores_negative_and_non_finite_weights():
    centers = torch.tensor([[0.0, -3000, 1500], [3000, 0, 1500], [0, 3000, 1500]], dtype=torch.float64)
    X = torch.tensor([100.0, 200, 900], dtype=torch.float64)
    dirs = torch.nn.functional.normalize(X - centers, dim=-1)[:, None]
    w = torch.tensor([[1.0], [1.0], [-5.0]], dtype=torch.float64)
    got = triangulate_midpoint(centers, dirs, w)
    assert (got[0] - X).abs().max() < 1e-3
    assert (triangulate_midpoint(centers, dirs, torch.tensor([[1.0], [1.0], [float("nan")]],
                                                             dtype=torch.float64))[0] - X).abs().max() < 1e-3


def test_tiny_weights_count_as_no_view_in_both_triangulations():
    cams = _rig()
    uv = cams.project(torch.tensor([[100.0, 200, 900]], dtype=torch.float64))[0]
    tiny = torch.full((4, 1), 1e-10, dtype=torch.float64)  # each below MIN_WEIGHT: no view, whatever its share
    assert not bool(triangulate(cams, uv, tiny).valid[0])
    assert not bool(triangulate_robust(cams, uv, tiny, 10.0).valid[0])
