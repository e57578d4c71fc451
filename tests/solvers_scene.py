"""Synthetic multi-person multi-view scenes for the solver tests (Panoptic-15, world mm)."""
from __future__ import annotations

import numpy as np
import torch

from dispose.data.frames import ViewDetections
from dispose.geometry import Cameras

# A standing Panoptic-15 skeleton facing +y, feet on the floor (mm); bone lengths match the
# anatomy table's means.
TEMPLATE = np.array([
    [0, 0, 1450], [0, 80, 1600], [0, 0, 950],
    [180, 0, 1450], [200, 0, 1150], [210, 0, 900], [110, 0, 950], [115, 0, 530], [120, 0, 115],
    [-180, 0, 1450], [-200, 0, 1150], [-210, 0, 900], [-110, 0, 950], [-115, 0, 530], [-120, 0, 115],
], dtype=np.float64)


def random_people(rng: np.random.Generator, num_people: int, area_mm: float = 1000.0, min_sep_mm: float = 700.0,
                  joint_noise_mm: float = 15.0) -> np.ndarray:
    """(P, 15, 3) skeletons with random yaw and positions at least ``min_sep_mm`` apart."""
    roots: list[np.ndarray] = []
    while len(roots) < num_people:
        c = rng.uniform(-area_mm, area_mm, size=2)
        if all(np.linalg.norm(c - r) >= min_sep_mm for r in roots):
            roots.append(c)
    out = []
    for c in roots:
        a = rng.uniform(0, 2 * np.pi)
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        pose = TEMPLATE @ Rz.T + rng.normal(0, joint_noise_mm, TEMPLATE.shape)
        pose[:, :2] += c
        out.append(pose)
    return np.stack(out)


def make_views(cams: Cameras, people: np.ndarray, rng: np.random.Generator, noise_px: float = 1.0,
               score: float = 0.9, hidden: dict[int, list[int]] | None = None, shuffle: bool = True
               ) -> tuple[ViewDetections, ...]:
    """Project ``people`` (P, 15, 3) into every view, add noise, shuffle; ``hidden[v]`` = people not seen in v.

    Each view's ``person_ids`` gives the ground-truth person of every detection.
    """
    uv, _ = cams.project(torch.as_tensor(people))
    uv = uv.numpy()
    views = []
    for v in range(cams.num_views):
        ids = [p for p in range(len(people)) if p not in (hidden or {}).get(v, [])]
        if shuffle:
            ids = list(rng.permutation(ids))
        det = np.zeros((len(ids), 15, 3))
        if ids:
            det[..., :2] = uv[v, ids] + rng.normal(0, noise_px, (len(ids), 15, 2))
            det[..., 2] = score
        views.append(ViewDetections(poses=det, person_ids=np.array(ids, dtype=np.int64)))
    return tuple(views)


def association_to_ids(edges: torch.Tensor, views: tuple[ViewDetections, ...]) -> list[tuple[int, ...]]:
    """Each associated person as the tuple of ground-truth ids per view (-1 = dustbin)."""
    out = []
    for row in edges.tolist():
        out.append(tuple(int(views[v].person_ids[i]) if i >= 0 else -1 for v, i in enumerate(row)))
    return out
