"""Hypergraph denoiser: shapes, equivariance, batching independence, init identity, views."""
from __future__ import annotations

import pytest
import torch

from dispose.assignment.denoiser import (
    DenoiserConfig,
    DirectRegressionHead,
    HypergraphAttentionLayer,
    HypergraphDenoiser,
    HypergraphLayout,
)
from dispose.assignment.denoiser_split import make_denoiser
from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.errors import DisposeInputError

SMALL = DenoiserConfig(node_in_dim=12, d_model=32, num_layers=2, heads=4, global_heads=4)
# release preset outputs (torch 2.13 CPU init, seed 0) recorded before the fast path was added
GOLDEN_RELEASE = (0.769672, 0.77261, 0.914021, 0.74104)
GOLDEN_RELEASE_SUM = 47.03675


def random_graph(gen: torch.Generator, V: int, n_per_view: int, E: int):
    """(E, V) global-id edges over V views of n_per_view nodes each; every edge has >= 1 member."""
    local = torch.randint(-1, n_per_view, (E, V), generator=gen)
    empty = (local < 0).all(1)
    local[empty, 0] = 0
    offsets = torch.arange(V) * n_per_view
    edges = torch.where(local >= 0, local + offsets, torch.full_like(local, DUSTBIN))
    return edges, V * n_per_view


def inputs(gen, M, E, d_in=12):
    return (torch.randn(M, d_in, generator=gen), torch.rand(E, generator=gen) * 0.1,
            torch.rand(E, generator=gen))


def perturb_(model: torch.nn.Module, gen: torch.Generator, std: float = 0.2) -> None:
    """Give every parameter random values so that zero-init gates are not trivially 0."""
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * std)


def make_model(cfg=SMALL, seed=0, std=0.2):
    gen = torch.Generator().manual_seed(seed)
    model = make_denoiser(cfg).double()  # the release network, or the static-trunk one when cfg.static_layers
    perturb_(model, gen, std)
    return model.eval()


def call(model, feat, edges, x, z, t=torch.tensor([500]), ab=torch.tensor([0.3]), **kw):
    return model(feat.double(), edges, x.double(), z.double(), t, alpha_bar_t=ab.double(), **kw)


def test_output_shape_clip_and_layout_reuse():
    gen = torch.Generator().manual_seed(0)
    edges, M = random_graph(gen, 5, 4, 60)
    feat, x, z = inputs(gen, M, 60)
    model = make_model()
    out = call(model, feat, edges, x, z)
    assert out.shape == (60,) and out.dtype == torch.float64 and torch.isfinite(out).all()
    layout = HypergraphLayout.build(edges, M)
    assert torch.equal(call(model, feat, layout, x, z), out)
    assert int(layout.inc_node.numel()) == int((edges >= 0).sum())
    with torch.no_grad():
        model.head.out.bias.fill_(1e3)
    assert call(model, feat, layout, x, z).max() == SMALL.output_clip


def test_edge_permutation_equivariance():
    gen = torch.Generator().manual_seed(1)
    edges, M = random_graph(gen, 4, 5, 80)
    feat, x, z = inputs(gen, M, 80)
    model = make_model()
    out = call(model, feat, edges, x, z)
    perm = torch.randperm(80, generator=gen)
    out_p = call(model, feat, edges[perm], x[perm], z[perm])
    assert torch.allclose(out_p, out[perm], atol=1e-10)


def test_node_permutation_invariance():
    gen = torch.Generator().manual_seed(2)
    edges, M = random_graph(gen, 4, 5, 80)
    feat, x, z = inputs(gen, M, 80)
    model = make_model()
    out = call(model, feat, edges, x, z)
    perm = torch.randperm(M, generator=gen)  # new node i is old node perm[i]
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(M)
    edges_p = torch.where(edges >= 0, inv[edges.clamp_min(0)], edges)
    out_p = call(model, feat[perm], edges_p, x, z)
    assert torch.allclose(out_p, out, atol=1e-10)


