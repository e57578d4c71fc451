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


def _radial_tangential(xy: torch.Tensor, dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    x, y = xy[..., 0], xy[..., 1]
    k1, k2, p1, p2, k3, k4, k5, k6 = dist.unbind(-1)
    r2 = (x * x + y * y).clamp(max=MAX_R2)
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    den = torch.where(den.abs() < MIN_DENOMINATOR, torch.full_like(den, MIN_DENOMINATOR), den)
    radial = (num / den).clamp(-MAX_RADIAL, MAX_RADIAL)
    dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return radial, torch.stack([dx, dy], dim=-1)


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
                         num_iters: int = DEFAULT_UNDISTORT_ITERS) -> torch.Tensor:
    """Invert :func:`distort_normalized` by fixed-point iteration (as cv2.undistortPoints).

    Args:
        xy_d: (*, 2) distorted normalised coordinates ``K^-1 [u v 1]``.
        dist: (*, 8) coefficients, broadcastable.
        num_iters: fixed-point iterations.

    Returns:
        (*, 2) undistorted normalised coordinates (``xy_d`` itself for all-zero coefficients that
        need no gradient).
    """
    if not dist.requires_grad and not bool((dist != 0).any()):
        return xy_d
    xy = xy_d
    for _ in range(num_iters):
        radial, delta = _radial_tangential(xy, dist)
        xy = (xy_d - delta) / radial.unsqueeze(-1)
    return xy
