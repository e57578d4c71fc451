"""Synthetic dome benchmark of :func:`dispose.assignment.hypergraph.build_hypergraph`.

``bench_hypergraph`` times the builder on Panoptic-HD-like rigs (cameras on a dome of
radius 4.5 m looking at the centre, 1920x1080 px, f = 1400 px) with K people's roots at
1 m height spread over 4 x 4 m and 3 px pixel noise, and reports the support size and
whether every person's all-views hyperedge is in it.
"""
from __future__ import annotations

import time
import warnings
from typing import Sequence

import torch

from dispose.assignment.hypergraph import HypergraphConfig, build_hypergraph
from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.geometry import Cameras
from dispose.geometry.cameras import MIN_DEPTH_MM

# Synthetic dome (ours, Panoptic-HD-like).
BENCH_DOME_RADIUS_MM = 4500.0
BENCH_IMAGE_SIZE = (1920, 1080)
BENCH_FOCAL_PX = 1400.0
BENCH_ROOT_HEIGHT_MM = 1000.0
BENCH_AREA_HALF_MM = 2000.0  # roots spread over 4 x 4 m
BENCH_NOISE_PX = 3.0


def bench_scene(num_views: int, num_people: int, seed: int = 0) -> tuple[Cameras, list, list, list]:
    """Cameras on a dome looking at the centre, and noisy 2D roots of ``num_people`` people.

    Returns ``(cams, node_uv, node_score, node_person)`` with the first two in the format of
    :func:`build_hypergraph` (J = 1) and ``node_person[v]`` (N_v,) the person of each node; nodes of
    each view are shuffled, roots behind a camera or outside its image are dropped.
    """
    g = torch.Generator().manual_seed(seed)
    k = torch.arange(num_views, dtype=torch.float64)
    azim = k * torch.pi * (3 - 5 ** 0.5)  # golden-angle spiral over the dome
    elev = torch.deg2rad(10 + 45 * (k + 0.5) / num_views)
    eye = BENCH_DOME_RADIUS_MM * torch.stack([elev.cos() * azim.cos(), elev.cos() * azim.sin(), elev.sin()], -1)
    eye[:, 2] += BENCH_ROOT_HEIGHT_MM
    target = torch.tensor([[0.0, 0.0, BENCH_ROOT_HEIGHT_MM]]).expand(num_views, 3)
    cams = Cameras.from_lookat(eye, target, BENCH_FOCAL_PX, BENCH_IMAGE_SIZE)
    roots = (torch.rand(num_people, 3, generator=g, dtype=torch.float64) * 2 - 1) * BENCH_AREA_HALF_MM
    roots[:, 2] = BENCH_ROOT_HEIGHT_MM
    uv, depth = cams.project(roots)
    uv = uv + BENCH_NOISE_PX * torch.randn(uv.shape, generator=g, dtype=torch.float64)
    seen = cams.inside_image(uv) & (depth > MIN_DEPTH_MM)
    node_uv, node_score, node_person = [], [], []
    for v in range(num_views):
        person = torch.nonzero(seen[v])[:, 0]
        person = person[torch.randperm(person.numel(), generator=g)]
        node_person.append(person)
        node_uv.append(uv[v, person][:, None, :])
        node_score.append(0.5 + 0.5 * torch.rand(person.numel(), 1, generator=g, dtype=torch.float64))
    return cams, node_uv, node_score, node_person


def full_edges_found(hg: Hypergraph, node_person: list, num_people: int) -> int:
    """How many people have their all-views edge (every view that sees them) in ``hg``."""
    V = hg.num_views
    truth = torch.full((num_people, V), DUSTBIN, dtype=torch.long)
    for v in range(V):
        truth[node_person[v], v] = torch.arange(node_person[v].numel())
    found = (hg.edges[None, :, :] == truth[:, None, :]).all(-1).any(1)
    return int((found & ((truth >= 0).sum(1) >= 2)).sum())


def bench_hypergraph(views: Sequence[int] = (3, 5, 7, 10, 31), people: Sequence[int] = (1, 4, 10),
                     repeats: int = 3, cfg: HypergraphConfig = HypergraphConfig(), seed: int = 0) -> list[dict]:
    """Time :func:`build_hypergraph` on :func:`bench_scene` rigs.

    Returns one dict per (V, K) with keys ``views, people, nodes, edges, multi_view_edges,
    full_edges_found`` (people whose all-views edge is in the support), ``truncated, dominant, best_ms,
    median_ms`` (wall-clock ms of the whole build, best / median of ``repeats``).
    """
    rows = []
    for V in views:
        for K in people:
            cams, uv, sc, person = bench_scene(V, K, seed)
            times = []
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    hg = build_hypergraph(cams, uv, sc, cfg)
                    times.append(1000 * (time.perf_counter() - t0))
            times.sort()
            M = sum(hg.num_nodes)
            rows.append(dict(views=V, people=K, nodes=M, edges=hg.num_edges, multi_view_edges=hg.num_edges - M,
                             full_edges_found=full_edges_found(hg, person, K), truncated=hg.truncated, dominant=hg.dominant,
                             best_ms=round(times[0], 2), median_ms=round(times[len(times) // 2], 2)))
    return rows
