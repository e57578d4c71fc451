"""Shared fixtures: the real data root, seeded RNGs, a small synthetic rig."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dispose.data.paths import default_data_root

torch.set_num_threads(2)


@pytest.fixture(scope="session")
def data_root():
    root = default_data_root()
    if not root.is_dir():
        pytest.skip(f"real data not found at {root} (set DISPOSE_DATA)")
    return root


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a module (<= the suite's 2): small graphs gain nothing from more, and on a
    loaded 2-core machine two OpenMP threads per process can make these tests 20x slower.
    Use with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def ring_cameras():
    """Five cameras on a 4 m ring, 1.5 m high, looking at (0, 0, 1 m); 1000x800 px, f = 1000 px."""
    from ring_rigs import ring_cams
    return ring_cams(5)
