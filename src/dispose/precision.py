"""Inference precision of the learned networks: ``"float32"`` (default) or ``"bfloat16"`` (opt-in).

bfloat16 keeps float32's exponent range (no new overflow) with an 8-bit mantissa. On CPUs
with native bfloat16 dot products (``avx512_bf16``, AMX) and on GPUs its matmuls run 2-3x
faster than float32 (docs/benchmarks.md); elsewhere they are emulated, correct but slow, and a
warning says so. Only network evaluations use it: Sinkhorn projections, the diffusion update
and triangulation stay in float32/float64, and callers keep numerically delicate inputs (a
logit of a cue near 1) in float32 before casting.

:func:`cast_floating` casts the floating tensors of a (nested) result; :func:`call_in_precision`
runs a module with its parameters and buffers cast, without touching the module itself.
"""
from __future__ import annotations

import warnings
from typing import Any

import torch
from torch import nn
from torch.func import functional_call

from dispose.checks import check_choice
from dispose.nested import map_tensors

PRECISIONS = ("float32", "bfloat16")
_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}


def precision_dtype(precision: str, field: str = "precision") -> torch.dtype:
    """The torch dtype of a precision name (one of :data:`PRECISIONS`)."""
    return _DTYPES[check_choice(precision, PRECISIONS, field, "precision")]


def has_native_bfloat16(device: torch.device | str = "cpu") -> bool:
    """Whether bfloat16 matmuls run natively on ``device`` (CPU: oneDNN's avx512_bf16 / AMX check)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        try:  # a private oneDNN query: treat its absence (other builds) as "not native"
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            return False
    return False


def warn_if_emulated(dtype: torch.dtype, device: torch.device | str = "cpu") -> None:
    """Warn (attributed to the caller, so once per call site) when bfloat16 is asked for on a device
    without native support."""
    if dtype == torch.bfloat16 and not has_native_bfloat16(device):
        warnings.warn(f"bfloat16 is emulated on this {torch.device(device).type} (no native bfloat16 matmuls): "
                      "results are correct but much slower than float32; use float32 (--precision float32)",
                      stacklevel=2)


def cast_floating(obj: Any, dtype: torch.dtype) -> Any:
    """``obj`` with every floating tensor cast to ``dtype``: tensors, tuples, NamedTuples, lists,
    dicts and dataclasses (rebuilt, never modified in place); everything else is returned as is."""
    return map_tensors(obj, lambda t: t.to(dtype) if t.is_floating_point() else t)


def cast_state(module: nn.Module, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """The module's parameters and buffers by name, floating ones cast to ``dtype`` (copies)."""
    state = dict(module.named_parameters())
    state.update(module.named_buffers())
    return {k: cast_floating(v.detach(), dtype) for k, v in state.items()}


def call_in_precision(module: nn.Module, state: dict[str, torch.Tensor], *args: Any, **kwargs: Any) -> Any:
    """``module(*args, **kwargs)`` with the parameters and buffers of ``state`` (see :func:`cast_state`)."""
    return functional_call(module, state, args, kwargs, strict=True)
