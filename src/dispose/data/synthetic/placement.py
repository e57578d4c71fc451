"""Put root-centred poses on the floor: random yaw, random position, people kept apart.

>>> import numpy as np
>>> local = np.zeros((2, 15, 3)); local[..., 2] = 1000.0
>>> out = place_people(np.random.default_rng(0), local, min_root_distance_mm=500.0)
>>> bool(np.linalg.norm(out[0, 2, :2] - out[1, 2, :2]) >= 500.0)
True
"""
from __future__ import annotations

import numpy as np

from dispose.errors import DisposeInputError

ROOT = 2  # PANOPTIC15 mid_hip
# Candidate positions tried at once per person, and fresh starts of a scene, before giving up.
PLACEMENT_CANDIDATES = 512
PLACEMENT_RESTARTS = 20


def yaw_matrices(yaw: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations by ``yaw`` (n,) radians about the world z axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros((yaw.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def recentre(poses: np.ndarray, root: int = ROOT) -> np.ndarray:
    """(n, J, 3) poses moved so that each root is above the origin (z kept)."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[..., :2] -= out[:, root:root + 1, :2]
    return out


def _draw_roots(rng: np.random.Generator, n: int, center: np.ndarray, half: np.ndarray,
                min_dist: float) -> np.ndarray | None:
    """(n, 2) roots at least ``min_dist`` apart, drawn one after the other; None if one does not fit."""
    roots = np.zeros((n, 2))
    for i in range(n):
        num = PLACEMENT_CANDIDATES if i and min_dist > 0 else 1
        cand = center + rng.uniform(-1.0, 1.0, size=(num, 2)) * half
        if i and min_dist > 0:
            ok = np.flatnonzero(np.linalg.norm(cand[:, None, :] - roots[None, :i], axis=-1).min(axis=1) >= min_dist)
            if ok.size == 0:
                return None
            cand = cand[ok[:1]]
        roots[i] = cand[0]
    return roots


def place_people(rng: np.random.Generator, local: np.ndarray, *, area_mm: tuple[float, float] = (4000.0, 4000.0),
                 center_mm: tuple[float, float] = (0.0, 0.0), min_root_distance_mm: float = 0.0,
                 root: int = ROOT) -> np.ndarray:
    """Turn and move root-centred poses into one scene.

    Args:
        rng: the random source.
        local: (n, J, 3) mm poses with each root above the origin (z = height).
        area_mm: (width x, depth y) of the rectangle the roots are drawn from.
        center_mm: (x, y) of that rectangle's centre.
        min_root_distance_mm: horizontal distance every pair of roots keeps; people are
            placed one after the other, each from :data:`PLACEMENT_CANDIDATES` uniform
            candidates, the first one far enough from all placed people being taken;
            a scene where someone does not fit starts again (:data:`PLACEMENT_RESTARTS` times).
        root: the root joint index.

    Returns:
        (n, J, 3) world poses; each pose turned by a uniform yaw about its root.

    Raises:
        DisposeInputError: no candidate fits (too many people for the area).
    """
    local = np.asarray(local, dtype=np.float64)
    n = local.shape[0]
    half = np.asarray(area_mm, dtype=np.float64) / 2
    center = np.asarray(center_mm, dtype=np.float64)
    out = np.einsum("nij,nkj->nki", yaw_matrices(rng.uniform(0.0, 2 * np.pi, size=n)), recentre(local, root))
    for _ in range(PLACEMENT_RESTARTS):
        roots = _draw_roots(rng, n, center, half, min_root_distance_mm)
        if roots is not None:
            break
    else:
        raise DisposeInputError(
            f"cannot place {n} people {min_root_distance_mm:.0f} mm apart in a "
            f"{area_mm[0]:.0f} x {area_mm[1]:.0f} mm area", field="area_mm",
            fix="enlarge the area, lower the number of people or the minimum distance")
    out[..., :2] += roots[:, None, :]
    return out
