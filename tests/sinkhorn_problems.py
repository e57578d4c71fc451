"""Shared Sinkhorn test problems: random batched supports with scores."""
from __future__ import annotations

import torch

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
