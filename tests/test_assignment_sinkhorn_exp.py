"""Exp-domain Sinkhorn kernel: equal to the log-domain sweep (values and gradients), used where it should be."""
from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings

from dispose.assignment.sinkhorn import (
    LOG_ZERO,
    EdgeSupport,
    SinkhornConfig,
    build_plan,
    run_sinkhorn,
)
from dispose.assignment.sinkhorn_exp import exp_domain_projection
from sinkhorn_problems import batched_problem, problem_plan, support_problems

HYP = settings(max_examples=40, deadline=None)


def value_and_grad(plan, scores, iters, kernel, dtype=torch.float64):
    """Output and the vector-Jacobian product with w = linspace(-1, 1) (also on -inf and dead outputs)."""
    s = scores.clone().requires_grad_(True)
    out = run_sinkhorn(plan, s, iters, dtype=dtype, kernel=kernel)
    w = torch.linspace(-1, 1, out.numel(), dtype=out.dtype)
    grad, = torch.autograd.grad(out, s, w) if out.numel() else (torch.zeros_like(s),)
    return out.detach(), grad


CASES = [(0, [(4, 3, 5)]), (1, [(10, 10, 10, 10, 10)]), (2, [(3, 0, 2), (1, 0, 0), (6, 6, 6, 6, 6, 6)]),
         (3, [(2, 5), (7, 7, 7, 7)])]


@pytest.mark.parametrize("marg", ["capacity", "unit"])
@pytest.mark.parametrize("kernel", ["auto", "torch"])
@pytest.mark.parametrize("seed,sizes", CASES)
def test_exp_kernel_equals_log_domain(seed, sizes, kernel, marg):
    plan, scores = batched_problem(seed, sizes, marg)
    scores[::7] = -math.inf  # excluded edges
    for iters in (1, 4):
        assert exp_domain_projection(plan.exp, scores, iters, torch.float64, kernel == "auto") is not None
        out, grad = value_and_grad(plan, scores, iters, kernel)
        ref, ref_grad = value_and_grad(plan, scores, iters, "log")
        assert torch.equal(out == -math.inf, ref == -math.inf) and torch.equal(out == LOG_ZERO, ref == LOG_ZERO)
        finite = torch.isfinite(ref)
        torch.testing.assert_close(out[finite], ref[finite], atol=1e-10, rtol=0)
        torch.testing.assert_close(grad, ref_grad, atol=1e-10, rtol=1e-10)


def test_float32_uses_torch_kernel_and_matches():
    plan, scores = batched_problem(5, [(5, 5, 5, 5, 5)])
    out = run_sinkhorn(plan, scores.float(), 4, dtype=torch.float32, kernel="auto")
    ref = run_sinkhorn(plan, scores.float(), 4, dtype=torch.float32, kernel="log")
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, ref, atol=2e-4, rtol=0)
    s = scores.float().requires_grad_(True)
    run_sinkhorn(plan, s, 4, kernel="auto").sum().backward()  # float32 scores, float64 numpy kernel: grad in float32
    assert s.grad.dtype == torch.float32 and torch.isfinite(s.grad).all()


@pytest.mark.parametrize("spread", [400.0, 5000.0])
def test_unprovable_scores_fall_back_to_log_domain(spread):
    """Masses that could leave the normal range are not trusted: the log domain answers."""
    plan, scores = batched_problem(7, [(6, 6, 6, 6, 6)], spread=spread)
    assert exp_domain_projection(plan.exp, scores, 4, torch.float64) is None
    assert torch.equal(run_sinkhorn(plan, scores, 4, kernel="auto"), run_sinkhorn(plan, scores, 4, kernel="log"))


def test_bad_scores_are_rejected_by_both_paths():
    plan, scores = batched_problem(8, [(3, 3)])
    for bad in (math.nan, math.inf):
        s = scores.clone()
        s[1] = bad
        assert exp_domain_projection(plan.exp, s, 2, torch.float64) is None
        with pytest.raises(Exception, match="NaN"):
            run_sinkhorn(plan, s, 2, kernel="auto")
    with pytest.raises(Exception, match="kernel"):
        run_sinkhorn(plan, scores, 2, kernel="fast")


def test_zero_iterations_and_empty_support():
    plan, scores = batched_problem(9, [(3, 3, 3)])
    torch.testing.assert_close(run_sinkhorn(plan, scores, 0, kernel="auto"), run_sinkhorn(plan, scores, 0, kernel="log"))
    empty = build_plan(EdgeSupport.create(torch.zeros((0, 2), dtype=torch.long), [1, 1]),
                       SinkhornConfig(fallback_edge=False))
    assert run_sinkhorn(empty, torch.zeros(0, dtype=torch.float64), 4, kernel="auto").shape == (0,)


@HYP
@given(support_problems(max_views=5, max_nodes=5, max_edges=20, spread=40.0,
                        special=(-math.inf, -745.0, 700.0), min_iters=1))
def test_auto_equals_log_domain_property(problem):
    edges, num_nodes, scores, marg, iters, fallback = problem
    plan = problem_plan(problem)
    for kernel in ("auto", "torch"):
        out, grad = value_and_grad(plan, scores, iters, kernel)
        ref, ref_grad = value_and_grad(plan, scores, iters, "log")
        assert torch.equal(torch.isfinite(out), torch.isfinite(ref))
        finite = torch.isfinite(ref)
        torch.testing.assert_close(out[finite], ref[finite], atol=1e-10, rtol=0)
        assert torch.isfinite(grad).all()
        torch.testing.assert_close(grad, ref_grad, atol=1e-9, rtol=1e-9)
