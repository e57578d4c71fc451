"""The one heatmap renderer: peak location/value, pixel-centre convention, sum over people (clamped),
invalid people and missing joints, against the per-pixel formula."""
from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.data.heatmaps import render_heatmaps
from dispose.errors import DisposeInputError


def direct(poses, valid, size, stride, sigma):
    """Oracle: every heatmap pixel from the formula, one by one."""
    V, N, J, _ = poses.shape
    W, H = size
    out = torch.zeros(V, J, H, W, dtype=torch.float64)
    for v in range(V):
        for j in range(J):
            for y in range(H):
                for x in range(W):
                    total = 0.0
                    for n in range(N):
                        px, py, s = (float(t) for t in poses[v, n, j])
                        if not valid[v, n]:
                            continue
                        cx, cy = (px + 0.5) / stride - 0.5, (py + 0.5) / stride - 0.5
                        d2 = (x - cx) ** 2 + (y - cy) ** 2
                        total += min(max(s, 0.0), 1.0) * math.exp(-d2 / (2 * sigma**2))
                    out[v, j, y, x] = min(total, 1.0)
    return out


def test_equals_the_per_pixel_formula():
    g = torch.Generator().manual_seed(0)
    poses = torch.rand(2, 3, 2, 3, generator=g, dtype=torch.float64) * torch.tensor([40.0, 30.0, 1.3])
    valid = torch.tensor([[True, True, False], [True, False, True]])
    got = render_heatmaps(poses, valid, (10, 8), stride=4.0, sigma=1.5)
    torch.testing.assert_close(got, direct(poses, valid, (10, 8), 4.0, 1.5), atol=1e-12, rtol=0)


@settings(max_examples=30, deadline=None)
@given(x=st.integers(0, 31), y=st.integers(0, 23), score=st.floats(0.05, 1.0))
def test_peak_location_and_value(x, y, score):
    """A keypoint at image px (x + 0.5) * stride - 0.5 peaks at heatmap px (x, y) with its score."""
    stride = 4.0
    poses = torch.zeros(1, 1, 2, 3, dtype=torch.float64)
    poses[0, 0, 1] = torch.tensor([(x + 0.5) * stride - 0.5, (y + 0.5) * stride - 0.5, score], dtype=torch.float64)
    hm = render_heatmaps(poses, torch.tensor([[True]]), (32, 24), stride=stride, sigma=2.0)
    assert hm.shape == (1, 2, 24, 32)
    assert float(hm[0, 0].abs().max()) == 0.0  # the missing joint (score 0) draws nothing
    flat = int(hm[0, 1].argmax())
    assert (flat % 32, flat // 32) == (x, y)
    assert float(hm[0, 1].max()) == pytest.approx(score, abs=1e-12)


def test_people_add_and_clamp_at_one_invalid_people_draw_nothing():
    poses = torch.zeros(1, 3, 1, 3)
    poses[0, :, 0] = torch.tensor([[41.5, 21.5, 0.7], [41.5, 21.5, 0.6], [81.5, 61.5, 0.9]])
    hm = render_heatmaps(poses, torch.tensor([[True, True, False]]), (32, 24), stride=4.0, sigma=2.0)
    assert float(hm[0, 0, 5, 10]) == 1.0  # 0.7 + 0.6 clamped
    assert float(hm[0, 0, 15, 20]) < 1e-6  # the invalid person
    one = render_heatmaps(poses[:, :1], torch.tensor([[True]]), (32, 24), stride=4.0, sigma=2.0)
    assert float(one[0, 0, 5, 10]) == pytest.approx(0.7)
    assert hm.dtype == torch.float32


def test_bad_shape_names_the_field():
    with pytest.raises(DisposeInputError, match="poses"):
        render_heatmaps(torch.zeros(2, 15, 3), torch.ones(2, 2, dtype=torch.bool), (8, 8), 4.0, 2.0)
