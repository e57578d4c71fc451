"""Sparse multi-marginal Sinkhorn: dense oracle, marginals at convergence, release numbers, NaN-freedom."""
from __future__ import annotations

import itertools
import math

import pytest
import numpy as np
import torch
from hypothesis import given, settings
from sinkhorn_problems import FINITE_EXTREME_SCORES, problem_plan, support_problems

from dispose.assignment.sinkhorn import (LOG_ZERO, EdgeSupport, SinkhornConfig, build_plan, run_sinkhorn,
                                         sparse_sinkhorn)
from dispose.assignment.sinkhorn_dense import (bench_sinkhorn, dense_index, dense_sinkhorn, random_support,
                                               sparse_to_dense)
from dispose.errors import DisposeInputError

HYP = settings(max_examples=40, deadline=None)


def all_edges(num_nodes):
    """Every tuple of the full product except the all-dustbin one, (E, V)."""
    ranges = [list(range(n)) + [-1] for n in num_nodes]
    rows = [r for r in itertools.product(*ranges) if any(i >= 0 for i in r)]
    return torch.tensor(rows, dtype=torch.long).reshape(-1, len(num_nodes))


def random_subset(edges, gen, p=0.6):
    keep = torch.rand(edges.shape[0], generator=gen) < p
    keep[0] = True
    return edges[keep]


def marginals(log_x, edges, num_nodes, edge_batch=None):
    """Per (frame, view, node) summed mass as a dict (loop reference)."""
    out = {}
    x = log_x.exp()
    for e in range(edges.shape[0]):
        b = 0 if edge_batch is None else int(edge_batch[e])
        for v in range(edges.shape[1]):
            i = int(edges[e, v])
            if i >= 0:
                out[(b, v, i)] = out.get((b, v, i), 0.0) + float(x[e])
    return out


@pytest.mark.parametrize("marg", ["capacity", "unit"])
@pytest.mark.parametrize("num_nodes", [(2, 3), (1, 2, 2), (3, 0, 2), (2, 1, 2, 1), (0, 3, 0), (3,)])
def test_sparse_matches_dense(marg, num_nodes):
    gen = torch.Generator().manual_seed(sum(num_nodes) + len(num_nodes))
    edges = random_subset(all_edges(num_nodes), gen)
    scores = torch.randn(edges.shape[0], generator=gen, dtype=torch.float64) * 2
    cfg = SinkhornConfig(marginals=marg, capacity=4)
    sparse = sparse_sinkhorn(scores, edges, list(num_nodes), 5, marginals=marg, capacity=4)
    dense = dense_sinkhorn(sparse_to_dense(scores, edges, num_nodes), 5, cfg)[dense_index(edges, num_nodes)]
    dense = torch.where(torch.isinf(dense), torch.full_like(dense, LOG_ZERO), dense)  # dead edges
    torch.testing.assert_close(sparse, dense, atol=1e-9, rtol=0)


def test_sparse_matches_dense_with_all_dust_edge_and_no_fallback():
    num_nodes = (2, 2, 1)
    edges = torch.cat([all_edges(num_nodes), torch.full((1, 3), -1)])
    scores = torch.linspace(-2, 2, edges.shape[0], dtype=torch.float64)
    for fallback in (True, False):
        cfg = SinkhornConfig(fallback_edge=fallback)
        sparse = sparse_sinkhorn(scores[:-1], edges[:-1], list(num_nodes), 4, fallback_edge=fallback)
        dense = dense_sinkhorn(sparse_to_dense(scores[:-1], edges[:-1], num_nodes, fallback), 4, cfg)
        torch.testing.assert_close(sparse, dense[dense_index(edges[:-1], num_nodes)], atol=1e-9, rtol=0)
    # an explicit all-dust edge replaces the fallback edge
    sparse = sparse_sinkhorn(scores, edges, list(num_nodes), 4)
    dense = dense_sinkhorn(sparse_to_dense(scores, edges, num_nodes), 4)
    torch.testing.assert_close(sparse, dense[dense_index(edges, num_nodes)], atol=1e-9, rtol=0)


