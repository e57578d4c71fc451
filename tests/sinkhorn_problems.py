"""Shared Sinkhorn test problems: random batched supports with scores."""
from __future__ import annotations

import math

import torch
from hypothesis import strategies as st

from dispose.assignment.sinkhorn import EdgeSupport, SinkhornConfig, build_plan
from dispose.assignment.sinkhorn_dense import random_support


def batched_problem(seed, sizes, marg="capacity", spread=30.0):
    """Frames of the given (V,) node counts stacked into one support, scores uniform in +-spread."""
    gen = torch.Generator().manual_seed(seed)
    V = max(len(n) for n in sizes)
    rows, batch, counts = [], [], []
    for b, n in enumerate(sizes):
        N = max(max(n), 1)
        e = random_support(len(n), N, 8 * N, gen)
        e = torch.where(e < torch.tensor(n), e, -1)  # views with fewer nodes
        e = e[(e >= 0).any(1)]
        rows.append(torch.nn.functional.pad(e, (0, V - len(n)), value=-1))
        batch.append(torch.full((e.shape[0],), b))
        counts.append(list(n) + [0] * (V - len(n)))
    edges = torch.cat(rows)
    sup = EdgeSupport.create(edges, torch.tensor(counts), torch.cat(batch))
    scores = (torch.rand(edges.shape[0], generator=gen, dtype=torch.float64) * 2 - 1) * spread
    return build_plan(sup, SinkhornConfig(marginals=marg)), scores


# Scores that stress the numerics: huge, tiny, at the exp() limits of float64, excluded (-inf).
FINITE_EXTREME_SCORES = (1e4, -1e4, 700.0, -745.0, 0.0, 1.7e308, -1.7e308, 1e-300)
EXTREME_SCORES = (*FINITE_EXTREME_SCORES, -math.inf)


@st.composite
def support_problems(draw, max_views: int = 6, max_nodes: int = 6, max_edges: int = 25, spread: float = 50.0,
                     special: tuple[float, ...] = EXTREME_SCORES, min_iters: int = 0):
    """A random single-frame support and scores: (edges (E, V), num_nodes, scores (E,) float64,
    marginal mode, sweeps, fallback_edge). Scores are uniform in +-spread or one of ``special``."""
    V = draw(st.integers(1, max_views))
    num_nodes = [draw(st.integers(0, max_nodes)) for _ in range(V)]
    E = draw(st.integers(0, max_edges))
    rows = [[draw(st.integers(-1, n - 1)) if n else -1 for n in num_nodes] for _ in range(E)]
    vals = draw(st.lists(st.one_of(st.floats(-spread, spread), st.sampled_from(special)), min_size=E, max_size=E))
    return (torch.tensor(rows, dtype=torch.long).reshape(E, V), num_nodes,
            torch.tensor(vals, dtype=torch.float64).reshape(E), draw(st.sampled_from(["capacity", "unit"])),
            draw(st.integers(min_iters, 4)), draw(st.booleans()))


def problem_plan(problem):
    """The Sinkhorn plan of a drawn :func:`support_problems` problem (its marginal mode and fallback)."""
    edges, num_nodes, _scores, marg, _iters, fallback = problem
    return build_plan(EdgeSupport.create(edges, num_nodes), SinkhornConfig(marginals=marg, fallback_edge=fallback))
