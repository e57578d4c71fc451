"""Node features: grid sampling, deformable attention, rendered heatmaps, encoder."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dispose.assignment.candidates import CandidateConfig, candidates_from_detections, heatmap_peaks
from dispose.assignment.node_features import (
    NodeFeatureConfig,
    NodeFeatureEncoder,
    NodeInputs,
    ProjectiveDeformableAttention,
    node_inputs_from_detections,
    node_inputs_from_peaks,
    pixels_to_norm,
    sample_features,
)
from dispose.data.frames import ViewDetections
from dispose.data.heatmaps import render_heatmaps
from dispose.errors import DisposeInputError


def test_sample_at_pixel_centre_returns_pixel():
    fmap = torch.randn(2, 3, 7, 9)
    ij = torch.tensor([[[0, 0], [6, 8], [3, 4]], [[1, 2], [5, 0], [2, 7]]])  # (V, M, (row, col))
    xy = ij.flip(-1).float()
    pts = pixels_to_norm(xy, torch.tensor([9.0, 7.0]), half_pixel=True)
    got = sample_features([fmap], pts)
    want = torch.stack([fmap[v, :, ij[v, :, 0], ij[v, :, 1]].T for v in range(2)])
    assert got.shape == (2, 3, 3)
    assert torch.allclose(got, want, atol=1e-6)


def test_sample_multilevel_concat_and_release_convention():
    a, b = torch.randn(1, 4, 8, 8), torch.randn(1, 2, 4, 4)
    pts = torch.rand(1, 5, 2)
    assert sample_features([a, b], pts).shape == (1, 5, 6)
    # release convention x / W lands half a pixel up-left: the mean of 4 pixels at interior points
    fmap = torch.arange(16.0).reshape(1, 1, 4, 4)
    p = pixels_to_norm(torch.tensor([[[2.0, 1.0]]]), torch.tensor([4.0, 4.0]), half_pixel=False)
    assert sample_features([fmap], p).item() == pytest.approx((1 + 2 + 5 + 6) / 4)  # (1.5, 0.5)


def _reference_deform(mod, maps, pts):
    """Loop reference: per level, head and point, sample the value map with sample_features."""
    V, M, _ = pts.shape
    nh, P, d = mod.n_heads, mod.n_points, mod.d_model
    dh = d // nh
    maps = [proj(f) for proj, f in zip(mod.input_proj, maps)]  # project whole maps
    q = torch.stack([sample_features([f], pts) for f in maps], 2)  # (V, M, L, d)
    off = mod.sampling_offsets(q).view(V, M, len(maps), nh, P, 2)
    logit = mod.attention_weights(q).view(V, M, len(maps), nh, P)
    out = torch.zeros(V, M, nh, dh, dtype=pts.dtype)
    for h in range(nh):
        w = torch.softmax(logit[:, :, :, h].reshape(V, M, -1), -1).view(V, M, len(maps), P)
        for lvl, f in enumerate(maps):
            Hl, Wl = f.shape[-2:]
            val = mod.value_proj(f.flatten(2).transpose(1, 2)).transpose(1, 2).reshape(V, d, Hl, Wl)
            val = val[:, h * dh:(h + 1) * dh]
            for p in range(P):
                loc = pts + off[:, :, lvl, h, p] / torch.tensor([Wl, Hl], dtype=pts.dtype)
                out[:, :, h] += w[:, :, lvl, p, None] * sample_features([val], loc)
    return mod.output_proj(out.reshape(V, M, d))


@pytest.mark.parametrize("in_channels", [(16, 16), (5, 16)])
def test_deformable_attention_matches_loop_reference(in_channels):
    torch.manual_seed(1)
    mod = ProjectiveDeformableAttention(16, n_levels=2, n_heads=4, n_points=3, in_channels=in_channels).double()
    with torch.no_grad():  # non-trivial offsets, weights and biases
        mod.sampling_offsets.weight.normal_(0, 0.3)
        mod.sampling_offsets.bias.mul_(2.0)  # reach well past the borders (zero padding)
        mod.attention_weights.weight.normal_(0, 0.5)
        for p in (mod.value_proj.bias, mod.output_proj.bias, *mod.input_proj.parameters()):
            p.normal_(0, 1.0)
    maps = [torch.randn(2, in_channels[0], 12, 10, dtype=torch.float64),
            torch.randn(2, 16, 6, 5, dtype=torch.float64)]
    pts = torch.rand(2, 7, 2, dtype=torch.float64) * 1.2 - 0.1
    assert torch.allclose(mod(maps, pts), _reference_deform(mod, maps, pts), atol=1e-10)


def test_deformable_attention_init_and_zero_offsets():
    mod = ProjectiveDeformableAttention(16, n_levels=1, n_heads=8, n_points=2)
    bias = mod.sampling_offsets.bias.view(8, 2, 2)
    assert torch.allclose(bias[0, 0], torch.tensor([1.0, 0.0]))
    assert torch.allclose(bias[1, 1], torch.tensor([2.0, 2.0]))  # 45 deg, max coord 1, point 2
    assert bias.abs().amax(-1)[:, 1].allclose(torch.full((8,), 2.0))
    assert (mod.attention_weights.weight == 0).all() and (mod.sampling_offsets.weight == 0).all()
    # zero offsets + identity projections: output = feature sampled at the reference point
    with torch.no_grad():
        mod.sampling_offsets.bias.zero_()
        for lin in (mod.value_proj, mod.output_proj):
            lin.weight.copy_(torch.eye(16))
    fmap = torch.randn(3, 16, 9, 11)
    pts = torch.rand(3, 4, 2)
    assert torch.allclose(mod([fmap], pts), sample_features([fmap], pts), atol=1e-5)


def test_deformable_attention_query_channels_and_grad():
    mod = ProjectiveDeformableAttention(24, n_levels=2, n_heads=4, n_points=2, in_channels=(8, 24))
    maps = [torch.randn(2, 8, 10, 10, requires_grad=True), torch.randn(2, 24, 5, 5, requires_grad=True)]
    pts = torch.rand(2, 3, 2)
    out = mod(maps, pts, query=torch.randn(2, 3, 24))
    assert out.shape == (2, 3, 24)
    out.square().sum().backward()
    assert maps[0].grad.abs().sum() > 0 and maps[1].grad.abs().sum() > 0
    assert mod.sampling_offsets.weight.grad.abs().sum() > 0
    assert all(torch.isfinite(p.grad).all() for p in mod.parameters() if p.grad is not None)
    with pytest.raises(DisposeInputError):
        mod(maps[:1], pts)
    with pytest.raises(DisposeInputError):
        ProjectiveDeformableAttention(10, 1, n_heads=4)


def _frame_inputs():
    rng = np.random.default_rng(0)
    views = []
    for n in (3, 0, 2):
        p = np.zeros((n, 15, 3))
        p[..., 0] = rng.uniform(50, 350, (n, 15))
        p[..., 1] = rng.uniform(50, 250, (n, 15))
        p[..., 2] = rng.uniform(0.3, 1.0, (n, 15))
        views.append(ViewDetections(poses=p))
    cands = candidates_from_detections(views)
    size = torch.tensor([[400.0, 300.0]] * 3)
    inputs = node_inputs_from_detections(cands.xy, cands.score, cands.pose, size)
    poses = inputs.pose.clone()
    hm = render_heatmaps(poses, inputs.valid, (100, 75), 4.0, 2.0)
    return inputs, hm


@pytest.mark.parametrize("source", ["heatmaps", "none"])
def test_encoder_shapes_and_masking(source):
    cfg = NodeFeatureConfig(d_model=32, n_heads=4, n_points=2, feature_source=source, heatmap_widths=(16, 16))
    enc = NodeFeatureEncoder(cfg)
    inputs, hm = _frame_inputs()
    out = enc(inputs, heatmaps=hm)
    assert inputs.valid.sum() == 5 and out.shape == (5, 32)
    # changing invalid slots does not change valid outputs
    inv = ~inputs.valid
    pts = inputs.points_norm.clone()
    pts[inv] = 0.77
    score = inputs.score.clone()
    score[inv] = 0.9
    pose = inputs.pose.clone()
    pose[inv] = 123.0
    out2 = enc(inputs._replace(points_norm=pts, score=score, pose=pose), heatmaps=hm)
    assert torch.allclose(out, out2, atol=1e-6)
    out.sum().backward()
    grads = [p.grad for p in enc.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_encoder_backbone_source_and_peaks():
    cfg = NodeFeatureConfig(d_model=32, n_heads=4, n_points=2, feature_source="backbone",
                            backbone_channels=(8, 8, 8), use_pose=False)
    enc = NodeFeatureEncoder(cfg)
    hm = torch.zeros(2, 40, 48)
    hm[0, 10, 12] = hm[1, 30, 5] = hm[1, 5, 40] = 0.9
    peaks = heatmap_peaks(hm, CandidateConfig())
    inputs = node_inputs_from_peaks(peaks)
    maps = [torch.randn(2, 8, 40 // s, 48 // s) for s in (1, 2, 4)]
    assert enc(inputs, feature_maps=maps).shape == (3, 32)
    with pytest.raises(DisposeInputError, match="feature_maps"):
        enc(inputs)
    with pytest.raises(DisposeInputError, match="pose"):
        NodeFeatureEncoder(NodeFeatureConfig(d_model=32, n_heads=4, feature_source="none"))(inputs)


def test_pose_features_root_relative():
    enc = NodeFeatureEncoder(NodeFeatureConfig(feature_source="none", pose_gain=4.0))
    pose = torch.zeros(1, 1, 15, 3)
    pose[0, 0, 0] = torch.tensor([150.0, 100.0, 0.5])
    inputs = NodeInputs(torch.zeros(1, 1, 2), torch.ones(1, 1, dtype=torch.bool), torch.ones(1, 1),
                        torch.tensor([[[100.0, 100.0]]]), pose, None, torch.tensor([[400.0, 200.0]]))
    f = enc.pose_features(inputs)
    assert f.shape == (1, 1, 46)
    assert f[0, 0, 0].item() == pytest.approx(50.0 / 100.0) and f[0, 0, 2].item() == pytest.approx(0.5)
    assert f[0, 0, 3:45].abs().sum() == 0 and f[0, 0, 45] == 1.0
    assert math.isfinite(enc(inputs).sum().item())


def test_bad_config():
    with pytest.raises(DisposeInputError, match="feature_source"):
        NodeFeatureConfig(feature_source="images")