def test_batched_frames_equal_separate_frames():
    """Frames of different sizes (and a padded view) give the same result batched and alone."""
    gen = torch.Generator().manual_seed(3)
    sizes = [(2, 3, 1), (3, 3, 0), (1, 0, 0), (2, 2, 2)]
    parts, scores, batch = [], [], []
    for b, n in enumerate(sizes):
        e = random_subset(all_edges(n), gen)
        parts.append(e)
        scores.append(torch.randn(e.shape[0], generator=gen, dtype=torch.float64))
        batch.append(torch.full((e.shape[0],), b))
    out = sparse_sinkhorn(torch.cat(scores), torch.cat(parts), torch.tensor(sizes), 4, edge_batch=torch.cat(batch))
    alone = torch.cat([sparse_sinkhorn(s, e, list(n), 4) for s, e, n in zip(scores, parts, sizes)])
    torch.testing.assert_close(out, alone, atol=1e-12, rtol=0)
    # dropping the zero-node third view of frame 1 changes nothing (padding is exact)
    start = parts[0].shape[0]
    frame1 = sparse_sinkhorn(scores[1], parts[1][:, :2], [3, 3], 4)
    torch.testing.assert_close(frame1, alone[start:start + parts[1].shape[0]], atol=1e-12, rtol=0)


def partition_support(num_nodes, num_partitions, gen):
    """Union of random exact covers (each feasible), so the support has a positive feasible point."""
    rows = set()
    for _ in range(num_partitions):
        P = max(num_nodes)
        people = [[-1] * len(num_nodes) for _ in range(P)]
        for v, n in enumerate(num_nodes):
            for i, p in enumerate(torch.randperm(P, generator=gen)[:n].tolist()):
                people[p][v] = i
        rows.update(tuple(p) for p in people if any(i >= 0 for i in p))
    return torch.tensor(sorted(rows), dtype=torch.long)


@pytest.mark.parametrize("marg", ["capacity", "unit"])
@pytest.mark.parametrize("seed", range(4))
def test_marginals_converge_to_targets(marg, seed):
    gen = torch.Generator().manual_seed(seed)
    V = 2 + seed % 3
    num_nodes = [int(torch.randint(1, 5, (1,), generator=gen)) for _ in range(V)]
    edges = partition_support(num_nodes, 3, gen)
    scores = torch.randn(edges.shape[0], generator=gen, dtype=torch.float64) * 3
    out = sparse_sinkhorn(scores, edges, num_nodes, 1000, marginals=marg, capacity=5)
    target = 1.0 / 5 if marg == "capacity" else 1.0
    got = marginals(out, edges, num_nodes)
    assert len(got) == sum(num_nodes)
    for key, mass in got.items():
        assert mass == pytest.approx(target, abs=1e-6), key
    if marg == "capacity":  # one fallback edge appended, with start score alpha * V
        plan = build_plan(EdgeSupport.create(edges, num_nodes), SinkhornConfig(capacity=5))
        assert plan.prior.shape[0] == edges.shape[0] + 1
        assert float(plan.prior[-1]) == pytest.approx(0.6607 * V)


def test_release_gt_encoding_numbers():
    """3 people in all 5 views, the 1023 unpruned edges, +-5 logits, 4 sweeps (release facts Sec. 2)."""
    edges = all_edges([3] * 5)
    assert edges.shape[0] == 1023
    pos = (edges == torch.arange(3)[:, None, None]).all(-1).any(0)
    logits = torch.where(pos, 5.0, -5.0).double()
    out = sparse_sinkhorn(logits, edges, [3] * 5, 4)
    x = out.exp()
    assert x[pos].mean().item() == pytest.approx(0.079, abs=2e-3)
    assert out[pos].mean().item() == pytest.approx(-2.53, abs=0.03)
    neg = out[~pos]
    assert -12.6 < neg.min().item() and neg.max().item() < -6.0
    assert neg.median().item() == pytest.approx(-11.0, abs=0.6)
    fallback_mass = (1 + 1e-3 / 10) - x.sum().item()  # each view totals (N + eps) / N
    assert fallback_mass == pytest.approx(0.66, abs=0.02)


def test_dead_graph_sends_everything_to_dustbin():
    edges = torch.tensor([[0, -1], [1, -1]])
    out = sparse_sinkhorn(torch.tensor([3.0, -2.0]), edges, [2, 0], 4)
    assert torch.equal(out, torch.full((2,), LOG_ZERO, dtype=torch.float64))
    assert sparse_sinkhorn(torch.tensor([1.0]), torch.tensor([[0, -1]]), [1, 0], 4, marginals="unit")[0] == LOG_ZERO


def test_empty_and_single_edge():
    out = sparse_sinkhorn(torch.zeros(0), torch.zeros((0, 3), dtype=torch.long), [2, 1, 0], 4)
    assert out.shape == (0,)
    out = sparse_sinkhorn(torch.tensor([100.0]), torch.tensor([[0, 0]]), [1, 1], 4)
    assert out.item() == pytest.approx(-math.log(10), abs=1e-9)  # node mass 1/N exactly


