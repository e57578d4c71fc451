"""Synthetic camera rigs: rings and domes around a capture volume.

Every camera looks at the volume's centre (plus a small per-camera offset) from
``eye`` positions on a ring (all around, at heights in a range) or a dome
(azimuths all around, elevations in a range). The focal length of each camera is
chosen so that a circle of ``coverage * volume_radius_mm`` around the centre spans
the image width, so people in the volume are seen whatever the distance; pass
``focal_px`` to fix it instead. With ``rng=None`` the rig is deterministic: even
azimuths, mid-range values, no jitter. Real calibrations are used as given
:class:`~dispose.geometry.Cameras` (see :mod:`dispose.data.synthetic.scene`).

>>> cams = ring_rig(None, 4)
>>> cams.num_views, tuple(int(s) for s in cams.image_size[0])
(4, (1920, 1080))
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

RIG_KINDS = ("ring", "dome")
# volume_center of a rig without a defined intersection: this far in front of the first camera.
FALLBACK_DEPTH_MM = 1000.0
# optical axes this close to parallel have no defined intersection
MAX_AXES_CONDITION = 1e8


@dataclass(frozen=True)
class RigConfig:
    """Distributions of synthetic rigs (mm, degrees, pixels).

    Attributes:
        radius_mm: horizontal distance of ring cameras / 3D distance of dome cameras
            from the centre, one value per rig.
        height_mm: ring camera heights above the floor, one per camera.
        elevation_deg: dome camera elevations above the centre's horizontal plane.
        target_mm: the capture volume centre every camera looks at.
        target_jitter_mm: std of a per-camera offset of the look-at point.
        azimuth_jitter_deg: std of a per-camera offset from evenly spaced azimuths.
        volume_radius_mm: radius of the volume that should fit in the image.
        coverage: the image half-width spans ``coverage * volume_radius_mm`` at the
            centre's distance (uniform in this range, one value per rig).
        image_sizes: (width, height) choices, one per rig.
        dist_std: std of the random (k1, k2, p1, p2) distortion; zeros = none.
        dome_probability: share of domes drawn by :func:`random_rig`.
    """

    radius_mm: tuple[float, float] = (3500.0, 6500.0)
    height_mm: tuple[float, float] = (1200.0, 2800.0)
    elevation_deg: tuple[float, float] = (10.0, 50.0)
    target_mm: tuple[float, float, float] = (0.0, 0.0, 900.0)
    target_jitter_mm: float = 200.0
    azimuth_jitter_deg: float = 10.0
    volume_radius_mm: float = 2200.0
    coverage: tuple[float, float] = (1.0, 1.4)
    image_sizes: tuple[tuple[int, int], ...] = ((1920, 1080), (1280, 720), (1032, 776), (1000, 1000), (800, 600))
    dist_std: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    dome_probability: float = 0.5


def _mid(r: tuple[float, float]) -> float:
    return 0.5 * (r[0] + r[1])


def _draw(rng: np.random.Generator | None, r: tuple[float, float], size: int | None = None):
    """Uniform in ``r`` (the mid-point when ``rng`` is None)."""
    if rng is None:
        return _mid(r) if size is None else np.full(size, _mid(r))
    return rng.uniform(r[0], r[1], size=size)


def _azimuths(rng: np.random.Generator | None, num_views: int, cfg: RigConfig) -> np.ndarray:
    az = np.arange(num_views) * (2 * np.pi / max(num_views, 1))
    if rng is not None:
        az = az + rng.uniform(0, 2 * np.pi) + np.deg2rad(cfg.azimuth_jitter_deg) * rng.standard_normal(num_views)
    return az


def _finish(rng: np.random.Generator | None, eye: np.ndarray, prefix: str, focal_px, image_size,
            cfg: RigConfig) -> Cameras:
    """Cameras at ``eye`` (V, 3) looking at the (jittered) target."""
    V = eye.shape[0]
    target = np.broadcast_to(np.asarray(cfg.target_mm, dtype=np.float64), (V, 3)).copy()
    if rng is not None:
        target += cfg.target_jitter_mm * rng.standard_normal((V, 3))
    if image_size is None:
        image_size = cfg.image_sizes[0] if rng is None else cfg.image_sizes[int(rng.integers(len(cfg.image_sizes)))]
    W = float(image_size[0])
    if focal_px is None:
        distance = np.linalg.norm(target - eye, axis=-1)
        focal_px = (W / 2) * distance / (_draw(rng, cfg.coverage) * cfg.volume_radius_mm)
    focal = torch.as_tensor(np.broadcast_to(np.asarray(focal_px, dtype=np.float64), (V,)).copy())
    cams = Cameras.from_lookat(torch.as_tensor(eye), torch.as_tensor(target), focal,
                               (int(image_size[0]), int(image_size[1])),
                               names=tuple(f"{prefix}_{i:02d}" for i in range(V)))
    if rng is not None and any(cfg.dist_std):
        dist = np.zeros((V, 8))
        dist[:, :4] = rng.standard_normal((V, 4)) * np.asarray(cfg.dist_std)
        cams = replace(cams, dist=torch.as_tensor(dist))
    return cams


def _check_views(num_views: int) -> None:
    if int(num_views) < 1:
        raise DisposeInputError(f"a rig needs at least one camera, got {num_views}", field="num_views",
                                fix="pass num_views >= 1")


def ring_rig(rng: np.random.Generator | None, num_views: int, *, radius_mm: float | None = None,
             height_mm: float | None = None, focal_px: float | None = None,
             image_size: tuple[int, int] | None = None, cfg: RigConfig = RigConfig()) -> Cameras:
    """V cameras around the volume on a horizontal ring.

    Args:
        rng: random source, or None for the deterministic mid-range rig.
        num_views: V.
        radius_mm: ring radius (default: drawn from ``cfg.radius_mm``).
        height_mm: every camera's height (default: one draw per camera from ``cfg.height_mm``).
        focal_px: focal length of every camera (default: from ``cfg.coverage``).
        image_size: (width, height) (default: drawn from ``cfg.image_sizes``).
        cfg: the distributions.
    """
    _check_views(num_views)
    radius = _draw(rng, cfg.radius_mm) if radius_mm is None else float(radius_mm)
    heights = _draw(rng, cfg.height_mm, num_views) if height_mm is None else np.full(num_views, float(height_mm))
    az = _azimuths(rng, num_views, cfg)
    cx, cy = cfg.target_mm[0], cfg.target_mm[1]
    eye = np.stack([cx + radius * np.cos(az), cy + radius * np.sin(az), heights], axis=-1)
    return _finish(rng, eye, "ring", focal_px, image_size, cfg)


def dome_rig(rng: np.random.Generator | None, num_views: int, *, radius_mm: float | None = None,
             focal_px: float | None = None, image_size: tuple[int, int] | None = None,
             cfg: RigConfig = RigConfig()) -> Cameras:
    """V cameras on a dome (a sphere cap above the volume centre), elevations from ``cfg.elevation_deg``.

    Without ``rng`` elevations alternate between the ends of the range.
    """
    _check_views(num_views)
    radius = _draw(rng, cfg.radius_mm) if radius_mm is None else float(radius_mm)
    if rng is None:
        elev = np.where(np.arange(num_views) % 2 == 0, cfg.elevation_deg[0], cfg.elevation_deg[1])
    else:
        elev = rng.uniform(cfg.elevation_deg[0], cfg.elevation_deg[1], size=num_views)
    el, az = np.deg2rad(elev), _azimuths(rng, num_views, cfg)
    eye = np.asarray(cfg.target_mm) + radius * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                                         np.sin(el)], axis=-1)
    return _finish(rng, eye, "dome", focal_px, image_size, cfg)


def random_rig(rng: np.random.Generator, num_views: int, cfg: RigConfig = RigConfig()) -> Cameras:
    """A ring or, with probability ``cfg.dome_probability``, a dome."""
    if rng.random() < cfg.dome_probability:
        return dome_rig(rng, num_views, cfg=cfg)
    return ring_rig(rng, num_views, cfg=cfg)


def make_rig(kind: str, rng: np.random.Generator, num_views: int, cfg: RigConfig = RigConfig()) -> Cameras:
    """A rig of ``kind`` ``ring``, ``dome`` or ``random``."""
    if kind == "ring":
        return ring_rig(rng, num_views, cfg=cfg)
    if kind == "dome":
        return dome_rig(rng, num_views, cfg=cfg)
    if kind == "random":
        return random_rig(rng, num_views, cfg)
    raise DisposeInputError(f"unknown rig '{kind}'", field="rig", fix="use ring, dome, random or real")


def volume_center(cameras: Cameras) -> np.ndarray:
    """(3,) mm point closest (least squares) to all optical axes; the volume a real rig looks at.

    A single camera, or parallel axes, give the point :data:`FALLBACK_DEPTH_MM` in front of the first camera.
    """
    C = cameras.centers().detach().cpu().double().numpy()
    d = cameras.R[:, 2, :].detach().cpu().double().numpy()  # optical axes in world coordinates
    A = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    M, b = A.sum(axis=0), np.einsum("vij,vj->i", A, C)
    if np.linalg.cond(M) > MAX_AXES_CONDITION:
        return C[0] + FALLBACK_DEPTH_MM * d[0]
    return np.linalg.solve(M, b)