def test_graphs_in_a_batch_are_independent():
    gen = torch.Generator().manual_seed(3)
    ea, Ma = random_graph(gen, 5, 4, 50)
    eb, Mb = random_graph(gen, 3, 6, 90)  # different views, nodes and edges
    fa, xa, za = inputs(gen, Ma, 50)
    fb, xb, zb = inputs(gen, Mb, 90)
    model = make_model()
    out_a = call(model, fa, ea, xa, za, t=torch.tensor([700]), ab=torch.tensor([0.1]))
    out_b = call(model, fb, eb, xb, zb, t=torch.tensor([20]), ab=torch.tensor([0.95]))
    # batch B then A (unsorted edge order across graphs too), padded to 5 views
    eb5 = torch.cat([eb, torch.full((90, 2), DUSTBIN)], 1)
    edges = torch.cat([eb5, torch.where(ea >= 0, ea + Mb, ea)])
    feat = torch.cat([fb, fa])
    x, z = torch.cat([xb, xa]), torch.cat([zb, za])
    edge_batch = torch.cat([torch.zeros(90), torch.ones(50)]).long()
    node_batch = torch.cat([torch.zeros(Mb), torch.ones(Ma)]).long()
    out = call(model, feat, edges, x, z, t=torch.tensor([20, 700]), ab=torch.tensor([0.95, 0.1]),
               edge_batch=edge_batch, node_batch=node_batch)
    assert torch.allclose(out[90:], out_a, atol=1e-10)
    assert torch.allclose(out[:90], out_b, atol=1e-10)
    shuffled = torch.randperm(140, generator=gen)  # interleaved edges of the two graphs
    out_s = call(model, feat, edges[shuffled], x[shuffled], z[shuffled], t=torch.tensor([20, 700]),
                 ab=torch.tensor([0.95, 0.1]), edge_batch=edge_batch[shuffled], node_batch=node_batch)
    assert torch.allclose(out_s, out[shuffled], atol=1e-10)


@pytest.mark.parametrize("V", [2, 3, 5, 8])
def test_any_number_of_views_same_weights(V):
    gen = torch.Generator().manual_seed(V)
    edges, M = random_graph(gen, V, 3, 40)
    feat, x, z = inputs(gen, M, 40)
    out = call(make_model(), feat, edges, x, z)
    assert out.shape == (40,) and torch.isfinite(out).all()


def test_gradients_finite_train_mode():
    gen = torch.Generator().manual_seed(4)
    edges, M = random_graph(gen, 5, 4, 60)
    feat, x, z = inputs(gen, M, 60)
    model = HypergraphDenoiser(SMALL).train()
    feat.requires_grad_(True)
    out = model(feat, edges, x, z, torch.tensor([300]), alpha_bar_t=torch.tensor([0.5]))
    (out - torch.randn(60, generator=gen)).square().mean().backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values())
    assert grads["head.out.weight"].abs().sum() > 0 and torch.isfinite(feat.grad).all()


def test_zero_init_layers_are_identity_and_output_small():
    gen = torch.Generator().manual_seed(5)
    edges, M = random_graph(gen, 5, 4, 60)
    layout = HypergraphLayout.build(edges, M)
    layer = HypergraphAttentionLayer(32, 4, 0.0, 4)
    h_n, h_e = torch.randn(M, 32, generator=gen), torch.randn(60, 32, generator=gen)
    n2, e2 = layer(h_n, h_e, torch.randn(1, 32, generator=gen), torch.randn(60, 32, generator=gen), layout)
    assert torch.equal(n2, h_n) and torch.equal(e2, h_e)
    model = HypergraphDenoiser(SMALL).eval()
    feat, x, z = inputs(gen, M, 60)
    out = model(feat, layout, x, z, torch.tensor([10]), alpha_bar_t=torch.tensor([0.99]))
    assert out.abs().max() < 0.1  # N(0, 1e-3) head init


def assert_static_inputs_gated(model, gen, feat, edges, x, z, t):
    """alpha_bar = 1 closes the noise gate: other node features and cues give the same prediction
    (the node projection and the cue embedding are gated to 0). Returns that prediction."""
    one = torch.tensor([1.0])
    a = call(model, feat, edges, x, z, t, one)
    b = call(model, torch.randn(feat.shape, generator=gen), edges, x, torch.rand(z.shape, generator=gen), t, one)
    assert torch.allclose(a, b, atol=1e-10)
    return a


