"""Distortion: round trips (property-based), identity without coefficients, guards."""
from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.geometry import distort_normalized, undistort_normalized

coef = st.floats(-0.05, 0.05)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-0.6, 0.6), y=st.floats(-0.6, 0.6), k1=st.floats(-0.3, 0.3), k2=coef, p1=st.floats(-2e-3, 2e-3),
       p2=st.floats(-2e-3, 2e-3), k3=coef)
def test_undistort_inverts_distort(x, y, k1, k2, p1, p2, k3):
    dist = torch.tensor([k1, k2, p1, p2, k3, 0.0, 0.0, 0.0], dtype=torch.float64)
    xy = torch.tensor([x, y], dtype=torch.float64)
    back = undistort_normalized(distort_normalized(xy, dist), dist, num_iters=50)
    assert torch.allclose(back, xy, atol=1e-6)


def test_zero_coefficients_are_the_identity():
    xy = torch.randn(10, 2, dtype=torch.float64)
    z = torch.zeros(8, dtype=torch.float64)
    assert torch.equal(distort_normalized(xy, z), xy) and torch.equal(undistort_normalized(xy, z), xy)
    # coefficients that are being optimised keep their gradient at zero (d x_d / d k1 = x r^2)
    zg = z.clone().requires_grad_(True)
    distort_normalized(xy, zg).sum().backward()
    assert torch.allclose(zg.grad[0], (xy.sum(-1) * (xy**2).sum(-1)).sum())
    zg.grad = None
    undistort_normalized(xy, zg).sum().backward()
    assert torch.allclose(zg.grad[0], -(xy.sum(-1) * (xy**2).sum(-1)).sum())


def test_far_points_stay_finite():
    xy = torch.tensor([[50.0, -80.0], [1e6, 1e6]], dtype=torch.float64)
    dist = torch.tensor([-0.4, 0.2, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0], dtype=torch.float64)
    assert torch.isfinite(distort_normalized(xy, dist)).all()
    assert torch.isfinite(undistort_normalized(xy, dist)).all()


def _wide_lens_grid():
    """A 1920 x 1080 wide lens (f = 878 px, k1 = -0.31: an acceptance check's camera) and a grid of
    its pixels up to the corners, as distorted normalised coordinates."""
    import numpy as np
    K = np.array([[878.0, 0, 960], [0, 878.0, 540], [0, 0, 1]])
    d5 = np.array([-0.310, 0.106, 0.002, -0.001, 0.004])
    u, v = np.meshgrid(np.linspace(0, 1919, 49), np.linspace(0, 1079, 28))
    uv = np.stack([u.ravel(), v.ravel()], -1)
    return K, d5, uv, torch.tensor((uv - K[:2, 2]) / K[0, 0])


def test_undistortion_converges_at_the_corners_of_a_wide_lens():
    import cv2
    import numpy as np
    K, d5, uv, xy_d = _wide_lens_grid()
    dist = torch.tensor([*d5, 0.0, 0.0, 0.0], dtype=torch.float64)
    xy = undistort_normalized(xy_d, dist)
    # oracle: OpenCV's forward model maps the undistorted rays back onto the pixels
    rays = np.concatenate([xy.numpy(), np.ones((len(xy), 1))], -1)
    proj, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, d5)
    assert np.abs(proj[:, 0] - uv).max() < 1e-6
    # the fixed point alone (the release's scheme) is far off there: the Newton steps do the work
    alone = undistort_normalized(xy_d, dist, newton_steps=0)
    assert float((distort_normalized(alone, dist) - xy_d).norm(dim=-1).max()) * K[0, 0] > 10


def test_newton_steps_keep_the_gradient():
    _, d5, _, xy_d = _wide_lens_grid()
    dist = torch.tensor([*d5, 0.0, 0.0, 0.0], dtype=torch.float64, requires_grad=True)
    xy_d = xy_d[::97].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: undistort_normalized(a, b), (xy_d, dist))


def test_differentiable_undistortion_warns_nothing_and_float32_stops_early():
    import warnings
    _, d5, _, xy_d = _wide_lens_grid()
    dist = torch.tensor([*d5, 0.0, 0.0, 0.0], dtype=torch.float64, requires_grad=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "converting a tensor with requires_grad to a scalar"
        undistort_normalized(xy_d[::50], dist).sum().backward()
    # float32 on the lens centre: the fixed point is converged to float32 rounding, so the result is the
    # fixed point's (no Newton step was needed or taken)
    centre = (xy_d.norm(dim=-1) < 0.3)
    x32, d32 = xy_d[centre].float(), dist.detach().float()
    assert torch.equal(undistort_normalized(x32, d32), undistort_normalized(x32, d32, newton_steps=0))


def test_undistortion_stays_finite_where_the_radial_factor_vanishes():
    """k1 = -1 maps r = 1 to 0 (no ray distorts to (1, 0)): the fixed point divided 0 by 0 (NaN); it now
    gives a finite estimate."""
    f64 = torch.float64
    for xy, k1 in (([1.0, 0.0], -1.0), ([0.5, 0.5], -2.0)):
        dist = torch.tensor([k1, 0, 0, 0, 0, 0, 0, 0], dtype=f64)
        assert torch.isfinite(undistort_normalized(torch.tensor(xy, dtype=f64), dist)).all()
