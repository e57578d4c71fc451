"""Tests of the geometric hyperedge cue (release formula and worked examples)."""
from __future__ import annotations

import math

import torch

from dispose.assignment.cues import CueConfig, cue_normalizer, edge_cues, geometric_cue


def test_worked_examples_v5_10px():
    z = geometric_cue(torch.tensor([100.0, 100.0], dtype=torch.float64), torch.tensor([2, 3]), num_views=5)
    assert abs(float(z[0]) - math.exp(-1.0)) < 1e-12 and round(float(z[0]), 2) == 0.37
    assert abs(float(z[1]) - math.exp(-1.0 / 16)) < 1e-12 and round(float(z[1]), 2) == 0.94


def test_normalizer_uses_rig_size():
    assert cue_normalizer(torch.tensor([1, 2, 3, 4, 5]), 5).tolist() == [1.0, 1.0, 16.0, 81.0, 256.0]
    assert cue_normalizer(torch.tensor([3]), 3).tolist() == [4.0]
    nu = cue_normalizer(torch.tensor([31]), 31)  # 30^30, finite in float64
    assert torch.isfinite(nu).all() and float(nu) > 1e44


def test_edge_cues_singletons_and_limits():
    d = torch.tensor([0.0, 5000.0, float("inf"), 0.0], dtype=torch.float32)
    z = edge_cues(d, torch.tensor([1, 2, 2, 3]), torch.tensor([1, 2, 2, 3]), 5, CueConfig())
    assert z.dtype == torch.float32
    assert z.tolist()[0] == torch.tensor(0.3).item() and float(z[2]) == 0.0 and float(z[3]) == 1.0
    assert abs(float(z[1]) - math.exp(-50.0)) < 1e-20
    z31 = geometric_cue(torch.tensor([1e6], dtype=torch.float32), torch.tensor([31]), 31)
    assert float(z31) == 1.0  # huge nu, no overflow to nan


def test_cue_decreases_with_error_and_lambda():
    d = torch.linspace(0, 4096, 20, dtype=torch.float64)
    m = torch.full((20,), 2)
    z = geometric_cue(d, m, 5)
    assert bool((z[1:] < z[:-1]).all()) and bool(((z > 0) & (z <= 1)).all())
    assert bool((geometric_cue(d, m, 5, lam=0.02)[1:] < z[1:]).all())