def test_noise_gate_silences_static_inputs_at_t0():
    gen = torch.Generator().manual_seed(6)
    edges, M = random_graph(gen, 4, 4, 40)
    feat, x, z = inputs(gen, M, 40)
    model = make_model()
    a = assert_static_inputs_gated(model, gen, feat, edges, x, z, torch.tensor([500]))
    c = call(model, feat, edges, x, torch.rand(40, generator=gen), ab=torch.tensor([0.5]))
    assert not torch.allclose(a, c)
    with pytest.raises(DisposeInputError, match="alpha_bar"):
        model(feat.double(), edges, x.double(), z.double(), torch.tensor([3]))


def test_global_attention_switch_and_paper_preset():
    gen = torch.Generator().manual_seed(7)
    edges, M = random_graph(gen, 4, 4, 40)
    feat, x, z = inputs(gen, M, 40)
    cfg = DenoiserConfig(node_in_dim=12, d_model=32, heads=4, global_heads=4, global_edge_attention=False)
    model = make_model(cfg)
    assert model.global_attention is None
    assert call(model, feat, edges, x, z).shape == (40,)
    paper = DenoiserConfig.paper()
    assert (paper.d_model, paper.num_layers, paper.noise_gate, paper.global_edge_attention) == (256, 4, False, False)
    assert len(HypergraphDenoiser(paper).layers) == 4
    with pytest.raises(DisposeInputError, match="heads"):
        DenoiserConfig(d_model=30, heads=4)


def test_direct_regression_head():
    gen = torch.Generator().manual_seed(8)
    edges, M = random_graph(gen, 5, 3, 30)
    feat, _, z = inputs(gen, M, 30)
    model = DirectRegressionHead(SMALL).eval()
    out = model.predict(feat, edges, z)
    assert out.shape == (30,)
    layout = HypergraphLayout.build(edges, M)
    ref = model(feat, layout, torch.full((30,), SMALL.uniform_mass), z, torch.tensor([0]),
                alpha_bar_t=torch.tensor([0.0]))
    assert torch.equal(out, ref)


def test_bad_graphs():
    edges = torch.tensor([[0, 1], [2, DUSTBIN]])
    with pytest.raises(DisposeInputError, match="outside"):
        HypergraphLayout.build(edges, num_nodes=2)
    with pytest.raises(DisposeInputError, match="another graph"):
        HypergraphLayout.build(torch.tensor([[0, 1]]), 2, torch.tensor([0]), torch.tensor([0, 1]))
    lay = HypergraphLayout.build(torch.zeros(0, 3, dtype=torch.long), 0)
    model = HypergraphDenoiser(SMALL).eval()
    out = model(torch.zeros(0, 12), lay, torch.zeros(0), torch.zeros(0), torch.tensor([5]),
                alpha_bar_t=torch.tensor([0.5]))
    assert out.shape == (0,)


def test_equal_size_graphs_use_view_path():
    gen = torch.Generator().manual_seed(9)
    (ea, Ma), (eb, Mb) = random_graph(gen, 4, 3, 30), random_graph(gen, 4, 3, 30)
    fa, xa, za = inputs(gen, Ma, 30)
    fb, xb, zb = inputs(gen, Mb, 30)
    model = make_model()
    edges = torch.cat([ea, torch.where(eb >= 0, eb + Ma, eb)])
    layout = HypergraphLayout.build(edges, Ma + Mb, torch.arange(2).repeat_interleave(30),
                                    torch.arange(2).repeat_interleave(12))
    assert layout.dense_is_view and layout.pad_mask is None
    out = call(model, torch.cat([fa, fb]), layout, torch.cat([xa, xb]), torch.cat([za, zb]),
               t=torch.tensor([5, 5]), ab=torch.tensor([0.4, 0.4]))
    out_b = call(model, fb, eb, xb, zb, t=torch.tensor([5]), ab=torch.tensor([0.4]))
    assert torch.allclose(out[30:], out_b, atol=1e-10)


