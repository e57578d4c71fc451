"""Fast Stage I denoiser: separable conditioning, StaticCache, shared-time path, invariances."""
from __future__ import annotations

import pytest
import torch

from dispose.assignment.denoiser import DenoiserConfig, HypergraphDenoiser, HypergraphLayout, StaticCache
from dispose.assignment.types import DUSTBIN
from dispose.errors import DisposeInputError
from test_assignment_denoiser import SMALL, inputs, make_model, perturb_, random_graph

FAST = DenoiserConfig.fast(node_in_dim=12, d_model=32)


def cached(model, feat, layout, x, z, t, ab):
    cache = model.precompute(feat.double(), layout, z.double())
    return model(None, None, x.double(), None, t, alpha_bar_t=ab.double(), cache=cache)


def uncached(model, feat, graph, x, z, t=torch.tensor([500]), ab=torch.tensor([0.3]), **kw):
    return model(feat.double(), graph, x.double(), z.double(), t, alpha_bar_t=ab.double(), **kw)


def two_graphs(gen):
    ea, Ma = random_graph(gen, 5, 4, 50)
    eb, Mb = random_graph(gen, 3, 6, 70)
    edges = torch.cat([torch.cat([eb, torch.full((70, 2), DUSTBIN)], 1), torch.where(ea >= 0, ea + Mb, ea)])
    layout = HypergraphLayout.build(edges, Ma + Mb, torch.cat([torch.zeros(70), torch.ones(50)]).long(),
                                    torch.cat([torch.zeros(Mb), torch.ones(Ma)]).long(), 2)
    return (ea, Ma), (eb, Mb), layout


def test_fast_preset_and_parameters():
    cfg = DenoiserConfig.fast()
    assert (cfg.d_model, cfg.num_layers, cfg.heads, cfg.ffn_ratio) == (64, 2, 4, 2)
    assert not cfg.global_edge_attention and cfg.cue_conditioning == "separable" and cfg.noise_gate
    names = dict(HypergraphDenoiser(FAST).named_parameters())
    assert "layers.0.ada_edge_time.1.weight" in names and "layers.0.ada_edge.1.bias" not in names
    release = dict(HypergraphDenoiser(SMALL).named_parameters())
    assert "layers.0.ada_edge.1.bias" in release and not any("ada_edge_time" in n for n in release)
    with pytest.raises(DisposeInputError, match="cue_conditioning"):
        DenoiserConfig(cue_conditioning="late")


@pytest.mark.parametrize("cfg", [FAST, SMALL], ids=["separable", "joint"])
def test_cached_equals_uncached(cfg):
    gen = torch.Generator().manual_seed(20)
    _, _, layout = two_graphs(gen)
    feat, x, z = inputs(gen, layout.num_nodes, layout.num_edges)
    model = make_model(cfg, std=0.1)  # unsaturated outputs (no +-30 clip)
    for t, ab in ((torch.tensor([700, 20]), torch.tensor([0.1, 0.95])), (torch.tensor([300, 300]),
                                                                         torch.tensor([0.5, 0.5]))):
        ref = uncached(model, feat, layout, x, z, t, ab)
        assert ref.abs().max() < cfg.output_clip and ref.std() > 1e-3
        assert torch.allclose(cached(model, feat, layout, x, z, t, ab), ref, atol=1e-10, rtol=0)
    f32 = make_model(cfg, std=0.1).float()
    cache = f32.precompute(feat, layout, z)
    assert isinstance(cache, StaticCache) and cache.cue_emb.dtype == torch.float32
    a = f32(None, layout, x, None, torch.tensor([5, 5]), alpha_bar_t=torch.tensor([0.9, 0.9]), cache=cache)
    b = f32(feat, layout, x, z, torch.tensor([5, 5]), alpha_bar_t=torch.tensor([0.9, 0.9]))
    assert a.dtype == torch.float32 and torch.allclose(a, b, atol=1e-6, rtol=1e-5)  # float32 rounding
    assert len(cache.edge_mod) == (cfg.num_layers if cfg.cue_conditioning == "separable" else 0)


