"""OpenCV rational lens distortion on normalised image coordinates.

Normalised coordinates are ``(x/z, y/z)`` in the camera frame (undistorted) or
``K^-1 [u v 1]`` (distorted). Coefficients ``dist`` are ``(*, 8)`` in OpenCV
order ``(k1, k2, p1, p2, k3, k4, k5, k6)``.

Distorted point, with ``r2 = x^2 + y^2``::

    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
"""
from __future__ import annotations

import torch

# Numerical guards, as in the authors' release (src/utils/camera.py): points far
# outside the lens' calibrated field make the polynomial explode.
MAX_R2 = 25.0  # r^2 is clamped to this before evaluating the polynomial
MAX_RADIAL = 20.0  # |radial factor| is clamped to this
MIN_DENOMINATOR = 1e-6  # guard for the rational denominator

# Fixed-point iterations of the undistortion (the release uses 5; OpenCV's
# cv2.undistortPoints default criteria also use 5). 10 costs little more and
# converges to < 1e-3 px for the strong Panoptic distortions.
DEFAULT_UNDISTORT_ITERS = 10
# ours: Newton steps after the fixed-point iterations. Near the corners of a wide lens (k1 ~ -0.3,
# f ~ 900 px at 1920 x 1080) the fixed point oscillates (100 px off after 200 iterations, as
# cv2.undistortPoints); Newton on distort(x) = x_d converges there. A step is kept only where it
# lowers the residual, so points it cannot improve keep the fixed-point estimate.
DEFAULT_NEWTON_STEPS = 6
CONVERGED_RESIDUAL = 1e-12  # normalised units (1e-9 px at f = 1000 px): no Newton step needed
CONVERGED_EPS_FACTOR = 64  # ... or within this many units of the dtype's rounding (float32: 8e-6, ~8e-3 px at f = 1000 px)


def _radial_tangential(xy: torch.Tensor, dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    radial, delta, _ = _radial_tangential_terms(xy, dist)
    return radial, delta


def _radial_tangential_terms(xy: torch.Tensor, dist: torch.Tensor
                             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(radial (*,), tangential (*, 2), d radial / d r2 (*,), 0 where a guard clamps)."""
    x, y = xy[..., 0], xy[..., 1]
    k1, k2, p1, p2, k3, k4, k5, k6 = dist.unbind(-1)
    r2_raw = x * x + y * y
    r2 = r2_raw.clamp(max=MAX_R2)
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    small = den.abs() < MIN_DENOMINATOR
    den = torch.where(small, torch.full_like(den, MIN_DENOMINATOR), den)
    ratio = num / den
    radial = ratio.clamp(-MAX_RADIAL, MAX_RADIAL)
    d_num = k1 + r2 * (2 * k2 + 3 * r2 * k3)
    d_den = k4 + r2 * (2 * k5 + 3 * r2 * k6)
    d_radial = (d_num - ratio * d_den) / den
    guarded = small | (r2_raw > MAX_R2) | (ratio.abs() > MAX_RADIAL)
    d_radial = torch.where(guarded, torch.zeros_like(d_radial), d_radial)
    dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return radial, torch.stack([dx, dy], dim=-1), d_radial


def _newton_step(xy: torch.Tensor, xy_d: torch.Tensor, dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One Newton step on ``distort(xy) = xy_d``: (the new estimate, its residual norm (*,)).

    Jacobian of the model (module docstring), with ``R' = d radial / d r2`` and ``d r2 = 2 (x dx + y dy)``::

        J = [[R + 2 x^2 R' + 2 p1 y + 6 p2 x,  2 x y R' + 2 p1 x + 2 p2 y],
             [2 x y R' + 2 p1 x + 2 p2 y,      R + 2 y^2 R' + 6 p1 y + 2 p2 x]]
    """
    x, y = xy[..., 0], xy[..., 1]
    p1, p2 = dist[..., 2], dist[..., 3]
    radial, delta, d_radial = _radial_tangential_terms(xy, dist)
    res = xy * radial.unsqueeze(-1) + delta - xy_d  # (*, 2)
    a = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
    b = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
    d = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
    det = a * d - b * b
    ok = det.abs() > MIN_DENOMINATOR
    det = torch.where(ok, det, torch.ones_like(det))
    step = torch.stack([(d * res[..., 0] - b * res[..., 1]) / det, (a * res[..., 1] - b * res[..., 0]) / det], -1)
    step = torch.where(ok.unsqueeze(-1), step, torch.zeros_like(step))
    return xy - step, res.norm(dim=-1)


def distort_normalized(xy: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """Apply distortion to undistorted normalised coordinates.

    Args:
        xy: (*, 2) undistorted normalised coordinates.
        dist: (*, 8) coefficients, broadcastable against ``xy[..., 0]``.

    Returns:
        (*, 2) distorted normalised coordinates (``xy`` itself for all-zero coefficients that need
        no gradient).
    """
    if not dist.requires_grad and not bool((dist != 0).any()):
        return xy
    radial, delta = _radial_tangential(xy, dist)
    return xy * radial.unsqueeze(-1) + delta


def undistort_normalized(xy_d: torch.Tensor, dist: torch.Tensor,
                         num_iters: int = DEFAULT_UNDISTORT_ITERS,
                         newton_steps: int = DEFAULT_NEWTON_STEPS) -> torch.Tensor:
    """Invert :func:`distort_normalized`: fixed-point iteration (as cv2.undistortPoints), then
    safeguarded Newton steps (each kept only where it lowers the residual ``|distort(x) - x_d|``).

    Args:
        xy_d: (*, 2) distorted normalised coordinates ``K^-1 [u v 1]``.
        dist: (*, 8) coefficients, broadcastable.
        num_iters: fixed-point iterations.
        newton_steps: Newton steps after them (0 = the fixed point alone, as the release).

    Returns:
        (*, 2) undistorted normalised coordinates (``xy_d`` itself for all-zero coefficients that
        need no gradient).
    """
    if not dist.requires_grad and not bool((dist != 0).any()):
        return xy_d
    xy = xy_d
    for _ in range(num_iters):
        radial, delta = _radial_tangential(xy, dist)
        # a radial factor of 0 (k1 = -1 at r = 1: no ray maps there) would make 0 / 0: the guard keeps it finite
        radial = torch.where(radial.abs() < MIN_DENOMINATOR, torch.copysign(torch.full_like(radial, MIN_DENOMINATOR),
                                                                             radial), radial)
        xy = (xy_d - delta) / radial.unsqueeze(-1)
    converged = max(CONVERGED_RESIDUAL, CONVERGED_EPS_FACTOR * torch.finfo(xy.dtype).eps)
    for _ in range(newton_steps):
        new, res = _newton_step(xy, xy_d, dist)
        if not res.numel() or float(res.detach().max()) <= converged:
            break
        better = ((distort_normalized(new, dist) - xy_d).norm(dim=-1) < res) & torch.isfinite(new).all(-1)
        xy = torch.where(better.unsqueeze(-1), new, xy)
    return xy
