"""Stage II hypergraph pose decoder."""

import pytest
import torch
from torch import nn

from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, triangulate
from dispose.regression.blocks import masked_softmax
from dispose.regression.decoder import DecoderConfig, HypergraphPoseDecoder
from dispose.regression.losses import Stage2Targets, stack_slots, stage2_losses
from dispose.regression.prior import place_prior
from ring_rigs import ring_cams


def _ring(V, size=(640, 480)):
    return ring_cams(V, 600.0, size)


def _maps(V, d=64, gen=None):
    return [torch.randn(V, d, 24 // 2 ** lv, 32 // 2 ** lv, generator=gen) for lv in range(3)]


def _roots(P, gen=None):
    xy = (torch.rand(P, 2, generator=gen) - 0.5) * 1600
    return torch.cat([xy, torch.full((P, 1), 900.0)], -1)


@pytest.fixture(scope="module")
def decoder():
    torch.manual_seed(0)
    return HypergraphPoseDecoder(DecoderConfig.small()).eval()


def test_shapes_for_any_number_of_views_and_people(decoder):
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        # every V in 2..6 and every P in 1..5, with one set of weights
        for V, P in [(2, 1), (3, 5), (4, 2), (5, 4), (6, 3), (2, 5), (6, 1)]:
            outs = decoder(_ring(V), _maps(V, gen=gen), _roots(P, gen))
            assert len(outs) == decoder.cfg.num_layers
            o = outs[-1]
            assert o.points.shape == (P, 15, 3) and o.residual.shape == (P, 15)
            assert o.reprojected.shape == o.refined_uv.shape == (V, P, 15, 2)
            assert o.view_valid.shape == o.weights.shape == o.reprojected_valid.shape == (V, P, 15)
            assert torch.isfinite(o.points).all() and torch.isfinite(o.reprojected).all()
            assert o.triangulated.all()  # every joint is seen by >= 2 ring cameras


def test_zero_offsets_reproduce_the_input_triangulation(decoder):
    dec = HypergraphPoseDecoder(DecoderConfig.small()).eval()
    dec.load_state_dict(decoder.state_dict())
    for layer in dec.layers:
        nn.init.zeros_(layer.head.offset.weight)
        nn.init.zeros_(layer.head.offset.bias)
    cams, roots = _ring(4), _roots(3)
    with torch.no_grad():
        outs = dec(cams, _maps(4), roots)
    prior = place_prior(roots.double())
    for o in outs:
        assert torch.allclose(o.points, prior, atol=1e-6)
        assert torch.allclose(o.refined_uv, cams.project(prior)[0])
        assert o.residual.max() < 1e-6


class _FixedHead(nn.Module):
    def __init__(self, offset, logit):
        super().__init__()
        self.offset, self.logit = offset, logit

    def forward(self, x, scale):
        return self.offset, self.logit


def test_geometry_update_is_weighted_triangulation_of_refined_points(decoder):
    dec = HypergraphPoseDecoder(DecoderConfig.small()).eval()
    dec.load_state_dict(decoder.state_dict())
    V, P = 5, 2
    gen = torch.Generator().manual_seed(3)
    offset = torch.randn(V, P, 15, 2, generator=gen) * 5
    logit = torch.randn(V, P, 15, generator=gen)
    dec.layers[0].head = _FixedHead(offset, logit)
    cams, roots = _ring(V), _roots(P, gen)
    with torch.no_grad():
        out = dec(cams, _maps(V), roots)[0]
    X0 = place_prior(roots.double())
    uv, _ = cams.project(X0)
    w = masked_softmax(logit.double(), out.view_valid, dim=0)
    assert torch.allclose(out.weights.double(), w, atol=1e-6)
    ref = triangulate(cams, uv + offset.double(), out.weights.double())
    assert torch.allclose(out.points, ref.points, atol=1e-6)
    assert torch.allclose(out.residual, ref.residual, atol=1e-9)
    assert torch.allclose(out.reprojected, cams.project(ref.points)[0], atol=1e-6)


def test_joints_seen_by_one_view_keep_their_position_and_invalid_slots_are_masked(decoder):
    cams = _ring(2)
    # turn camera 1 away from the scene: it sees nothing
    flip = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=torch.float64))
    R = cams.R.clone()
    R[1] = flip @ R[1]
    t = cams.t.clone()
    t[1] = flip @ t[1]
    cams = Cameras(K=cams.K, R=R, t=t, dist=cams.dist, image_size=cams.image_size)
    roots = _roots(3)
    valid = torch.tensor([True, True, False])
    with torch.no_grad():
        outs = decoder(cams, _maps(2), roots, valid)
    prior = place_prior(roots.double())
    for o in outs:
        assert not o.triangulated.any() and not o.view_valid[1].any() and not o.view_valid[:, 2].any()
        assert torch.allclose(o.points[:2], prior[:2])
        assert torch.isfinite(o.points).all()


