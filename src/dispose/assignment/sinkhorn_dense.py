"""Dense multi-marginal Sinkhorn on the full (N_1+1) x ... x (N_V+1) tensor: reference and benchmark.

Index n_v = N_v (the last one) of mode v is that view's dustbin; the all-dustbin
corner plays the role of the sparse solver's fallback edge. The marginal
semantics are those of :func:`dispose.assignment.sinkhorn.sparse_sinkhorn`, so
for a support put into a dense tensor (``-inf`` elsewhere, see
:func:`sparse_to_dense`) both give the same projected log-scores, except that
edges which cannot carry mass (frames with < 2 non-empty views) are ``-inf`` here
and ``LOG_ZERO`` there. Memory and time grow as prod(N_v + 1): small cases only
(V = 5, N = 10 is 161051 entries).
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple, Sequence

import torch

from dispose.assignment.sinkhorn import (MIN_NONEMPTY_VIEWS, EdgeSupport, SinkhornConfig, build_plan,
                                         log_domain_sweeps, run_sinkhorn, sparse_sinkhorn, start_scores)
from dispose.assignment.types import DUSTBIN


def dense_sinkhorn(log_tensor: torch.Tensor, num_iters: int, cfg: SinkhornConfig = SinkhornConfig(),
                   dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Project a dense log-score tensor.

    Args:
        log_tensor: (N_1+1, ..., N_V+1) log-scores (``-inf`` = not in the support), before
            the dustbin prior, which is added here.
        num_iters: L sweeps over the views.
        cfg: marginal mode, capacity, prior and eps mass (``num_iters``/``fallback_edge`` unused).

    Returns:
        Projected log-scores, same shape, in ``dtype``.
    """
    x = log_tensor.to(dtype)
    shape = x.shape
    V = x.dim()
    counts = [s - 1 for s in shape]
    alive = sum(n > 0 for n in counts) >= MIN_NONEMPTY_VIEWS
    n_dust = torch.zeros(shape, dtype=dtype)
    any_real = torch.zeros(shape, dtype=torch.bool)
    for v, n in enumerate(counts):
        idx = torch.arange(n + 1).reshape([-1 if u == v else 1 for u in range(V)])
        n_dust = n_dust + (idx == n).to(dtype)
        any_real = any_real | (idx < n)
    x = x + cfg.dustbin_prior * n_dust
    if not alive:
        x = torch.where(any_real, torch.full_like(x, -math.inf), x)
    targets, constrained = [], []
    for n in counts:
        t = torch.zeros(n + 1, dtype=dtype)
        c = torch.ones(n + 1, dtype=torch.bool)
        if cfg.marginals == "capacity":
            N = float(cfg.capacity)
            t[:n] = -math.log(N)
            t[n] = math.log((N - n + cfg.dustbin_eps_mass) / N) if alive else 0.0
        else:
            c[n] = False
        c[:n] = alive
        targets.append(t)
        constrained.append(c)
    for _ in range(num_iters):
        for v in range(V):
            others = [u for u in range(V) if u != v]
            lse = torch.logsumexp(x, dim=others) if others else x
            ok = constrained[v] & torch.isfinite(lse)
            delta = torch.where(ok, targets[v] - lse, torch.zeros_like(lse))
            x = x + delta.reshape([-1 if u == v else 1 for u in range(V)])
    return x


def sparse_to_dense(log_scores: torch.Tensor, edges: torch.Tensor, num_nodes: Sequence[int],
                    fallback_edge: bool = True) -> torch.Tensor:
    """Scatter one frame's support (E,) / (E, V) into a dense (N_1+1, ..., N_V+1) tensor, ``-inf`` elsewhere.

    The all-dustbin corner gets 0 (the sparse fallback edge's base score) when the
    support has no all-dustbin edge and ``fallback_edge`` is set.
    """
    shape = tuple(int(n) + 1 for n in num_nodes)
    dense = torch.full(shape, -math.inf, dtype=log_scores.dtype)
    idx = dense_index(edges, num_nodes)
    if fallback_edge and not bool((edges == DUSTBIN).all(1).any()):
        dense[tuple(int(n) for n in num_nodes)] = 0.0
    dense[idx] = log_scores
    return dense


