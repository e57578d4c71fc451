"""Seeds and generator states for reproducible, resumable training.

- :func:`seed_everything`: seed python, numpy (global) and torch once, e.g. before
  building a model.
- :func:`seed_step`: re-seed all three from ``(seed, step, rank)`` before a step,
  so a step's randomness (dropout, augmentation through the global generators)
  does not depend on how the run got there; this is what makes resuming exact.
- :func:`step_rng`: the numpy Generator handed to a batch callable at a step,
  seeded by ``(seed, step)`` only, so all ranks draw the same global batch.
- :func:`capture_rng_state` / :func:`restore_rng_state`: generator states saved in
  every checkpoint.

>>> int(step_rng(925, 3).integers(1000)) == int(step_rng(925, 3).integers(1000))
True
"""
from __future__ import annotations

import random
from typing import Mapping

import numpy as np
import torch

# Distinguishes seed_step's stream from step_rng's for the same (seed, step).
_STEP_STREAM = 1


def seed_everything(seed: int) -> None:
    """Seed python's, numpy's global and torch's (CPU + CUDA) generators."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def seed_step(seed: int, step: int, rank: int) -> None:
    """Seed every global generator from ``(seed, step, rank)``."""
    hi, lo = (int(w) for w in np.random.SeedSequence([seed, step, rank, _STEP_STREAM]).generate_state(2))
    random.seed((hi << 32) | lo)
    np.random.seed(hi)
    torch.manual_seed((hi << 32) | lo)


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The data generator of ``step`` (identical on every rank)."""
    return np.random.default_rng([seed, step])


def capture_rng_state() -> dict:
    """The python, numpy (global) and torch CPU (and CUDA, if initialised) generator states."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: Mapping) -> None:
    """Restore what :func:`capture_rng_state` captured (CUDA only when the device count matches)."""
    if "python" in state:
        random.setstate(state["python"])
    if "numpy" in state:
        np.random.set_state(state["numpy"])
    if "torch" in state:
        torch.set_rng_state(state["torch"])
    cuda = state.get("cuda")
    if cuda is not None and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda)
