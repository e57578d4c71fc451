"""Host (numpy) log-domain Sinkhorn sweep: equal to the torch sweep, never NaN/Inf, used only without autograd."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from sinkhorn_problems import batched_problem, problem_plan, support_problems

import dispose.assignment.sinkhorn as skh
from dispose.assignment.sinkhorn import LOG_ZERO, EdgeSupport, SinkhornConfig, build_plan, run_sinkhorn
from dispose.assignment.sinkhorn_host import build_segment_tables, empty_shift
from dispose.errors import DisposeInputError

HYP = settings(max_examples=60, deadline=None)


def torch_sweep(plan, scores, iters, dtype=torch.float64):
    """The reference: run_sinkhorn's torch log-domain path (forced by a score that requires grad)."""
    return run_sinkhorn(plan, scores.clone().requires_grad_(True), iters, dtype=dtype).detach()


def assert_same(out, ref, atol):
    assert torch.equal(out == -math.inf, ref == -math.inf) and torch.equal(out == LOG_ZERO, ref == LOG_ZERO)
    finite = torch.isfinite(ref)
    assert torch.isfinite(out[finite]).all()
    torch.testing.assert_close(out[finite], ref[finite], atol=atol, rtol=0)


@pytest.mark.parametrize("marg", ["capacity", "unit"])
@pytest.mark.parametrize("sizes", [[(4, 3, 5)], [(10, 10, 10, 10, 10)], [(3, 0, 2), (1, 0, 0), (6, 6, 6, 6, 6, 6)],
                                   [(2, 5), (7, 7, 7, 7)]])
def test_host_sweep_equals_torch_sweep(sizes, marg):
    plan, scores = batched_problem(len(sizes), sizes, marg)
    scores[::7] = -math.inf  # excluded edges
    for iters in (0, 1, 4):
        assert_same(run_sinkhorn(plan, scores, iters), torch_sweep(plan, scores, iters), atol=1e-12)


def test_float32_host_sweep_matches_and_keeps_dtype():
    plan, scores = batched_problem(5, [(5, 5, 5, 5, 5)])
    out = run_sinkhorn(plan, scores.float(), 4, dtype=torch.float32)
    assert out.dtype == torch.float32
    assert_same(out, torch_sweep(plan, scores.float(), 4, torch.float32), atol=1e-4)


def test_dispatch_host_without_autograd_torch_with_it(monkeypatch):
    plan, scores = batched_problem(3, [(4, 4, 4)])
    calls = []
    real = skh.log_domain_sweeps
    monkeypatch.setattr(skh, "log_domain_sweeps", lambda *a: calls.append(1) or real(*a))
    run_sinkhorn(plan, scores, 2)
    with torch.no_grad():
        run_sinkhorn(plan, scores.clone().requires_grad_(True), 2)
    assert calls == []  # both ran on the host
    out = run_sinkhorn(plan, scores.clone().requires_grad_(True), 2)
    assert calls == [1] and out.requires_grad  # training: torch, differentiable
    run_sinkhorn(plan, scores, 2, kernel="torch")  # "torch" = torch only (exp domain, log fallback)
    assert plan.host is not None


def test_segment_tables_group_the_enforced_edges_of_every_view():
    plan, _ = batched_problem(4, [(3, 2, 4), (5, 5, 0)], marg="unit")  # unit: dustbin groups unenforced
    groups = torch.stack(plan.groups).numpy()
    tab = plan.host
    for v in range(groups.shape[0]):
        enforced = plan.mask[v].numpy()[groups[v]] > 0
        assert 0 < enforced.sum() < enforced.size
        assert np.array_equal(np.sort(tab.order[v]), np.flatnonzero(enforced))
        sorted_g = groups[v][tab.order[v]]
        assert (np.diff(sorted_g) >= 0).all()
        ids = np.unique(groups[v][enforced])
        assert np.array_equal(sorted_g[tab.starts[v]], ids)
        assert np.array_equal(tab.segment[v], np.searchsorted(ids, sorted_g))
        np.testing.assert_array_equal(tab.target[v], plan.target[v].numpy()[ids])
    empty = build_segment_tables(np.zeros((3, 0), dtype=np.int64), np.zeros((3, 4)), np.ones((3, 4)))
    assert all(o.size == 0 and s.size == 0 for o, s in zip(empty.order, empty.starts))


def test_empty_support():
    empty = build_plan(EdgeSupport.create(torch.zeros((0, 2), dtype=torch.long), [1, 1]),
                       SinkhornConfig(fallback_edge=False))
    assert run_sinkhorn(empty, torch.zeros(0, dtype=torch.float64), 4).shape == (0,)


@HYP
@given(support_problems())
def test_host_sweep_never_nan_or_inf_and_equals_torch(problem):
    edges, num_nodes, scores, marg, iters, fallback = problem
    plan = problem_plan(problem)
    out = run_sinkhorn(plan, scores, iters)
    assert not torch.isnan(out).any() and not (out == math.inf).any()
    live_excluded = (scores == -math.inf) & ~plan.dead[: scores.numel()]  # dead edges give LOG_ZERO
    assert torch.equal(out == -math.inf, live_excluded)  # only excluded edges are -inf
    ref = torch_sweep(plan, scores, iters)
    finite = torch.isfinite(ref)
    # scores near the +-1e6 clamp lose absolute precision in both sweeps alike
    torch.testing.assert_close(out[finite], ref[finite], atol=1e-9, rtol=1e-12)


@HYP
@given(support_problems(spread=30.0, special=(1e4, -1e4, 700.0, -745.0, 0.0, -math.inf)))
def test_float32_host_sweep_never_nan_or_inf_and_equals_torch(problem):
    """float32 scores (the sampler may use them) with excluded edges and groups of -inf edges only."""
    edges, num_nodes, scores, marg, iters, fallback = problem
    plan = problem_plan(problem)
    s32 = scores.float()
    out = run_sinkhorn(plan, s32, iters, dtype=torch.float32)
    assert out.dtype == torch.float32 and not torch.isnan(out).any() and not (out == math.inf).any()
    ref = torch_sweep(plan, s32, iters, torch.float32)
    assert torch.equal(out == -math.inf, ref == -math.inf)
    finite = torch.isfinite(ref)
    torch.testing.assert_close(out[finite], ref[finite], atol=2e-3, rtol=1e-5)


def test_empty_shift_is_finite_in_every_dtype():
    for dtype in (np.float32, np.float64):
        shift = dtype(empty_shift(dtype))
        assert np.isfinite(shift) and shift < -1e37 and np.isneginf(dtype(-np.inf) - shift)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_low_precision_compute_dtype_is_refused_clearly(dtype):
    plan, scores = batched_problem(3, [(3, 2, 4)])
    with pytest.raises(DisposeInputError, match="float32 or float64"):
        run_sinkhorn(plan, scores, 4, dtype=dtype)
    assert run_sinkhorn(plan, scores.to(dtype), 4).dtype == torch.float64  # low-precision *scores* are fine