def test_gradients_are_finite_through_losses():
    torch.manual_seed(1)
    dec = HypergraphPoseDecoder(DecoderConfig.small()).train()
    V, P = 3, 2
    cams, roots = _ring(V), _roots(P)
    maps = [m.requires_grad_() for m in _maps(V)]
    outs = dec(cams, maps, roots)
    gt = place_prior(roots.double()) + torch.randn(P, 15, 3, dtype=torch.float64) * 40
    uv, _ = cams.project(gt)
    pseudo_2d = torch.cat([uv, torch.full((V, P, 15, 1), 0.9, dtype=torch.float64)], -1).float()
    targets = Stage2Targets(pseudo_2d=pseudo_2d[None], image_size=cams.image_size,
                            person_valid=torch.ones(P, dtype=torch.bool),
                            pseudo_3d=torch.cat([gt, torch.ones(P, 15, 1, dtype=torch.float64)], -1).float())
    loss = stage2_losses(stack_slots([outs]), targets)
    assert torch.isfinite(loss.total) and loss.total > 0
    loss.total.backward()
    grads = [p.grad for p in dec.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert dec.layers[0].head.offset.weight.grad.abs().sum() > 0
    assert all(torch.isfinite(m.grad).all() for m in maps)


def test_bad_inputs_are_reported(decoder):
    with pytest.raises(DisposeInputError):
        decoder(_ring(2), _maps(2), _roots(11))
    with pytest.raises(DisposeInputError):
        decoder(_ring(2), _maps(2)[:2], _roots(1))
    with pytest.raises(DisposeInputError):
        decoder(_ring(2), _maps(3), _roots(1))
    with pytest.raises(DisposeInputError):
        DecoderConfig(num_layers=3)


def test_residual_gradient_is_finite_for_exactly_consistent_views(decoder):
    dec = HypergraphPoseDecoder(DecoderConfig.small()).eval()
    dec.load_state_dict(decoder.state_dict())
    for layer in dec.layers:
        nn.init.zeros_(layer.head.offset.weight)
        nn.init.zeros_(layer.head.offset.bias)
    outs = dec(_ring(3), _maps(3), _roots(2))
    sum(o.residual.sum() for o in outs).backward()
    grads = [p.grad for p in dec.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_forward_batch_equals_each_frame_alone(decoder):
    """B frames of one rig, padded to P slots with invalid ones: each frame's slots as if decoded alone."""
    gen = torch.Generator().manual_seed(5)
    V, P, counts = 3, 3, (3, 1, 2)
    cams = _ring(V)
    maps = [_maps(V, gen=gen) for _ in counts]
    roots = [_roots(n, gen) for n in counts]
    pad = torch.zeros(len(counts), P, 3)
    valid = torch.zeros(len(counts), P, dtype=torch.bool)
    for b, r in enumerate(roots):
        pad[b, :len(r)], valid[b, :len(r)] = r, True
    batched_maps = [torch.cat([m[lv] for m in maps]) for lv in range(3)]
    with torch.no_grad():
        outs = decoder.forward_batch(cams, batched_maps, pad, valid)
        for b, n in enumerate(counts):
            alone = decoder(cams, maps[b], roots[b])
            for t, (o, a) in enumerate(zip(outs, alone)):
                rows = slice(b * P, b * P + n)
                assert torch.allclose(o.points[rows], a.points, atol=1e-3), (b, t)
                assert torch.allclose(o.weights[:, rows], a.weights, atol=1e-5)
                assert torch.equal(o.view_valid[:, rows], a.view_valid)
        assert not outs[-1].view_valid[:, 1 * P + 1:2 * P].any()  # padding slots are never used
