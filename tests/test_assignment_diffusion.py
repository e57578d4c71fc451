"""Projected diffusion: schedule, time grid, GT encoding, forward noising, DDIM sampler, loss."""
from __future__ import annotations

import itertools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.assignment.decode import greedy_round
from dispose.assignment.diffusion import (DiffusionConfig, corrupt, cosine_alpha_bar, ddim_sample, diffusion_loss,
                                          embed, encode_gt_assignment, q_sample, sample_train_timesteps,
                                          step_projection, time_grid)
from dispose.assignment.sinkhorn import EdgeSupport, SinkhornConfig
from dispose.errors import DisposeInputError

HYP = settings(max_examples=15, deadline=None)


def scene(visible, seed=0):
    """Support of all tuples for persons ``visible`` (P, V) bool; nodes shuffled per view.

    Returns (support, positive_mask (E,), num_real (E,)).
    """
    gen = torch.Generator().manual_seed(seed)
    P, V = visible.shape
    node_of = torch.full((P, V), -1, dtype=torch.long)
    counts = []
    for v in range(V):
        people = torch.nonzero(visible[:, v]).flatten()
        perm = torch.randperm(people.numel(), generator=gen)
        node_of[people[perm], v] = torch.arange(people.numel())
        counts.append(people.numel())
    ranges = [list(range(n)) + [-1] for n in counts]
    rows = [r for r in itertools.product(*ranges) if sum(i >= 0 for i in r) >= 1]
    edges = torch.tensor(rows, dtype=torch.long)
    gt = {tuple(r) for r in node_of.tolist()}
    pos = torch.tensor([tuple(r) in gt for r in rows])
    return EdgeSupport.create(edges, counts), pos, (edges >= 0).sum(1)


VISIBLE = torch.tensor([[1, 1, 1, 1], [1, 1, 0, 1], [0, 1, 1, 1]], dtype=torch.bool)


def test_cosine_schedule():
    ab = cosine_alpha_bar(1000)
    assert ab.shape == (1000,) and ab[0] == 1.0 and ab[-1] == pytest.approx(1e-4)
    assert (ab[1:] <= ab[:-1]).all()
    f = lambda t: math.cos((t / 999 + 0.008) / 1.008 * math.pi / 2) ** 2
    assert ab[500].item() == pytest.approx(f(500) / f(0), rel=1e-12)
    assert ab.min() >= 1e-4


def test_time_grid_release():
    assert time_grid() == (999, 899, 799, 699, 599, 500, 400, 300, 200, 100, 0)
    assert time_grid(DiffusionConfig(sampling_steps=2000)) == tuple(range(999, -1, -1))
    assert time_grid(DiffusionConfig(sampling_steps=1)) == (999, 0)


def test_encode_gt_release_and_paper():
    support, pos, _ = scene(VISIBLE)
    x0, u0 = encode_gt_assignment(pos, support)
    torch.testing.assert_close(u0, x0.clamp(min=1e-12).log().clamp(-30, 30))
    assert x0[pos].min() > 10 * x0[~pos].max()
    assert (x0 <= 1).all() and (u0 >= math.log(1e-12)).all() and (u0 <= 30).all()
    x0p, u0p = encode_gt_assignment(pos, support, DiffusionConfig.paper())
    assert torch.equal(x0p, pos.double())
    torch.testing.assert_close(u0p, torch.where(pos, 0.0, math.log(1e-12)).double())
    with pytest.raises(DisposeInputError, match="positive_mask"):
        encode_gt_assignment(pos[:-1], support)


def test_q_sample_per_frame_times():
    u0 = torch.linspace(-5, 0, 6, dtype=torch.float64)
    noise = torch.ones(6, dtype=torch.float64)
    batch = torch.tensor([0, 0, 0, 1, 1, 1])
    out = q_sample(u0, torch.tensor([0, 999]), noise, batch)
    torch.testing.assert_close(out[:3], u0[:3])  # alpha_bar(0) = 1
    torch.testing.assert_close(out[3:], 1e-2 * u0[3:] + math.sqrt(1 - 1e-4) * noise[3:])
    torch.testing.assert_close(q_sample(u0, 0, noise, batch), u0)
    t = sample_train_timesteps(1000, generator=torch.Generator().manual_seed(0))
    assert t.min() >= 1 and t.max() <= 999


