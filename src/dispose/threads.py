"""``torch_threads(n)``: run a block with n torch intra-op threads, then restore the previous count.

Per-frame tensors in this project are tiny; on a 2-core machine intra-op threads cost more
than they save, so methods run their frames with one thread without changing the caller's setting.
"""
from __future__ import annotations

from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None):
    """Run a block with ``n`` torch intra-op threads (``None`` or 0: unchanged), restoring the previous count."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        if n:
            torch.set_num_threads(before)
