"""Third-party imports that warn about their own internals on import.

torch_geometric scripts some of its modules with ``torch.jit.script``, which torch 2.13 marks deprecated
(a DeprecationWarning) and torch 2.14 warns about on every import (a FutureWarning users see on every
run). The warning concerns torch_geometric, not the caller; it is silenced for that import only.
"""
from __future__ import annotations

import contextlib
import warnings
from typing import Iterator

TORCH_JIT_DEPRECATION = r".*torch\.jit\.script.* is deprecated"  # the message torch 2.13 / 2.14 give


@contextlib.contextmanager
def without_torch_jit_deprecation() -> Iterator[None]:
    """Within the block, torch's "torch.jit.script is deprecated" warnings are not shown (other warnings are)."""
    with warnings.catch_warnings():
        for category in (DeprecationWarning, FutureWarning):
            warnings.filterwarnings("ignore", message=TORCH_JIT_DEPRECATION, category=category)
        yield