def test_corrupt_is_a_projected_mass():
    support, pos, _ = scene(VISIBLE)
    _, u0 = encode_gt_assignment(pos, support)
    x_t = corrupt(u0, torch.tensor([500]), support, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(x_t).all() and (x_t >= 0).all() and (x_t <= 1).all()
    assert x_t.sum() < 1.01  # capacity mode: every view holds (N + eps) / N in total


def oracle(u0, calls=None):
    def f(x_t, t):
        assert x_t.dtype == torch.float32 and x_t.shape == u0.shape
        if calls is not None:
            calls.append(t)
        return u0.float()
    return f


@pytest.mark.parametrize("cfg", [DiffusionConfig(), DiffusionConfig(self_correction=False),
                                 DiffusionConfig.paper(eta=0.5)])
def test_oracle_denoiser_recovers_gt(cfg):
    support, pos, num_real = scene(VISIBLE)
    skh = SinkhornConfig.paper() if cfg.gt_target == "paper" else SinkhornConfig()
    x0, u0 = encode_gt_assignment(pos, support, cfg, skh)
    calls = []
    res = ddim_sample(oracle(u0, calls), support, cfg, torch.Generator().manual_seed(1), sinkhorn_cfg=skh)
    assert calls == list(time_grid(cfg)[:-1]) and len(calls) == cfg.sampling_steps
    assert torch.isfinite(res.x0).all() and torch.isfinite(res.u0).all()
    chosen = greedy_round(res.x0, torch.ones_like(res.x0), support.edges, num_real)
    assert set(chosen.tolist()) == set(torch.nonzero(pos).flatten().tolist())
    assert res.x0[pos].min() > 5 * res.x0[~pos].max()
    if cfg.gt_target == "release":  # not exact: every projection adds the dustbin prior again (release)
        torch.testing.assert_close(res.x0[pos], x0[pos], atol=0.02, rtol=0)


def test_cue_denoiser_recovers_gt():
    support, pos, num_real = scene(VISIBLE, seed=4)
    gen = torch.Generator().manual_seed(0)
    cue = torch.where(pos, 0.9, 0.2) + 0.05 * torch.rand(pos.shape, generator=gen)
    res = ddim_sample(lambda x, t: 10 * (cue - 0.5), support)
    chosen = greedy_round(res.x0, cue, support.edges, num_real)
    assert set(chosen.tolist()) == set(torch.nonzero(pos).flatten().tolist())


def test_deterministic_and_reproducible():
    support, pos, _ = scene(VISIBLE)
    f = lambda x, t: torch.log(x.double() + 1e-3) * 0.5 + t / 1000  # depends on the state and on t
    a = ddim_sample(f, support, return_trajectory=True)
    b = ddim_sample(f, support, generator=torch.Generator().manual_seed(5))  # generator unused
    assert torch.equal(a.x0, b.x0) and torch.equal(a.u0, b.u0)
    assert len(a.trajectory) == 11 and b.trajectory is None
    cfg = DiffusionConfig.paper(eta=1.0)
    c = ddim_sample(f, support, cfg, generator=torch.Generator().manual_seed(7))
    d = ddim_sample(f, support, cfg, generator=torch.Generator().manual_seed(7))
    e = ddim_sample(f, support, cfg, generator=torch.Generator().manual_seed(8))
    assert torch.equal(c.x0, d.x0) and not torch.equal(c.x0, e.x0)


def test_batched_sampling_equals_per_frame():
    s1, p1, _ = scene(VISIBLE, seed=1)
    s2, p2, _ = scene(VISIBLE[:2, :3], seed=2)
    _, u1 = encode_gt_assignment(p1, s1)
    _, u2 = encode_gt_assignment(p2, s2)
    edges2 = torch.nn.functional.pad(s2.edges, (0, 1), value=-1)
    both = EdgeSupport.create(torch.cat([s1.edges, edges2]),
                              torch.cat([s1.num_nodes, torch.nn.functional.pad(s2.num_nodes, (0, 1))]),
                              torch.cat([torch.zeros(s1.num_edges, dtype=torch.long),
                                         torch.ones(s2.num_edges, dtype=torch.long)]))
    u = torch.cat([u1, u2])
    f = lambda uu: (lambda x, t: 0.7 * uu.float() + torch.sqrt(x))
    res = ddim_sample(f(u), both)
    torch.testing.assert_close(res.x0[: s1.num_edges], ddim_sample(f(u1), s1).x0, atol=1e-6, rtol=0)
    torch.testing.assert_close(res.x0[s1.num_edges:], ddim_sample(f(u2), s2).x0, atol=1e-6, rtol=0)


@HYP
@given(st.lists(st.sampled_from([0.0, 1e30, -1e30, math.inf, -math.inf, 3.0, -40.0, 1e-300]), min_size=1,
                max_size=8), st.booleans(), st.booleans())
def test_never_nan_with_wild_denoiser(values, stochastic, self_correction):
    support, pos, _ = scene(VISIBLE[:, :3])
    table = torch.tensor(values, dtype=torch.float64)
    idx = torch.arange(support.num_edges) % table.numel()
    f = lambda x, t: table[(idx + t) % table.numel()].float()
    cfg = DiffusionConfig.paper(eta=1.0) if stochastic else DiffusionConfig()
    cfg = DiffusionConfig(**{**cfg.__dict__, "self_correction": self_correction})
    res = ddim_sample(f, support, cfg, generator=torch.Generator().manual_seed(0), return_trajectory=True)
    assert torch.isfinite(res.x0).all() and torch.isfinite(res.u0).all()
    assert all(torch.isfinite(x).all() for x in res.trajectory)
    x0, u0 = encode_gt_assignment(pos, support)
    pred = table[idx].float().clone().requires_grad_(True)
    loss, parts = diffusion_loss(pred, x0, u0, step_projection(support), cfg)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()
    assert set(parts) == {"x_loss", "u_loss"}


def test_nan_denoiser_is_rejected():
    support, _, _ = scene(VISIBLE[:, :3])
    with pytest.raises(DisposeInputError, match="NaN"):
        ddim_sample(lambda x, t: torch.full_like(x, math.nan), support)
    with pytest.raises(DisposeInputError, match="denoiser"):
        ddim_sample(lambda x, t: x[:-1], support)


def test_loss_release_and_paper():
    support, pos, _ = scene(VISIBLE)
    x0, u0 = encode_gt_assignment(pos, support)
    proj = step_projection(support)
    good, parts = diffusion_loss(u0.float(), x0, u0, proj)
    bad, _ = diffusion_loss(torch.zeros_like(u0).float(), x0, u0, proj)
    assert good.dtype == torch.float32 and 0 <= good < 0.15 * bad  # re-projection adds the prior again
    torch.testing.assert_close(good.double(), parts["x_loss"] + parts["u_loss"], atol=1e-6, rtol=0)
    log_x = proj(torch.zeros_like(u0))
    want = 0.5 * torch.mean((log_x.exp() - x0) ** 2) + 0.25 * torch.mean((embed(log_x) - u0) ** 2)
    torch.testing.assert_close(bad.double(), want, atol=1e-6, rtol=1e-6)
    paper = DiffusionConfig.paper()
    zero, _ = diffusion_loss(u0, x0, u0, proj, paper)
    assert zero == 0
    one, parts = diffusion_loss(u0 + 1, x0, u0, proj, paper)
    assert one.item() == pytest.approx(1.0) and parts["x_loss"] == 0
    empty = EdgeSupport.create(torch.zeros((0, 2), dtype=torch.long), [1, 1])
    loss, _ = diffusion_loss(torch.zeros(0), torch.zeros(0), torch.zeros(0), step_projection(empty))
    assert loss == 0


def test_config_validation():
    with pytest.raises(DisposeInputError, match="start"):
        DiffusionConfig(start="uniform")
    with pytest.raises(DisposeInputError):
        DiffusionConfig(sampling_steps=0)


def test_sampling_records_no_gradient():
    """As the release: the denoiser is called without autograd (a misplaced decorator once enabled it)."""
    support, _, _ = scene(VISIBLE)
    weight = torch.nn.Parameter(torch.ones(()))
    enabled = []

    def f(x, t):
        enabled.append(torch.is_grad_enabled())
        return weight * torch.log(x.double() + 1e-3)
    out = ddim_sample(f, support)
    assert enabled and not any(enabled) and not out.x0.requires_grad