def test_minus_inf_excludes_an_edge():
    edges = torch.tensor([[0, 0], [0, -1], [-1, 0]])
    s = torch.tensor([-math.inf, 0.0, 0.0], dtype=torch.float64, requires_grad=True)
    out = sparse_sinkhorn(s, edges, [1, 1], 4)
    assert out[0] == -math.inf and torch.isfinite(out[1:]).all()
    out.exp().sum().backward()
    assert torch.isfinite(s.grad).all() and s.grad[0] == 0


def test_bad_input_raises():
    with pytest.raises(DisposeInputError, match="edges"):
        sparse_sinkhorn(torch.zeros(1), torch.tensor([[2, 0]]), [2, 1], 1)
    with pytest.raises(DisposeInputError, match="num_nodes"):
        sparse_sinkhorn(torch.zeros(1), torch.tensor([[0, 0]]), [1, 1, 1], 1)
    with pytest.raises(DisposeInputError, match="capacity"):
        sparse_sinkhorn(torch.zeros(1), torch.tensor([[0, 0]]), [11, 1], 1)
    with pytest.raises(DisposeInputError, match="NaN"):
        sparse_sinkhorn(torch.tensor([math.nan]), torch.tensor([[0, 0]]), [1, 1], 1)
    with pytest.raises(DisposeInputError, match="edge_batch"):
        sparse_sinkhorn(torch.zeros(1), torch.tensor([[0, 0]]), torch.ones(2, 2, dtype=torch.long), 1)
    with pytest.raises(DisposeInputError, match="marginal"):
        SinkhornConfig(marginals="exact")


@pytest.mark.parametrize("kwargs, field", [
    (dict(dustbin_prior=math.nan), "dustbin_prior"), (dict(dustbin_prior=math.inf), "dustbin_prior"),
    (dict(dustbin_eps_mass=math.nan), "dustbin_eps_mass"), (dict(dustbin_eps_mass=-0.5), "dustbin_eps_mass"),
    (dict(num_iters=2.5), "num_iters"), (dict(capacity=3.0), "capacity"),
    (dict(num_nodes=[2.9, 1]), "num_nodes"), (dict(num_nodes=["a", 1]), "num_nodes"),
    (dict(num_nodes=[math.inf, 1]), "num_nodes"),
    (dict(log_scores=np.zeros(2)), "log_scores"), (dict(log_scores=[0.0, 0.0]), "log_scores"),
    (dict(edge_batch=torch.tensor([0.7, 0.0])), "edge_batch"),
    (dict(edges=torch.zeros(2, 0, dtype=torch.long), num_nodes=[]), "edges"),
])
def test_bad_arguments_name_their_field_instead_of_giving_nan(kwargs, field):
    """Every argument that could make the projection NaN, or be truncated silently, is refused."""
    args = dict(log_scores=torch.zeros(2), edges=torch.tensor([[0, 0], [1, -1]]), num_nodes=[2, 1], num_iters=4,
                capacity=3)
    args.update(kwargs)
    with pytest.raises(DisposeInputError) as info:
        sparse_sinkhorn(args.pop("log_scores"), args.pop("edges"), args.pop("num_nodes"), args.pop("num_iters"), **args)
    assert info.value.field == field and info.value.fix
    ok = sparse_sinkhorn(torch.zeros(2), torch.tensor([[0, 0], [1, -1]]), np.array([2, 1]), 4, capacity=3,
                         dustbin_eps_mass=0.0)  # numpy integer counts and a zero epsilon are fine
    assert torch.isfinite(ok).all()


def test_gradcheck():
    edges = torch.tensor([[0, 0, -1], [0, 1, 0], [1, -1, 0], [-1, 1, -1], [1, 0, 0]])
    s = torch.randn(5, dtype=torch.float64, requires_grad=True)
    for marg in ("capacity", "unit"):
        assert torch.autograd.gradcheck(lambda x: sparse_sinkhorn(x, edges, [2, 2, 1], 3, marginals=marg), (s,))