def test_aggregate_matches_loop_reference():
    gen = torch.Generator().manual_seed(10)
    edges, M = random_graph(gen, 4, 3, 25)
    layout = HypergraphLayout.build(edges, M)
    agg = HypergraphAttentionLayer(16, 4, 0.0, 4).to_edge.double().eval()
    recv, send = torch.randn(25, 16, generator=gen).double(), torch.randn(M, 16, generator=gen).double()
    got = agg(recv, send, layout.inc_edge, layout.inc_node)
    q = agg.q(recv).view(25, 4, 4)
    k, v = agg.kv(send).chunk(2, -1)
    want = []
    for e in range(25):  # per edge: softmax over its members per head, and the max
        mem = edges[e][edges[e] >= 0]
        att = torch.softmax((q[e][None] * k[mem].view(-1, 4, 4)).sum(-1) / 2.0, 0)  # (n, heads)
        a = (att[..., None] * v[mem].view(-1, 4, 4)).sum(0).reshape(16)
        want.append(agg.out(torch.cat([a, v[mem].amax(0)])))
    assert torch.allclose(got, torch.stack(want), atol=1e-10)


def _hypergraph(edges_local: torch.Tensor, num_nodes: tuple[int, ...]) -> Hypergraph:
    E, M = edges_local.shape[0], sum(num_nodes)
    return Hypergraph(edges=edges_local, num_nodes=num_nodes, node_uv=torch.zeros(M, 1, 2),
                      node_score=torch.ones(M, 1), node_view=torch.repeat_interleave(
                          torch.arange(len(num_nodes)), torch.tensor(num_nodes)),
                      cue=torch.rand(E), d_geom=torch.zeros(E), points=torch.zeros(E, 1, 3),
                      num_real=(edges_local >= 0).sum(1))


def test_layout_from_hypergraphs():
    g1 = _hypergraph(torch.tensor([[0, 1, -1], [1, -1, 0], [-1, -1, 0]]), (2, 2, 1))
    g2 = _hypergraph(torch.tensor([[0, 0], [-1, 1]]), (1, 2))
    lay = HypergraphLayout.from_hypergraphs([g1, g2])
    assert (lay.num_nodes, lay.num_edges, lay.num_graphs) == (8, 5, 2)
    pairs = set(zip(lay.inc_edge.tolist(), lay.inc_node.tolist()))
    assert pairs == {(0, 0), (0, 3), (1, 1), (1, 4), (2, 4), (3, 5), (3, 6), (4, 7)}
    assert lay.node_batch.tolist() == [0] * 5 + [1] * 3 and lay.edge_batch.tolist() == [0, 0, 0, 1, 1]
    assert lay.pad_mask is not None and lay.pad_mask[1].tolist() == [False, False, True]


def test_release_preset_outputs_unchanged():
    """Golden values of the release preset (default init, seed 0) at Shelf-like size."""
    torch.manual_seed(0)
    model = HypergraphDenoiser(DenoiserConfig(node_in_dim=12)).eval()
    gen = torch.Generator().manual_seed(11)
    perturb_(model, gen, 0.05)
    edges, M = random_graph(gen, 5, 4, 60)
    feat, x, z = inputs(gen, M, 60)
    with torch.no_grad():
        out = model(feat, edges, x, z, torch.tensor([500]), alpha_bar_t=torch.tensor([0.3]))
    assert torch.allclose(out[:4], torch.tensor(GOLDEN_RELEASE), atol=1e-5)
    assert abs(float(out.sum()) - GOLDEN_RELEASE_SUM) < 1e-4


def test_release_cached_forward_matches():
    gen = torch.Generator().manual_seed(12)
    edges, M = random_graph(gen, 5, 4, 50)
    feat, x, z = inputs(gen, M, 50)
    model = make_model(SMALL, std=0.1)  # unsaturated outputs (no +-30 clip)
    layout = HypergraphLayout.build(edges, M)
    cache = model.precompute(feat.double(), layout, z.double())
    got = model(None, None, x.double(), None, torch.tensor([500]), alpha_bar_t=torch.tensor([0.3]).double(),
                cache=cache)
    assert torch.allclose(got, call(model, feat, layout, x, z), atol=1e-10, rtol=0)


def test_head_counts_are_checked_against_the_width_they_split():
    from dispose.errors import DisposeInputError
    DenoiserConfig(d_model=30, heads=3, global_heads=3)  # the per-step head count matters only when split
    with pytest.raises(DisposeInputError, match="d_model=30 is not divisible by heads=4") as e:
        DenoiserConfig(d_model=30, heads=4, global_heads=3)
    assert e.value.field == "denoiser.heads"
    with pytest.raises(DisposeInputError, match="per-step width 30 .* step_heads=4"):
        DenoiserConfig.split(d_model=96, step_d_model=30)
