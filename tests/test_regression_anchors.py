"""Stage II detection anchors: gathering, box sizes, logit prior, DLT at initialisation, the refiner's edges."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from dispose.data.frames import Frame, ViewDetections
from dispose.errors import DisposeInputError
from dispose.geometry import triangulate
from dispose.regression.anchors import (AnchorConfig, anchor_box_size, anchor_features, anchor_prior_logit,
                                        gather_anchors)
from dispose.regression.model import Stage2Config, Stage2Inputs, Stage2Model, with_decoder
from dispose.regression.refiner import Stage2Refiner
from dispose.regression.prior import place_prior
from ring_rigs import ring_cams

torch.set_num_threads(1)


def _scene(V=4, P=2, seed=0, image=(640, 480)):
    g = torch.Generator().manual_seed(seed)
    cams = ring_cams(V, 500.0, image, 900.0)
    roots = torch.cat([(torch.rand(P, 2, generator=g, dtype=torch.float64) - 0.5) * 1500,
                       torch.full((P, 1), 900.0, dtype=torch.float64)], -1)
    poses = place_prior(roots) + 60 * torch.randn(P, 15, 3, generator=g, dtype=torch.float64)
    uv, _ = cams.project(poses)
    uv = uv + 2.0 * torch.randn(uv.shape, generator=g, dtype=torch.float64)
    score = 0.4 + 0.6 * torch.rand(V, P, 15, generator=g, dtype=torch.float64)
    return cams, torch.cat([uv, score[..., None]], -1), roots, poses


def test_gather_anchors_matches_a_loop_and_checks_edges():
    rng = np.random.default_rng(0)
    views = [rng.random((n, 15, 3)) for n in (3, 0, 2)]
    edges = np.array([[2, -1, 0], [-1, -1, 1], [0, -1, -1]])
    a = gather_anchors(views, edges).numpy()
    assert a.shape == (3, 3, 15, 3)
    for p in range(3):
        for v in range(3):
            want = views[v][edges[p, v]] if edges[p, v] >= 0 else np.zeros((15, 3))
            np.testing.assert_array_equal(a[v, p], want)
    with pytest.raises(DisposeInputError):
        gather_anchors(views, np.array([[3, -1, 0]]))  # view 0 has 3 detections
    with pytest.raises(DisposeInputError):
        gather_anchors(views, np.zeros((2, 2), dtype=int))  # wrong number of views


def test_box_size_prior_logit_and_features_hand_case():
    a = torch.zeros(1, 2, 15, 3, dtype=torch.float64)
    a[0, 0, 0] = torch.tensor([10.0, 20.0, 0.9])
    a[0, 0, 1] = torch.tensor([110.0, 60.0, 0.2])
    a[0, 0, 2] = torch.tensor([500.0, 500.0, 0.0])  # missing joint: not in the box
    cfg = AnchorConfig()
    box = anchor_box_size(a, torch.tensor([[1000.0, 800.0]]), cfg.min_box_frac)
    assert box.tolist() == [[100.0, 20.0]]  # person 1 has no joints: the floor 0.02 * 1000
    logit = anchor_prior_logit(a[..., 2], cfg)
    assert logit[0, 0, 0] == pytest.approx(math.log(0.9))
    assert logit[0, 0, 1] == pytest.approx(math.log(0.2) + cfg.low_score_logit)
    assert logit[0, 0, 2] == cfg.missing_logit and logit[0, 1, 5] == cfg.missing_logit
    uv = torch.zeros(1, 2, 15, 2, dtype=torch.float64)
    f = anchor_features(a, uv, box, cfg)
    assert f.shape == (1, 2, 15, 6)
    assert f[0, 0, 0].tolist() == pytest.approx([0.1, 0.2, math.hypot(0.1, 0.2), 0.9, 1.0, 0.0])
    assert f[0, 0, 1, 5] == 1.0 and f[0, 0, 2].abs().sum() == 0  # low-score flag; missing node is all zero
    assert f[..., :2].abs().max() <= cfg.delta_clip


def _zero_heads(model):
    for layer in model.decoder.layers:
        for lin in (layer.head.offset, layer.head.logit):
            nn.init.zeros_(lin.weight)
        nn.init.zeros_(layer.head.offset.bias)
    return model


def test_first_layer_is_the_score_weighted_dlt_of_the_anchors():
    torch.manual_seed(0)
    model = _zero_heads(Stage2Model(with_decoder(Stage2Config.fast(), dropout=0.0))).eval()
    cams, anchors, roots, _ = _scene()
    kp = anchors.float()  # the detections are the anchors (one per person)
    out = model.refine(Stage2Inputs(cams, kp), roots + 80.0, anchors=anchors)
    want = triangulate(cams, anchors[..., :2], anchors[..., 2])
    torch.testing.assert_close(out.layers[0].points, want.points, atol=1e-4, rtol=0)  # float32 weights
    assert out.valid.all()
    # without anchors the first layer stays near the prior (the release decoder)
    free = model.refine(Stage2Inputs(cams, kp), roots + 80.0)
    assert (free.layers[0].points - want.points).norm(dim=-1).mean() > 50.0


def test_anchor_mode_none_has_no_anchor_parameters_and_ignores_anchors():
    torch.manual_seed(0)
    model = Stage2Model(with_decoder(Stage2Config.fast(), dropout=0.0, anchor_mode="none")).eval()
    assert not any("anchor" in k for k in model.state_dict())
    cams, anchors, roots, _ = _scene()
    a = model.refine(Stage2Inputs(cams, anchors.float()), roots, anchors=anchors)
    b = model.refine(Stage2Inputs(cams, anchors.float()), roots)
    torch.testing.assert_close(a.poses, b.poses)
    with pytest.raises(DisposeInputError):
        with_decoder(Stage2Config.fast(), anchor_mode="boxes")


def test_anchor_gradients_reach_the_anchor_embedding():
    torch.manual_seed(0)
    model = Stage2Model(with_decoder(Stage2Config.fast(), dropout=0.0)).train()
    cams, anchors, roots, poses = _scene()
    outs = model(cams, anchors.float(), roots, anchors=anchors)
    loss = sum((o.points - poses).abs().mean() for o in outs)
    loss.backward()
    g = model.decoder.layers[-1].anchor_embed.net[0].weight.grad
    assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0


def test_refiner_anchors_on_the_edges_of_a_prediction():
    torch.manual_seed(0)
    model = _zero_heads(Stage2Model(with_decoder(Stage2Config.fast(), dropout=0.0)))
    cams, anchors, roots, poses = _scene(V=3, P=2)
    # detections per view in shuffled order; the edges say which one belongs to whom
    order = [np.array([1, 0]), np.array([0, 1]), np.array([1, 0])]
    frame = Frame(0, cams, tuple(ViewDetections(anchors[v, order[v]].numpy()) for v in range(3)))
    edges = np.stack([np.argsort(o) for o in order], axis=1)  # (P, V)
    refiner = Stage2Refiner(model)
    pred = SimpleNamespace(poses=poses.numpy(), scores=np.array([0.9, 0.8]), valid=np.ones((2, 15), bool),
                           edges=edges)
    out = refiner(frame, pred)
    want = triangulate(cams, anchors[..., :2], anchors[..., 2]).points.numpy()
    # one layer is the DLT of the anchors, the last one is close to it (the model is untrained)
    assert np.abs(out.poses - want).max() < 20.0 and out.valid.all()
    no_edges = refiner(frame, SimpleNamespace(poses=poses.numpy()))
    assert np.abs(no_edges.poses - want).max() > 50.0  # without edges: no anchors, the prior is refined
    with pytest.raises(DisposeInputError):
        refiner(frame, SimpleNamespace(poses=poses.numpy(), edges=edges[:1]))
