"""dispose.precision: dtype names, nested casts, module calls with cast state; Stage I sampling in bfloat16."""
from __future__ import annotations

import dataclasses
import warnings
from typing import NamedTuple

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import dispose.precision as prec
from dispose.cli.main import PRECISIONS as CLI_PRECISIONS
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.evaluation.association import AssociationEvaluator
from dispose.pipeline.learned import load_stage1
from dispose.pipeline.methods import PipelineConfig


class Pair(NamedTuple):
    a: torch.Tensor
    b: tuple


@dataclasses.dataclass(frozen=True)
class Holder:
    x: torch.Tensor
    idx: torch.Tensor
    n: int


def test_precision_names():
    assert prec.precision_dtype("float32") is torch.float32 and prec.precision_dtype("bfloat16") is torch.bfloat16
    with pytest.raises(DisposeInputError, match="float16"):
        prec.precision_dtype("float16", "diffusion.sampling_precision")
    assert CLI_PRECISIONS == prec.PRECISIONS  # the CLI keeps a literal copy (no torch import for --help)
    with pytest.raises(DisposeInputError, match="stage1_precision"):
        PipelineConfig(stage1_precision="half")


def test_cast_floating_rebuilds_nested_values_without_touching_them():
    x, idx = torch.randn(3, 2), torch.arange(3)
    obj = Pair(x, (Holder(x, idx, 7), [x], {"k": x}, "label"))
    out = prec.cast_floating(obj, torch.bfloat16)
    assert isinstance(out, Pair) and out.a.dtype == torch.bfloat16
    h, lst, dct, label = out.b
    assert isinstance(h, Holder) and h.x.dtype == torch.bfloat16 and h.idx is idx and h.n == 7
    assert lst[0].dtype == dct["k"].dtype == torch.bfloat16 and label == "label"
    assert x.dtype == torch.float32 and obj.b[0].x is x  # the input is unchanged


def test_call_in_precision_leaves_the_module_alone():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(8, 16), nn.LayerNorm(16), nn.SiLU(), nn.Linear(16, 4))
    x = torch.randn(5, 8)
    ref = net(x)
    same = prec.call_in_precision(net, prec.cast_state(net, torch.float32), x)
    assert torch.equal(same, ref)
    low = prec.call_in_precision(net, prec.cast_state(net, torch.bfloat16), x.bfloat16())
    assert low.dtype == torch.bfloat16
    torch.testing.assert_close(low.float(), ref, atol=0.05, rtol=0.05)
    assert all(p.dtype == torch.float32 for p in net.parameters())
    torch.testing.assert_close(net(x), ref, rtol=0, atol=0)


def test_emulated_bfloat16_warns(monkeypatch):
    monkeypatch.setattr(prec, "has_native_bfloat16", lambda device="cpu": False)
    with pytest.warns(UserWarning, match="emulated"):
        prec.warn_if_emulated(torch.bfloat16)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        prec.warn_if_emulated(torch.float32)


def test_native_bfloat16_check_answers():
    assert prec.has_native_bfloat16("cpu") in (True, False)


def test_stage1_sampling_in_bfloat16_associates_like_float32():
    """The shipped model on 24 frames (5 views, 4 people): bfloat16 sampling gives (nearly) the same
    associations as float32, just as accurate, finite, and leaves the float32 model as it was."""
    fp32, bf16 = load_stage1(), load_stage1(precision="bfloat16")
    assert bf16.cfg.diffusion.sampling_precision == "bfloat16"
    frames = generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=11), 24)
    a, b = fp32.associate(frames), bf16.associate(frames)
    same = sum(torch.equal(x.association.edges, y.association.edges) for x, y in zip(a, b))
    assert same >= 22
    rates = []
    for outs in (a, b):
        ev = AssociationEvaluator()
        for f, out in zip(frames, outs):
            assert torch.isfinite(out.association.scores).all()
            ev.add_frame(out.association.edges.numpy(), [np.asarray(v.person_ids) for v in f.views])
        rates.append(ev.result().correct_edge_rate)
    assert rates[1] >= rates[0] - 0.03
    assert all(p.dtype == torch.float32 for p in bf16.parameters())


def test_static_trunk_denoiser_samples_in_bfloat16():
    """The opt-in static-trunk preset: trunk in float32 once, step layers in bfloat16, finite result."""
    from dispose.assignment.model import Stage1Config, Stage1Model
    cfg = Stage1Config.split()
    cfg = dataclasses.replace(cfg, diffusion=dataclasses.replace(cfg.diffusion, sampling_precision="bfloat16"))
    torch.manual_seed(0)
    model = Stage1Model(cfg).eval()
    frames = generate_frames(SceneConfig(num_people=(3, 3), num_views=4, seed=2), 2)
    for out in model.associate(frames):
        assert out.association.edges.shape[1] == 4 and torch.isfinite(out.association.scores).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), cue_edge=st.sampled_from([0.0, 1.0, 1e-12, 1 - 1e-9, 0.5]),
       t=st.integers(1, 999), static=st.booleans())
def test_bfloat16_denoiser_steps_are_finite(seed, cue_edge, t, static):
    """Steps of the release and static-trunk denoisers with bfloat16 state on float32 caches: finite
    for any cue in [0, 1] (including exactly 0 and 1), timestep and random weights."""
    from test_assignment_denoiser import perturb_, random_graph

    from dispose.assignment.denoiser import DenoiserConfig, HypergraphLayout
    from dispose.assignment.denoiser_split import make_denoiser
    gen = torch.Generator().manual_seed(seed)
    cfg = DenoiserConfig(node_in_dim=12, d_model=32, num_layers=3, heads=4, global_heads=4,
                         global_edge_attention=not static, static_layers=2 if static else 0, step_d_model=16,
                         step_heads=2)
    model = make_denoiser(cfg).eval()  # float32, unlike the float64 test models
    perturb_(model, gen, 0.3)
    edges, M = random_graph(gen, 5, 4, 40)
    cue = torch.rand(40, generator=gen)
    cue[0] = cue_edge
    with torch.inference_mode():
        layout = HypergraphLayout.build(edges, M)
        cache = prec.cast_floating(model.precompute(torch.randn(M, 12, generator=gen), layout, cue), torch.bfloat16)
        state = prec.cast_state(model, torch.bfloat16)
        x = torch.rand(40, generator=gen).bfloat16()
        ab = torch.tensor([0.5], dtype=torch.bfloat16)
        out = prec.call_in_precision(model, state, None, None, x, None, torch.tensor([t]), alpha_bar_t=ab, cache=cache)
    assert out.shape == (40,) and torch.isfinite(out.float()).all()
