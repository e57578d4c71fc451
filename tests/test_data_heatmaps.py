"""Gaussian heatmap rendering: peak location/value, max over people, candidate lists, batching."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.data.heatmaps import HeatmapConfig, heatmap_size, render_heatmaps, render_heatmaps_views
from dispose.errors import DisposeInputError


def test_defaults_follow_the_release():
    assert HeatmapConfig() == HeatmapConfig(stride=4, sigma=3.0)
    assert heatmap_size((1032, 776), 4) == (258, 194)
    assert heatmap_size((1030, 777), 4) == (258, 195)


@settings(max_examples=30, deadline=None)
@given(x=st.integers(0, 63), y=st.integers(0, 47), score=st.floats(0.05, 1.0))
def test_peak_location_and_value(x, y, score):
    pts = np.zeros((1, 2, 3))
    pts[0, 1] = (4.0 * x, 4.0 * y, score)  # joint 0 missing (score 0)
    hm = render_heatmaps(pts, image_size=(256, 192), dtype=torch.float64)
    assert hm.shape == (2, 48, 64)
    assert float(hm[0].abs().max()) == 0.0
    flat = int(hm[1].argmax())
    assert (flat % 64, flat // 64) == (x, y)
    assert float(hm[1].max()) == pytest.approx(score, abs=1e-12)


def test_gaussian_profile_and_max_over_people():
    sigma = 2.0
    pts = np.array([[[40.0, 40.0, 1.0]], [[44.0, 40.0, 0.5]]])  # second person one heatmap px to the right
    hm = render_heatmaps(pts, (128, 96), stride=4, sigma=sigma, dtype=torch.float64)[0]
    gx = lambda d: np.exp(-d ** 2 / (2 * sigma ** 2))  # noqa: E731
    for col in range(6, 16):
        expected = max(gx(col - 10), 0.5 * gx(col - 11))
        assert float(hm[10, col]) == pytest.approx(expected, rel=1e-9)
    assert float(hm[12, 10]) == pytest.approx(gx(2.0), rel=1e-9)
    # sub-pixel centre: the two neighbours of x = 10.5 heatmap px are equal
    sub = render_heatmaps(np.array([[[42.0, 40.0, 1.0]]]), (128, 96), dtype=torch.float64)[0]
    assert float(sub[10, 10]) == pytest.approx(float(sub[10, 11]))


def test_candidate_lists_equal_people_form():
    cands = [np.array([[10.0, 10.0, 0.9], [60.0, 30.0, 0.4]]), np.zeros((0, 3)), np.array([[20.0, 50.0, 0.7]])]
    people = np.zeros((2, 3, 3))
    people[0, 0], people[1, 0], people[0, 2] = cands[0][0], cands[0][1], cands[2][0]
    a = render_heatmaps(cands, (80, 64))
    b = render_heatmaps(people, (80, 64))
    assert a.shape == (3, 16, 20) and torch.allclose(a, b)
    assert float(a[1].max()) == 0.0


def test_views_batch_and_errors():
    v0 = np.array([[[8.0, 8.0, 1.0]]])
    v1 = np.array([[[16.0, 4.0, 0.3]], [[0.0, 0.0, 0.0]]])
    out = render_heatmaps_views([v0, v1], (32, 24))
    assert out.shape == (2, 1, 6, 8)
    assert torch.allclose(out[1], render_heatmaps(v1, (32, 24)))
    with pytest.raises(DisposeInputError, match="different heatmap sizes"):
        render_heatmaps_views([v0, v1], [(32, 24), (64, 24)])
    with pytest.raises(DisposeInputError, match="NaN"):
        render_heatmaps(np.full((1, 1, 3), np.nan), (32, 24))
    with pytest.raises(DisposeInputError, match=r"\(N, J, 3\)"):
        render_heatmaps(np.zeros((4, 3)), (32, 24))
    with pytest.raises(DisposeInputError, match="positive"):
        render_heatmaps(v0, (32, 24), sigma=0.0)