@HYP
@given(support_problems(special=FINITE_EXTREME_SCORES))
def test_never_nan_or_inf(problem):
    edges, num_nodes, scores, marg, iters, fallback = problem
    scores = scores.clone().requires_grad_(True)
    out = sparse_sinkhorn(scores, edges, num_nodes, iters, marginals=marg, fallback_edge=fallback)
    assert out.shape == scores.shape and torch.isfinite(out).all()
    if marg == "capacity" and iters > 0:  # no edge holds more than a view's total mass
        assert (out <= math.log(1 + 1e-3 / 10) + 1e-9).all()
    w = torch.linspace(-1, 1, out.numel(), dtype=torch.float64)
    (out * w).sum().backward()
    assert torch.isfinite(scores.grad).all()
    # after >= 1 sweep every edge with a constrained entry has mass <= ~1, so gradients stay
    # finite through exp() too (the diffusion loss uses the mass); unit-mode all-dust edges are free
    if iters > 0:
        scores.grad = None
        out = sparse_sinkhorn(scores, edges, num_nodes, iters, marginals=marg, fallback_edge=fallback)
        free = (edges < 0).all(1) if marg == "unit" else torch.zeros(out.shape, dtype=torch.bool)
        out[~free].exp().sum().backward()
        assert torch.isfinite(scores.grad).all()


@HYP
@given(support_problems(special=FINITE_EXTREME_SCORES))
def test_batched_plan_reuse_is_pure(problem):
    edges, num_nodes, scores, marg, iters, fallback = problem
    plan = problem_plan(problem)
    a = run_sinkhorn(plan, scores, iters)
    b = run_sinkhorn(plan, scores, iters)
    assert torch.equal(a, b)


def test_bench_runs_and_support_is_realistic():
    gen = torch.Generator().manual_seed(0)
    edges = random_support(5, 10, 300, gen)
    assert 250 <= edges.shape[0] <= 300 and ((edges >= 0).sum(1) >= 2).all()
    res = bench_sinkhorn(V=3, N=4, num_edges=40, repeats=1)
    assert res.dense_entries == 125 and res.sparse_s > 0 and res.dense_s > 0
    assert res.sparse_planned_s > 0 and res.sparse_planned_torch_s > 0 and res.sparse_planned_exp_s > 0


def test_support_from_hypergraphs_pads_views():
    from dispose.assignment.types import Hypergraph

    def graph(edges, counts):
        E, M = edges.shape[0], sum(counts)
        return Hypergraph(edges=edges, num_nodes=tuple(counts), node_uv=torch.zeros(M, 1, 2),
                          node_score=torch.ones(M, 1), node_view=torch.zeros(M, dtype=torch.long),
                          cue=torch.ones(E), d_geom=torch.zeros(E), points=torch.zeros(E, 1, 3),
                          num_real=(edges >= 0).sum(1))

    g1 = graph(all_edges([2, 1, 2]), [2, 1, 2])
    g2 = graph(all_edges([1, 2]), [1, 2])
    sup = EdgeSupport.from_hypergraphs([g1, g2])
    assert sup.num_views == 3 and sup.num_frames == 2 and sup.num_edges == g1.num_edges + g2.num_edges
    assert sup.num_nodes.tolist() == [[2, 1, 2], [1, 2, 0]]
    scores = torch.linspace(-1, 1, sup.num_edges, dtype=torch.float64)
    out = run_sinkhorn(build_plan(sup), scores, 4)
    alone = sparse_sinkhorn(scores[g1.num_edges:], g2.edges, [1, 2], 4)
    torch.testing.assert_close(out[g1.num_edges:], alone, atol=1e-12, rtol=0)


def test_sparse_sinkhorn_defaults_are_the_configs():
    """Unset capacity / dustbin settings take SinkhornConfig's (the release's) values, given ones replace them."""
    edges = torch.tensor([[0, 0], [1, 0], [0, -1], [-1, 1], [1, 1]])
    scores = torch.tensor([0.3, -0.2, 0.1, 0.5, 0.0], dtype=torch.float64)
    ref = SinkhornConfig()
    explicit = sparse_sinkhorn(scores, edges, [2, 2], 6, capacity=ref.capacity, dustbin_prior=ref.dustbin_prior,
                               dustbin_eps_mass=ref.dustbin_eps_mass)
    torch.testing.assert_close(sparse_sinkhorn(scores, edges, [2, 2], 6), explicit, rtol=0, atol=0)
    assert not torch.allclose(sparse_sinkhorn(scores, edges, [2, 2], 6, dustbin_prior=0.0), explicit)


def test_with_sweeps_follows_the_release_rule():
    cfg = SinkhornConfig(marginals="unit").with_sweeps(9)
    assert (cfg.num_iters, cfg.num_iters_step, cfg.marginals) == (9, 4, "unit")
    assert SinkhornConfig().with_sweeps(1).num_iters_step == 1