def dense_index(edges: torch.Tensor, num_nodes: Sequence[int]) -> tuple[torch.Tensor, ...]:
    """Per-view index tensors (E,) of the edges (E, V) into the dense tensor (dustbin -> N_v)."""
    return tuple(torch.where(edges[:, v] == DUSTBIN, int(n), edges[:, v]) for v, n in enumerate(num_nodes))


class BenchResult(NamedTuple):
    """Best-of-``repeats`` wall-clock seconds of one projection.

    ``sparse_s`` includes validating the support and building the plan; the ``planned`` times
    reuse a plan (as the sampler does for its 22 projections): ``sparse_planned_s`` the default
    log-domain kernel (numpy on the host without autograd), ``sparse_planned_torch_s`` the same
    log-domain sweeps in torch (the training path), ``sparse_planned_exp_s`` the opt-in
    exp-domain kernel (``kernel="auto"``), each from the raw scores (start scores included);
    ``speedup`` = dense_s / sparse_s.
    """

    sparse_s: float
    sparse_planned_s: float
    sparse_planned_torch_s: float
    sparse_planned_exp_s: float
    dense_s: float
    speedup: float
    num_edges: int
    dense_entries: int


def random_support(V: int, N: int, num_edges: int, generator: torch.Generator) -> torch.Tensor:
    """A realistic pruned support (E, V): N people seen in every view plus random partial edges.

    Every person i is node i in every view; the other edges pick a random subset of
    >= 2 views and random nodes; duplicates are removed, so E <= num_edges.
    """
    rows = [torch.arange(N)[:, None].expand(N, V)]
    extra = max(num_edges - N, 0)
    nodes = torch.randint(0, N, (extra, V), generator=generator)
    keep = torch.rand((extra, V), generator=generator) < 0.6
    keep[:, :2] = True
    rows.append(torch.where(keep, nodes, torch.full_like(nodes, DUSTBIN)))
    return torch.unique(torch.cat(rows), dim=0)


def bench_sinkhorn(V: int = 5, N: int = 10, num_edges: int = 300, num_iters: int = 4, repeats: int = 20,
                   seed: int = 0, device: str = "cpu") -> BenchResult:
    """Time the sparse solver (on a pruned support) against the dense one (on the FULL tensor).

    Both use the release's capacity marginals and ``num_iters`` sweeps, float64, on ``device``.
    Returns the best of ``repeats`` interleaved runs (robust to a busy machine). CPU runs use the current
    ``torch.get_num_threads()``.
    """
    gen = torch.Generator().manual_seed(seed)
    edges = random_support(V, N, num_edges, gen).to(device)
    scores = torch.randn(edges.shape[0], generator=gen, dtype=torch.float64).to(device)
    dense = torch.randn(tuple([N + 1] * V), generator=gen, dtype=torch.float64).to(device)
    cfg = SinkhornConfig(capacity=N)
    plan = build_plan(EdgeSupport.create(edges, [N] * V), cfg)
    sync = torch.cuda.synchronize if edges.is_cuda else (lambda: None)

    fns = (lambda: sparse_sinkhorn(scores, edges, [N] * V, num_iters, capacity=N),
           lambda: run_sinkhorn(plan, scores, num_iters),
           lambda: log_domain_sweeps(plan, start_scores(plan, scores, torch.float64), num_iters),
           lambda: run_sinkhorn(plan, scores, num_iters, kernel="auto"),
           lambda: dense_sinkhorn(dense, num_iters, cfg))
    best = [math.inf] * len(fns)
    for _ in range(repeats + 1):  # interleaved, so that all of them see the same machine load
        for k, fn in enumerate(fns):
            sync()
            t0 = time.perf_counter()
            fn()
            sync()
            best[k] = min(best[k], time.perf_counter() - t0)
    sparse_s, planned_s, torch_s, exp_s, dense_s = best
    return BenchResult(sparse_s, planned_s, torch_s, exp_s, dense_s, dense_s / sparse_s, int(edges.shape[0]),
                       dense.numel())


if __name__ == "__main__":  # python -m dispose.assignment.sinkhorn_dense [num_threads] [device]
    import sys
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
    print(bench_sinkhorn(device=sys.argv[2] if len(sys.argv) > 2 else "cpu"))
