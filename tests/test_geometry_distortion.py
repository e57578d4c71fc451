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
