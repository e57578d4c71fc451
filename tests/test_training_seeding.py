"""Seeds: per-step reseeding is a pure function of (seed, step, rank); data rng identical across ranks."""
from __future__ import annotations

import random

import numpy as np
import torch

from dispose.training.seeding import capture_rng_state, restore_rng_state, seed_everything, seed_step, step_rng


def _draw():
    return random.random(), float(np.random.rand()), float(torch.rand(()))


def test_seed_step_is_pure_and_distinct():
    seed_step(925, 3, 0)
    a = _draw()
    _draw()
    seed_step(925, 3, 0)
    assert _draw() == a
    seed_step(925, 3, 1)
    b = _draw()
    seed_step(925, 4, 0)
    c = _draw()
    assert len({a, b, c}) == 3 and all(x != y for x, y in zip(a, b))


def test_step_rng_and_seed_everything():
    assert step_rng(1, 2).integers(1 << 40) == step_rng(1, 2).integers(1 << 40)
    assert step_rng(1, 2).integers(1 << 40) != step_rng(1, 3).integers(1 << 40)
    seed_everything(5)
    a = _draw()
    seed_everything(5)
    assert _draw() == a


def test_capture_restore():
    seed_everything(0)
    state = capture_rng_state()
    a = _draw()
    _draw()
    restore_rng_state(state)
    assert _draw() == a
