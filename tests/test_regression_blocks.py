"""Decoder building blocks; the prepared-map deformable attention vs ProjectiveDeformableAttention and grid_sample."""
import pytest
import torch
import torch.nn.functional as F

from dispose.assignment.node_features import ProjectiveDeformableAttention
from dispose.regression.blocks import (GeometricFeedback, HypergraphBlock, deformable_attention, masked_softmax,
                                       prepare_point_maps, sample_points, sinusoidal_embedding)
from dispose.regression.hypergraphs import person_part_incidence


def test_masked_softmax_restricts_and_handles_empty_columns():
    logits = torch.tensor([[1.0, 5.0], [2.0, 0.0], [3.0, -1.0]], requires_grad=True)
    mask = torch.tensor([[True, False], [True, False], [False, False]])
    w = masked_softmax(logits, mask, dim=0)
    ref = torch.softmax(torch.tensor([1.0, 2.0]), 0)
    assert torch.allclose(w[:2, 0], ref) and w[2, 0] == 0
    assert torch.equal(w[:, 1], torch.zeros(3))
    w.sum().backward()
    assert torch.isfinite(logits.grad).all()


def test_sinusoidal_embedding_distinguishes_counts():
    e = sinusoidal_embedding(torch.arange(7), 16)
    assert e.shape == (7, 16)
    assert torch.cdist(e, e).add(torch.eye(7) * 10).min() > 0.1


def test_rezero_blocks_are_identity_at_init():
    x = torch.randn(2 * 15, 32)
    g = person_part_incidence(torch.ones(2, 15, dtype=torch.bool))
    block = HypergraphBlock(32, "edge", 4, 0.0)
    assert torch.equal(block(x, g, torch.randn(g.num_edges, 32)), x)
    fb = GeometricFeedback(32, 16, 8, 0.0)
    out = fb(torch.randn(2, 15, 32), torch.rand(2, 15, 3), torch.zeros(2, 15), torch.full((2, 15), 3))
    assert out.shape == (2, 15, 32)


# ----------------------------------------------------------------------------- prepared-map deformable attention

def _attention(dtype):
    torch.manual_seed(0)
    m = ProjectiveDeformableAttention(16, 2, 4, 3).to(dtype)
    with torch.no_grad():
        for p in m.parameters():
            p.normal_(std=0.3)  # non-trivial offsets and attention weights
    return m


def test_sample_points_is_grid_sample_pooled():
    g = torch.Generator().manual_seed(0)
    fmap = torch.randn(3, 5, 6, 7, dtype=torch.float64, generator=g)
    pts = torch.rand(3, 4, 6, 2, dtype=torch.float64, generator=g) * 1.6 - 0.3  # some outside the map
    w = torch.rand(3, 4, 6, dtype=torch.float64, generator=g)
    ref = F.grid_sample(fmap, pts * 2 - 1, mode="bilinear", padding_mode="zeros", align_corners=False)
    ones = F.grid_sample(torch.ones_like(fmap[:, :1]), pts * 2 - 1, align_corners=False)
    ref = (torch.cat([ref, ones], 1) * w[:, None]).sum(-1).transpose(1, 2)  # (3, 4, C + 1)
    out = sample_points(prepare_point_maps(fmap.contiguous(memory_format=torch.channels_last)), pts, w)
    assert torch.allclose(out, ref, atol=1e-12)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-4)])
def test_deformable_attention_equals_the_module(dtype, tol):
    m = _attention(dtype)
    g = torch.Generator().manual_seed(1)
    maps = [torch.randn(4, 16, 9, 11, generator=g).to(dtype), torch.randn(4, 16, 5, 6, generator=g).to(dtype)]
    pts = (torch.rand(4, 10, 2, generator=g) * 1.2 - 0.1).to(dtype)
    q = torch.randn(4, 10, 16, generator=g).to(dtype)
    with torch.no_grad():
        ref = m(maps, pts, q)
        out = deformable_attention(m, [prepare_point_maps(f) for f in maps], pts, q)
    assert float((out - ref).abs().max()) < tol * float(ref.abs().max())


def test_deformable_attention_gradients_equal_the_module():
    m = _attention(torch.float64)
    g = torch.Generator().manual_seed(2)
    maps = [torch.randn(2, 16, 7, 8, generator=g, dtype=torch.float64, requires_grad=True) for _ in range(2)]
    pts = (torch.rand(2, 6, 2, generator=g, dtype=torch.float64) * 0.8 + 0.1).requires_grad_()
    grads = []
    for fn in (lambda: m(maps, pts), lambda: deformable_attention(m, [prepare_point_maps(f) for f in maps], pts)):
        m.zero_grad()
        loss = (fn() ** 2).sum()
        grads.append(torch.autograd.grad(loss, [pts, *maps, m.sampling_offsets.weight]))
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-9, rtol=1e-7)
