"""Point sampling (embedding_bag) against grid_sample, and the deformable attention built on it
against a grid_sample reference of the same maths (values and gradients)."""
import pytest
import torch
import torch.nn.functional as F

from dispose.assignment.node_features import ProjectiveDeformableAttention
from dispose.assignment.point_sampling import prepare_point_maps, sample_points


def grid_sample_attention(m, feature_maps, points_norm, query=None):
    """Reference: the attention with torch's grid_sample (projections applied to samples via a ones channel)."""
    V, M, _ = points_norm.shape
    nh, npt, dh, L = m.n_heads, m.n_points, m.d_model // m.n_heads, m.n_levels
    maps = [torch.cat([f, f.new_ones(f.shape[0], 1, *f.shape[2:])], 1) for f in feature_maps]
    affine = [m._level_affine(lvl) for lvl in range(L)]

    def sample(f, pts):  # (V, C, H, W), (V, M, K, 2) in [0, 1] -> (V, C, M, K)
        return F.grid_sample(f, pts * 2 - 1, mode="bilinear", padding_mode="zeros", align_corners=False)

    ref = points_norm[:, :, None]
    q = torch.stack([torch.einsum("vcm,dc->vmd", sample(f, ref)[..., 0], a_in) for f, (a_in, _) in zip(maps, affine)], 2)
    if query is not None:
        q = q + query[:, :, None]
    off = m.sampling_offsets(q).view(V, M, L, nh, npt, 2)
    attn = m.attention_weights(q).view(V, M, L, nh, npt).permute(0, 1, 3, 2, 4).reshape(V, M, nh, L * npt)
    attn = attn.softmax(-1).view(V, M, nh, L, npt)
    out = q.new_zeros(V, M, nh, dh)
    for lvl, (f, (_, a_val)) in enumerate(zip(maps, affine)):
        norm = torch.tensor([f.shape[-1], f.shape[-2]], dtype=off.dtype)
        loc = ref[:, :, None] + off[:, :, lvl] / norm
        smp = sample(f, loc.reshape(V, M, nh * npt, 2)).view(V, -1, M, nh, npt)
        pooled = torch.einsum("vcmhp,vmhp->vmhc", smp, attn[:, :, :, lvl])
        out = out + torch.einsum("vmhc,hdc->vmhd", pooled, a_val.view(nh, dh, -1))
    return m.output_proj(out.reshape(V, M, m.d_model))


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
def test_module_equals_grid_sample_reference(dtype, tol):
    m = _attention(dtype)
    g = torch.Generator().manual_seed(1)
    maps = [torch.randn(4, 16, 9, 11, generator=g).to(dtype), torch.randn(4, 16, 5, 6, generator=g).to(dtype)]
    pts = (torch.rand(4, 10, 2, generator=g) * 1.2 - 0.1).to(dtype)
    q = torch.randn(4, 10, 16, generator=g).to(dtype)
    with torch.no_grad():
        ref = grid_sample_attention(m, maps, pts, q)
        out = m.forward_prepared([prepare_point_maps(f) for f in maps], pts, q)
    assert float((out - ref).abs().max()) < tol * float(ref.abs().max())


def test_module_gradients_equal_grid_sample_reference():
    m = _attention(torch.float64)
    g = torch.Generator().manual_seed(2)
    maps = [torch.randn(2, 16, 7, 8, generator=g, dtype=torch.float64, requires_grad=True) for _ in range(2)]
    pts = (torch.rand(2, 6, 2, generator=g, dtype=torch.float64) * 0.8 + 0.1).requires_grad_()
    grads = []
    for fn in (lambda: grid_sample_attention(m, maps, pts), lambda: m(maps, pts)):
        m.zero_grad()
        loss = (fn() ** 2).sum()
        grads.append(torch.autograd.grad(loss, [pts, *maps, m.sampling_offsets.weight]))
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-9, rtol=1e-7)