def test_cache_rejects_other_layout():
    gen = torch.Generator().manual_seed(21)
    edges, M = random_graph(gen, 4, 3, 30)
    feat, x, z = inputs(gen, M, 30)
    model = make_model(FAST)
    cache = model.precompute(feat.double(), HypergraphLayout.build(edges, M), z.double())
    with pytest.raises(DisposeInputError, match="layout"):
        model(None, HypergraphLayout.build(edges, M), x.double(), None, torch.tensor([5]),
              alpha_bar_t=torch.tensor([0.5]).double(), cache=cache)


def test_fast_edge_permutation_equivariance():
    gen = torch.Generator().manual_seed(22)
    edges, M = random_graph(gen, 5, 4, 80)
    feat, x, z = inputs(gen, M, 80)
    model = make_model(FAST)
    out = uncached(model, feat, edges, x, z)
    perm = torch.randperm(80, generator=gen)
    assert torch.allclose(uncached(model, feat, edges[perm], x[perm], z[perm]), out[perm], atol=1e-10)


def test_fast_node_relabelling_invariance():
    gen = torch.Generator().manual_seed(23)
    edges, M = random_graph(gen, 4, 5, 80)
    feat, x, z = inputs(gen, M, 80)
    model = make_model(FAST)
    out = uncached(model, feat, edges, x, z)
    perm = torch.randperm(M, generator=gen)
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(M)
    edges_p = torch.where(edges >= 0, inv[edges.clamp_min(0)], edges)
    assert torch.allclose(uncached(model, feat[perm], edges_p, x, z), out, atol=1e-10)


def test_fast_graphs_independent_and_shared_time_path():
    gen = torch.Generator().manual_seed(24)
    (ea, Ma), (eb, Mb), layout = two_graphs(gen)
    fa, xa, za = inputs(gen, Ma, 50)
    fb, xb, zb = inputs(gen, Mb, 70)
    feat, x, z = torch.cat([fb, fa]), torch.cat([xb, xa]), torch.cat([zb, za])
    model = make_model(FAST)
    for tb, ta, abb, aba in ((20, 700, 0.95, 0.1), (400, 400, 0.4, 0.4)):  # per-graph, then shared (1-row) path
        out = cached(model, feat, layout, x, z, torch.tensor([tb, ta]), torch.tensor([abb, aba]))
        out_a = uncached(model, fa, ea, xa, za, torch.tensor([ta]), torch.tensor([aba]))
        out_b = uncached(model, fb, eb, xb, zb, torch.tensor([tb]), torch.tensor([abb]))
        assert torch.allclose(out[70:], out_a, atol=1e-10) and torch.allclose(out[:70], out_b, atol=1e-10)


@pytest.mark.parametrize("V", [2, 3, 7])
def test_fast_any_number_of_views(V):
    gen = torch.Generator().manual_seed(30 + V)
    edges, M = random_graph(gen, V, 3, 40)
    feat, x, z = inputs(gen, M, 40)
    out = uncached(make_model(FAST), feat, edges, x, z)
    assert out.shape == (40,) and torch.isfinite(out).all()


def test_fast_noise_gate_silences_cue_and_nodes():
    gen = torch.Generator().manual_seed(25)
    edges, M = random_graph(gen, 4, 4, 40)
    feat, x, z = inputs(gen, M, 40)
    model = make_model(FAST)
    one = torch.tensor([1.0])
    a = uncached(model, feat, edges, x, z, ab=one)
    b = uncached(model, torch.randn(M, 12, generator=gen), edges, x, torch.rand(40, generator=gen), ab=one)
    assert torch.allclose(a, b, atol=1e-10)
    c = uncached(model, feat, edges, x, torch.rand(40, generator=gen), ab=torch.tensor([0.5]))
    assert not torch.allclose(a, c)


def test_fast_identity_at_init_and_gradients():
    gen = torch.Generator().manual_seed(26)
    edges, M = random_graph(gen, 5, 4, 60)
    feat, x, z = inputs(gen, M, 60)
    model = HypergraphDenoiser(FAST).eval()
    out = model(feat, edges, x, z, torch.tensor([10]), alpha_bar_t=torch.tensor([0.99]))
    assert out.abs().max() < 0.1
    model.train()
    perturb_(model, gen, 0.05)
    loss = model(feat, edges, x, z, torch.tensor([300]), alpha_bar_t=torch.tensor([0.5])).square().mean()
    loss.backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
    assert grads["layers.0.ada_edge_time.1.weight"].abs().sum() > 0
