"""Static-trunk Stage I denoiser: cache = no cache, graph independence, equivariance, gate, configs."""
from __future__ import annotations

import pytest
import torch
from test_assignment_denoiser import assert_static_inputs_gated, call, inputs, make_model, random_graph
from test_assignment_denoiser_fast import two_graphs

from dispose.assignment.denoiser import DenoiserConfig, HypergraphDenoiser
from dispose.assignment.denoiser_split import (
    SplitHypergraphDenoiser,
    TrunkCache,
    make_denoiser,
)
from dispose.assignment.model import Stage1Config, Stage1Model
from dispose.errors import DisposeInputError

SPLIT = DenoiserConfig.split(node_in_dim=12, d_model=32, static_layers=2, step_layers=1, step_d_model=16)


def split_model(cfg=SPLIT, seed=0, std=0.1):
    return make_model(cfg, seed, std)


def test_factory_and_config_checks():
    assert isinstance(make_denoiser(SPLIT), SplitHypergraphDenoiser)
    assert isinstance(make_denoiser(DenoiserConfig(node_in_dim=12, d_model=32)), HypergraphDenoiser)
    assert SPLIT.step_width == 16 and DenoiserConfig().step_width == 192
    with pytest.raises(DisposeInputError, match="static_layers"):
        HypergraphDenoiser(SPLIT)
    with pytest.raises(DisposeInputError, match="static_layers"):
        SplitHypergraphDenoiser(DenoiserConfig.split(static_layers=2, step_layers=0))
    with pytest.raises(DisposeInputError, match="global_edge_attention"):
        SplitHypergraphDenoiser(DenoiserConfig(num_layers=3, static_layers=2))
    with pytest.raises(DisposeInputError, match="step_heads"):
        DenoiserConfig.split(step_d_model=18)


def test_cached_equals_uncached_and_depends_on_state_and_time():
    gen = torch.Generator().manual_seed(3)
    _, _, layout = two_graphs(gen)
    feat, x, z = inputs(gen, layout.num_nodes, layout.num_edges)
    model = split_model()
    t, ab = torch.tensor([700, 20]), torch.tensor([0.1, 0.95])
    ref = call(model, feat, layout, x, z, t, ab)
    assert ref.shape == (layout.num_edges,) and torch.isfinite(ref).all() and ref.std() > 1e-3
    cache = model.precompute(feat.double(), layout, z.double())
    assert isinstance(cache, TrunkCache) and cache.node.shape == (layout.num_nodes, 16)
    got = model(None, None, x.double(), None, t, alpha_bar_t=ab.double(), cache=cache)
    assert torch.allclose(got, ref, atol=1e-12, rtol=0)
    # the step network sees x_t and t
    assert not torch.allclose(call(model, feat, layout, x + 0.3, z, t, ab), ref)
    assert not torch.allclose(call(model, feat, layout, x, z, torch.tensor([300, 20]), torch.tensor([0.4, 0.95])), ref)
    # a shared (t, alpha_bar) row gives what per-graph copies give
    shared = model(None, None, x.double(), None, torch.tensor([40]), alpha_bar_t=torch.tensor([0.8]).double(),
                   cache=cache)
    per_graph = model(None, None, x.double(), None, torch.tensor([40, 40]),
                      alpha_bar_t=torch.tensor([0.8, 0.8]).double(), cache=cache)
    assert torch.allclose(shared, per_graph, atol=1e-12, rtol=0)
    with pytest.raises(DisposeInputError, match="layout"):
        other = two_graphs(torch.Generator().manual_seed(3))[2]  # an equal but different layout object
        model(None, other, x.double(), None, t, alpha_bar_t=ab.double(), cache=cache)


def test_graphs_in_a_batch_are_independent():
    gen = torch.Generator().manual_seed(5)
    (ea, Ma), (eb, Mb), layout = two_graphs(gen)
    feat, x, z = inputs(gen, Ma + Mb, 120)
    model = split_model()
    t, ab = torch.tensor([100, 600]), torch.tensor([0.9, 0.2])
    both = call(model, feat, layout, x, z, t, ab)
    alone_b = call(model, feat[:Mb], eb, x[:70], z[:70], t[:1], ab[:1])
    alone_a = call(model, feat[Mb:], ea, x[70:], z[70:], t[1:], ab[1:])
    assert torch.allclose(both[:70], alone_b, atol=1e-10) and torch.allclose(both[70:], alone_a, atol=1e-10)


def test_edge_permutation_equivariance():
    gen = torch.Generator().manual_seed(7)
    edges, M = random_graph(gen, 4, 5, 60)
    feat, x, z = inputs(gen, M, 60)
    model = split_model()
    perm = torch.randperm(60, generator=gen)
    ref = call(model, feat, edges, x, z)
    assert torch.allclose(call(model, feat, edges[perm], x[perm], z[perm]), ref[perm], atol=1e-10)


def test_noise_gate_removes_static_evidence_at_t0():
    """alpha_bar = 1 closes the gate: node features and cues no longer change the prediction."""
    gen = torch.Generator().manual_seed(9)
    edges, M = random_graph(gen, 3, 4, 40)
    feat, x, z = inputs(gen, M, 40)
    model = split_model()
    assert_static_inputs_gated(model, gen, feat, edges, x, z, torch.tensor([0]))
    c = call(model, feat, edges, x, torch.rand(40, generator=gen), torch.tensor([500]), torch.tensor([0.3]))
    assert not torch.allclose(c, call(model, feat, edges, x, z, torch.tensor([500]), torch.tensor([0.3])))


def test_gradients_reach_trunk_and_step():
    gen = torch.Generator().manual_seed(11)
    edges, M = random_graph(gen, 4, 4, 50)
    feat, x, z = inputs(gen, M, 50)
    model = split_model().train()
    out = call(model, feat, edges, x, z)
    out.square().sum().backward()
    for name in ("node_proj.weight", "trunk.0.to_edge.q.weight", "layers.0.to_node.kv.weight", "head.out.weight"):
        g = dict(model.named_parameters())[name].grad
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0, name


def test_stage1_model_samples_with_split_denoiser(ring_cameras):
    from dispose.assignment.model import collate, prepare_frame
    from dispose.data.synthetic import SceneConfig, generate_frames
    cfg = Stage1Config.split(width=16, step_width=8)
    model = Stage1Model(cfg).eval()
    frames = generate_frames(SceneConfig(num_people=(2, 3), num_views=4, seed=1), 2)
    batch = collate([prepare_frame(f, cfg).graph for f in frames], cfg)
    x0 = model.sample(batch)
    assert x0.shape == (batch.support.num_edges,) and torch.isfinite(x0).all()
    out = model.associate(frames)
    assert len(out) == 2 and all(o.association.edges.shape[1] == 4 for o in out)


@pytest.mark.parametrize("name, preset", [("stage1_split.yaml", Stage1Config.split()),
                                          ("stage1_split64.yaml", Stage1Config.split(step_width=64)),
                                          ("stage1_fast.yaml", Stage1Config.fast())])
def test_config_files_resolve_to_their_presets(name, preset):
    from pathlib import Path

    from dispose.cli.train_config import load_overrides
    from dispose.training.stage1 import Stage1TrainConfig
    path = Path(__file__).resolve().parents[1] / "configs" / name
    assert load_overrides(Stage1TrainConfig, str(path)).model == preset
