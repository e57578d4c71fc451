"""Input guards of Stage I's Sinkhorn, diffusion, cues and decoding (numerics audit findings 1-10, 12).

Every bad input gets a DisposeInputError naming the argument or field; valid inputs keep their values.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.assignment import diffusion as D
from dispose.assignment.config import Stage1Config
from dispose.assignment.cues import CueConfig, edge_cues, geometric_cue
from dispose.assignment.decode import (DecodeConfig, greedy_round, merge_complementary, root_confidence,
                                       triangulate_roots)
from dispose.assignment.sinkhorn import (DUSTBIN_PRIOR_LIMIT, EdgeSupport, SinkhornConfig, build_plan, run_sinkhorn,
                                         sparse_sinkhorn)
from dispose.assignment.sinkhorn_dense import dense_index, dense_sinkhorn, sparse_to_dense
from dispose.errors import DisposeInputError

HYP = settings(max_examples=40, deadline=None)
EDGES = torch.tensor([[0, 0], [0, -1], [-1, 0], [1, 1]])  # the audit's 2-view support, 2 nodes per view


def refused(field: str, fn, *args, **kwargs) -> DisposeInputError:
    """Run ``fn`` and check that it raises a DisposeInputError naming ``field``."""
    with pytest.raises(DisposeInputError) as info:
        fn(*args, **kwargs)
    assert info.value.field == field, str(info.value)
    return info.value


# ----------------------------------------------------------------------------- 1: dustbin_prior is bounded
@pytest.mark.parametrize("prior, dtype", [(3e38, torch.float32), (1e308, torch.float64), (-1e300, torch.float32),
                                          (1e16, torch.float64), (-1e16, torch.float64),
                                          (DUSTBIN_PRIOR_LIMIT * 1.001, torch.float64)])
def test_huge_dustbin_prior_is_refused(prior, dtype):
    refused("dustbin_prior", SinkhornConfig, dustbin_prior=prior)
    refused("dustbin_prior", sparse_sinkhorn, torch.zeros(4, dtype=dtype), EDGES, [2, 2], 4, dustbin_prior=prior,
            dtype=dtype)


@HYP
@given(st.floats(-DUSTBIN_PRIOR_LIMIT, DUSTBIN_PRIOR_LIMIT), st.sampled_from(["capacity", "unit"]))
def test_bounded_dustbin_prior_is_finite_and_kernels_agree(prior, marginals):
    """Within the bound the numpy sweep, the torch sweep and the dense reference agree (float64) and
    float32 stays NaN- and inf-free."""
    cfg = SinkhornConfig(dustbin_prior=prior, marginals=marginals)
    host = sparse_sinkhorn(torch.zeros(4, dtype=torch.float64), EDGES, [2, 2], 4, dustbin_prior=prior,
                           marginals=marginals)
    scores = torch.zeros(4, dtype=torch.float64, requires_grad=True)
    torch_sweep = sparse_sinkhorn(scores, EDGES, [2, 2], 4, dustbin_prior=prior, marginals=marginals).detach()
    dense = dense_sinkhorn(sparse_to_dense(torch.zeros(4, dtype=torch.float64), EDGES, [2, 2]), 4, cfg)
    dense = dense[dense_index(EDGES, [2, 2])]
    torch.testing.assert_close(host.exp(), torch_sweep.exp(), atol=1e-9, rtol=0)
    torch.testing.assert_close(host.exp(), dense.exp(), atol=1e-9, rtol=0)
    f32 = sparse_sinkhorn(torch.zeros(4), EDGES, [2, 2], 4, dustbin_prior=prior, marginals=marginals,
                          dtype=torch.float32)
    assert not torch.isnan(f32).any() and not (f32 == math.inf).any()
    assert torch.equal(f32 == -math.inf, host == -math.inf)  # no dustbin edge turned into an excluded one


# ----------------------------------------------------------------------------- 2: ddim_update at ab = 1
def _old_ddim_update(u, u_hat, ab_t_raw, ab_next, eta, floor):
    """The update before the guard (reference for inputs where it was finite)."""
    ab_t = ab_t_raw.clamp(min=floor)
    eps_hat = (u - ab_t.sqrt() * u_hat) / (1 - ab_t).clamp(min=floor).sqrt()
    sigma = eta * ((1 - ab_next) / (1 - ab_t) * (1 - ab_t / ab_next)).clamp(min=0).sqrt()
    return ab_next.sqrt() * u_hat + (1 - ab_next - sigma ** 2).clamp(min=0).sqrt() * eps_hat, sigma


@pytest.mark.parametrize("eta", [0.0, 0.5, 1.0])
def test_ddim_update_without_noise_left_is_finite(eta):
    u = torch.tensor([1.0, -3.0], dtype=torch.float64)
    u_hat = torch.tensor([0.5, 2.0], dtype=torch.float64)
    one = torch.tensor(1.0, dtype=torch.float64)
    mean, sigma = D.ddim_update(u, u_hat, one, one, eta, 1e-8)
    assert sigma == 0
    assert torch.equal(mean, u_hat)  # ab_next = 1: the mean is the prediction itself


@HYP
@given(st.floats(0.0, 1.0), st.floats(1e-4, 1.0), st.sampled_from([0.0, 0.3, 1.0]),
       st.lists(st.floats(-30, 30), min_size=3, max_size=3), st.lists(st.floats(-30, 30), min_size=3, max_size=3))
def test_ddim_update_is_finite_and_unchanged_where_it_was(ab_t, ab_next, eta, u, u_hat):
    u, u_hat = torch.tensor(u, dtype=torch.float64), torch.tensor(u_hat, dtype=torch.float64)
    a, b = torch.tensor(ab_t, dtype=torch.float64), torch.tensor(ab_next, dtype=torch.float64)
    mean, sigma = D.ddim_update(u, u_hat, a, b, eta, 1e-8)
    assert torch.isfinite(mean).all() and torch.isfinite(sigma)
    if eta == 0:
        assert sigma == 0
    if ab_t <= 1 - 1e-8:  # the sampler's case (alpha_bar(t) < 1 for t >= 1): bit-identical to the old update
        old_mean, old_sigma = _old_ddim_update(u, u_hat, a, b, eta, 1e-8)
        assert torch.equal(mean, old_mean) and torch.equal(sigma, old_sigma)


# ----------------------------------------------------------------------------- 3: the time t
def _two_frames():
    edges = torch.tensor([[0, 0], [0, -1], [0, 0], [-1, 0]])
    return EdgeSupport.create(edges, torch.tensor([[1, 1], [1, 1]]), torch.tensor([0, 0, 1, 1]))


@pytest.mark.parametrize("t", [-1, -1000, 1000, 2.7, True, torch.tensor([-1, 3]), torch.tensor([0.9, 3.0]),
                               torch.tensor([3, 1000]), torch.tensor([[3, 4]]), torch.tensor([3, 4, 5]),
                               torch.tensor([3]), torch.tensor(-1), torch.tensor([True, False])])
def test_bad_time_is_refused(t):
    sup = _two_frames()
    u0, noise = torch.zeros(4, dtype=torch.float64), torch.ones(4, dtype=torch.float64)
    refused("t", D.corrupt, u0, t, sup, noise=noise)
    if not (isinstance(t, torch.Tensor) and t.shape == (3,)):  # q_sample alone cannot tell 3 times for 2 frames
        refused("t", D.q_sample, u0, t, noise, sup.edge_batch)
    refused("t", D.q_sample, u0, t, noise, sup.edge_batch, num_frames=2)


def test_valid_times_keep_their_values():
    sup = _two_frames()
    u0 = torch.tensor([1.0, -2.0, 3.0, 0.5], dtype=torch.float64)
    noise = torch.tensor([0.1, 0.2, -0.3, 0.4], dtype=torch.float64)
    ab = D.cosine_alpha_bar(1000)
    for t in (0, 999, np.int64(17), torch.tensor(17), torch.tensor([0, 999]), torch.tensor([5, 6], dtype=torch.int32)):
        tt = torch.as_tensor(t).long().expand(2)
        a = ab[tt][sup.edge_batch]
        ref = a.sqrt() * u0 + (1 - a).sqrt() * noise
        assert torch.equal(D.q_sample(u0, t, noise, sup.edge_batch), ref)
        assert torch.equal(D.q_sample(u0, t, noise, sup.edge_batch, num_frames=2), ref)


@pytest.mark.parametrize("value", [-1, -5, 1000, 1.0, 2.5])
def test_min_train_t_is_validated(value):
    refused("min_train_t", D.DiffusionConfig, min_train_t=value)


@HYP
@given(st.integers(0, 999), st.integers(1, 6), st.integers(0, 2 ** 31))
def test_train_timesteps_lie_in_range(min_t, frames, seed):
    cfg = D.DiffusionConfig(min_train_t=min_t)
    t = D.sample_train_timesteps(frames, cfg, torch.Generator().manual_seed(seed))
    assert t.shape == (frames,) and int(t.min()) >= min_t and int(t.max()) <= 999


# ----------------------------------------------------------------------------- 4: shapes do not broadcast
@pytest.mark.parametrize("mode", ["release", "paper"])
@pytest.mark.parametrize("which", ["x0", "u0"])
@pytest.mark.parametrize("shape", ["column", "one"])
def test_loss_targets_must_match_the_prediction(mode, which, shape):
    sup = EdgeSupport.create(EDGES, [2, 2])
    proj = D.step_projection(sup)
    gt = D.encode_gt_assignment(torch.tensor([True, False, False, True]), sup)
    target = {"x0": gt.x0, "u0": gt.u0}
    target[which] = target[which][:, None] if shape == "column" else target[which][:1]
    cfg = D.DiffusionConfig(loss_mode=mode)
    refused(which, D.diffusion_loss, torch.zeros(4), target["x0"], target["u0"], proj, cfg)
    refused("pred_u0_raw", D.diffusion_loss, torch.zeros(4, 1), gt.x0, gt.u0, proj, cfg)
    ok, _ = D.diffusion_loss(torch.zeros(4), gt.x0, gt.u0, proj, cfg)
    assert torch.isfinite(ok)


def test_audit_loss_value_is_kept():
    sup = EdgeSupport.create(EDGES, [2, 2])
    gt = D.encode_gt_assignment(torch.tensor([True, False, False, True]), sup)
    proj = D.step_projection(sup)
    loss, _ = D.diffusion_loss(torch.zeros(4), gt.x0, gt.u0, proj)
    log_x = proj(torch.zeros(4))
    ref = 0.5 * ((log_x.exp() - gt.x0) ** 2).mean() + 0.25 * ((D.embed(log_x) - gt.u0) ** 2).mean()
    assert loss.item() == pytest.approx(ref.item(), rel=1e-6)
    assert loss.item() == pytest.approx(6.31, abs=0.01)  # the audit's value; (E, 1) targets gave 22.07


@pytest.mark.parametrize("noise", [torch.ones(4, 1), torch.ones(1), torch.ones(5)])
def test_q_sample_noise_shape(noise):
    sup = EdgeSupport.create(EDGES, [2, 2])
    refused("noise", D.q_sample, torch.zeros(4), 5, noise.double(), sup.edge_batch)
    refused("noise", D.corrupt, torch.zeros(4, dtype=torch.float64), 5, sup, noise=noise.double())


@pytest.mark.parametrize("u0", [torch.zeros(3), torch.zeros(4, 1), torch.zeros(1)])
def test_u0_shape(u0):
    sup = EdgeSupport.create(EDGES, [2, 2])
    refused("u0", D.corrupt, u0.double(), 5, sup, generator=torch.Generator().manual_seed(0))
    refused("u0", D.q_sample, u0.double(), 5, torch.ones(4, dtype=torch.float64), sup.edge_batch)


# ----------------------------------------------------------------------------- 5: DiffusionConfig fields
@pytest.mark.parametrize("field, value", [
    ("alpha_bar_min", math.nan), ("alpha_bar_min", 2.0), ("alpha_bar_min", 1.0), ("alpha_bar_min", -1.0),
    ("schedule_s", math.nan), ("schedule_s", -1.0), ("schedule_s", -0.5), ("schedule_s", math.inf),
    ("clip", math.nan), ("clip", -1.0), ("clip", 0.0), ("clip", math.inf),
    ("log_eps", math.nan), ("log_eps", 0.0), ("log_eps", -1.0), ("log_eps", 1.0),
    ("alpha_bar_floor", math.nan), ("alpha_bar_floor", 0.0), ("alpha_bar_floor", 2.0),
    ("sampling_steps", 2.5), ("sampling_steps", 0), ("sampling_steps", 10.0), ("num_train_steps", 1000.5),
    ("num_train_steps", 1000.0), ("num_train_steps", 1), ("eta", math.nan), ("eta", 2.0),
    ("gt_logit_scale", math.nan), ("gt_logit_scale", math.inf), ("gt_logit_scale", 0.0), ("gt_logit_scale", -5.0),
    ("x_loss_weight", math.nan), ("x_loss_weight", -0.5), ("u_loss_weight", math.inf), ("min_train_t", True)])
def test_diffusion_config_fields_are_validated(field, value):
    refused(field, D.DiffusionConfig, **{field: value})


def test_presets_and_integral_numpy_values_are_accepted():
    D.DiffusionConfig.paper()
    D.DiffusionConfig(num_train_steps=np.int64(1000), sampling_steps=np.int32(10), clip=np.float32(30.0),
                      alpha_bar_min=0, schedule_s=0, min_train_t=0)
    for preset in (Stage1Config(), Stage1Config.cpu(), Stage1Config.fast(), Stage1Config.split(),
                   Stage1Config.release(), Stage1Config.paper()):
        assert preset.diffusion.num_train_steps == 1000


@pytest.mark.parametrize("T", [1, 0, -3, 2.0])
def test_schedule_needs_two_integer_steps(T):
    refused("T", D.cosine_alpha_bar, T)


@HYP
@given(st.integers(2, 2000), st.floats(0.0, 1.0), st.floats(0.0, 0.999))
def test_valid_schedules_are_finite_and_monotone(T, s, alpha_bar_min):
    ab = D.cosine_alpha_bar(T, s, alpha_bar_min)
    assert ab.shape == (T,) and torch.isfinite(ab).all() and ab[0] == 1
    assert bool((ab >= alpha_bar_min).all()) and bool((ab[1:] <= ab[:-1]).all())


# ----------------------------------------------------------------------------- 6: non-finite decode inputs
def _frame():
    edges = torch.tensor([[0, 0], [0, 1], [1, 0], [1, 1], [0, -1]])
    return edges, (edges >= 0).sum(1)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_greedy_round_refuses_non_finite_masses_and_cues(bad):
    edges, num_real = _frame()
    x = torch.tensor([0.05, 0.01, 0.01, 0.05, 0.0])
    x_bad, cue_bad = x.clone(), torch.ones(5)
    x_bad[1], cue_bad[2] = bad, bad
    refused("x0_hat", greedy_round, x_bad, torch.ones(5), edges, num_real)
    refused("cue", greedy_round, x, cue_bad, edges, num_real)
    assert greedy_round(x, torch.ones(5), edges, num_real).tolist() == [0, 3]


def test_merge_complementary_refuses_a_nan_score():
    edges = torch.tensor([[0, 0], [0, 1], [-1, 0], [1, 1], [0, -1]])
    refused("score", merge_complementary, torch.tensor([4, 2]), edges, torch.tensor([0.1, 0.1, math.nan, 0.1, 0.2]))
    refused("chosen", merge_complementary, torch.tensor([4, 7]), edges, torch.full((5,), 0.1))
    refused("chosen", merge_complementary, torch.tensor([4.0, 2.0]), edges, torch.full((5,), 0.1))
    sel, score = merge_complementary(torch.tensor([4, 2]), edges, torch.tensor([0.1, 0.1, 0.05, 0.1, 0.2]))
    assert sel.tolist() == [0] and score.tolist() == pytest.approx([0.25])  # (0, -) + (-, 0) = (0, 0)


def test_root_confidence_refuses_nan_scores_of_its_nodes():
    g = torch.tensor([[0, 2], [1, 3], [0, -1]])
    node_score = torch.tensor([0.9, 0.8, 0.7, math.nan])
    refused("node_score", root_confidence, torch.tensor([0.1, 0.1, 0.1]), torch.zeros(3, 3), node_score, g)
    refused("edge_score", root_confidence, torch.tensor([math.nan, 0.1, 0.1]), torch.zeros(3, 3), torch.ones(4), g)
    # a NaN score of a node that no edge uses does not matter
    conf = root_confidence(torch.tensor([0.1, 0.1]), torch.zeros(2, 3), node_score, g[[0, 2]])
    torch.testing.assert_close(conf, torch.tensor([(0.1 * 0.8) ** 0.5, (0.1 * 0.9) ** 0.5]))


def test_root_confidence_refuses_nan_roots_with_a_heatmap_sampler(ring_cameras):
    g = torch.tensor([[0, 1, -1, -1, -1]])
    roots = torch.full((1, 3), math.nan, dtype=torch.float64)
    refused("roots", root_confidence, torch.tensor([0.1], dtype=torch.float64), roots, torch.ones(2), g, ring_cameras,
            lambda uv: torch.ones(uv.shape[:-1]))


# ----------------------------------------------------------------------------- 7: decoding index checks
@pytest.mark.parametrize("edges", [torch.tensor([[-2, 0], [0, 0]]), torch.tensor([[0.0, 0.0], [1.0, 1.0]]),
                                   torch.tensor([[True, False], [False, True]]), torch.tensor([0, 1])])
def test_greedy_round_refuses_bad_edge_tables(edges):
    refused("edges", greedy_round, torch.full((2,), 0.05), torch.ones(2), edges, torch.tensor([2, 2]))


def test_greedy_round_refuses_num_real_that_disagrees():
    edges, num_real = _frame()
    refused("num_real", greedy_round, torch.full((5,), 0.05), torch.ones(5), edges, torch.full((5,), 2))
    refused("num_real", greedy_round, torch.full((5,), 0.05), torch.ones(5), edges, num_real.double())


@pytest.mark.parametrize("g", [torch.tensor([[0, -2]]), torch.tensor([[0, 7]]), torch.tensor([[0, 4]]),
                               torch.tensor([[0.0, 2.0]]), torch.tensor([0, 2])])
def test_root_confidence_checks_global_ids(g):
    refused("edges_global", root_confidence, torch.tensor([0.1]), torch.zeros(1, 3), torch.ones(4), g)


def test_triangulate_roots_refuses_out_of_range_ids(ring_cameras):
    node_uv = torch.full((5, 2), 400.0, dtype=torch.float64)
    for g in (torch.tensor([[0, -2, -1, -1, -1]]), torch.tensor([[0, 7, -1, -1, -1]]),
              torch.tensor([[0.0, 1.0, -1.0, -1.0, -1.0]])):
        refused("edges_global", triangulate_roots, ring_cameras, node_uv, torch.ones(5), g)


# ----------------------------------------------------------------------------- 8: bfloat16 scores, every kernel
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16, torch.float32])
@pytest.mark.parametrize("kernel", ["auto", "torch"])
def test_low_precision_scores_run_on_every_kernel(dtype, kernel):
    plan = build_plan(EdgeSupport.create(torch.tensor([[0, 0], [0, -1], [-1, 0]]), [1, 1]), SinkhornConfig())
    scores = torch.tensor([0.5, -1.0, 2.0], dtype=dtype)
    ref = run_sinkhorn(plan, scores, 4)
    out = run_sinkhorn(plan, scores, 4, kernel=kernel)
    assert out.dtype == ref.dtype == torch.float64
    torch.testing.assert_close(out, ref, atol=1e-12, rtol=0)
    grad_in = scores.clone().requires_grad_(True)
    run_sinkhorn(plan, grad_in, 4, kernel=kernel).exp().sum().backward()
    assert grad_in.grad.dtype == dtype and torch.isfinite(grad_in.grad.float()).all()


# ----------------------------------------------------------------------------- 9: geometric_cue stays in [0, 1]
@pytest.mark.parametrize("d", [[-1.0, 1.0], [math.nan, 1.0], [-math.inf], [-1e-300]])
def test_geometric_cue_refuses_nan_and_negative_errors(d):
    refused("d_geom", geometric_cue, torch.tensor(d, dtype=torch.float64), torch.full((len(d),), 2), 5)


@pytest.mark.parametrize("lam", [-1.0, 0.0, math.nan, math.inf])
def test_geometric_cue_refuses_bad_decay(lam):
    refused("lam", geometric_cue, torch.tensor([100.0]), torch.tensor([2]), 5, lam=lam)
    refused("lam", CueConfig, lam=lam)


@pytest.mark.parametrize("value", [-0.1, 1.5, math.nan])
def test_singleton_cue_is_a_probability(value):
    refused("singleton_cue", CueConfig, singleton_cue=value)


@HYP
@given(st.lists(st.one_of(st.floats(0, 1e12), st.just(math.inf)), min_size=1, max_size=8), st.integers(1, 12),
       st.floats(1e-6, 10.0), st.sampled_from([torch.float32, torch.float64]))
def test_geometric_cue_lies_in_unit_interval(d, V, lam, dtype):
    d_geom = torch.tensor(d, dtype=dtype)
    m_eff = torch.arange(len(d)) % (V + 1)
    z = geometric_cue(d_geom, m_eff, V, lam)
    assert z.dtype == dtype and bool(((z >= 0) & (z <= 1)).all())
    assert bool((z[d_geom == math.inf] == 0).all())
    cues = edge_cues(d_geom, m_eff, m_eff, V)
    assert bool(((cues >= 0) & (cues <= 1)).all())


# ----------------------------------------------------------------------------- 10: DecodeConfig
@pytest.mark.parametrize("field, value", [
    ("matcher_threshold", math.nan), ("matcher_threshold", -1e-3), ("matcher_threshold", math.inf),
    ("relative_threshold", math.nan), ("relative_threshold", -0.1), ("max_people", -1), ("max_people", 0),
    ("max_people", 2.5), ("min_real_views", 0), ("min_real_views", 2.0), ("max_people", True)])
def test_decode_config_is_validated(field, value):
    refused(field, DecodeConfig, **{field: value})


# ----------------------------------------------------------------------------- 12: float32 torch sweep precision
@pytest.mark.parametrize("score", [1e6, 1e5, 1e4, 1e3])
def test_float32_torch_sweep_keeps_unit_marginals(score):
    """The audit case: the last view's update is the first to touch scores near the +-1e6 clamp."""
    edges = torch.tensor([[-1, 0], [-1, 0], [0, -1]])
    s = torch.tensor([score, score, 0.0], requires_grad=True)  # autograd: the torch log-domain sweep
    out = sparse_sinkhorn(s, edges, [1, 1], 1, dtype=torch.float32, marginals="unit", dustbin_prior=0.0)
    assert out.detach()[:2].exp().sum().item() == pytest.approx(1.0, abs=1e-5)  # was 1.0057 at 1e6
    out.exp().sum().backward()
    assert torch.isfinite(s.grad).all()


@HYP
@given(st.integers(0, 2 ** 31), st.sampled_from(["capacity", "unit"]), st.integers(1, 4))
def test_float32_torch_sweep_matches_the_host_sweep(seed, marginals, iters):
    gen = torch.Generator().manual_seed(seed)
    edges = torch.tensor([[0, 0, -1], [0, 1, 1], [1, -1, 0], [-1, 1, 1], [1, 0, -1], [0, -1, -1]])
    scores = (torch.rand(6, generator=gen) * 2 - 1) * 30
    host = sparse_sinkhorn(scores, edges, [2, 2, 2], iters, dtype=torch.float32, marginals=marginals)
    tor = sparse_sinkhorn(scores.clone().requires_grad_(True), edges, [2, 2, 2], iters, dtype=torch.float32,
                          marginals=marginals).detach()
    torch.testing.assert_close(tor.exp(), host.exp(), atol=1e-6, rtol=0)
