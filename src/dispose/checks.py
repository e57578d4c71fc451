"""Shape checks with bound dimension letters.

``check_shape(x, "V N J 2", dims)`` checks that ``x`` has 4 dimensions, the last
of size 2, and binds the letters V, N, J in ``dims`` (a dict shared between
calls), so that a later ``check_shape(y, "V 3 3", dims)`` fails if ``y`` has a
different V. A leading ``*`` accepts any number of batch dimensions.

>>> import torch
>>> dims = {}
>>> check_shape(torch.zeros(5, 3, 3), "V 3 3", dims)
>>> dims["V"]
5
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from dispose.errors import DisposeInputError, ShapeError


def check_shape(x: Any, spec: str, dims: dict[str, int] | None = None, name: str = "tensor") -> None:
    """Raise :class:`ShapeError` unless ``x.shape`` matches ``spec``.

    Args:
        x: an array or tensor with a ``shape`` attribute.
        spec: space-separated tokens: an integer (exact size), a letter (bound in
            ``dims``), or a leading ``*`` for any number of batch dimensions.
        dims: letter -> size bindings shared across calls; updated in place.
        name: the argument's name, shown in the message.
    """
    dims = {} if dims is None else dims
    shape = tuple(int(s) for s in x.shape)
    tokens = spec.split()
    if tokens and tokens[0] == "*":
        tokens = tokens[1:]
        if len(shape) < len(tokens):
            raise ShapeError(f"{name} must have at least {len(tokens)} dims ({spec}), got shape {shape}")
        shape = shape[len(shape) - len(tokens):]
    elif len(shape) != len(tokens):
        raise ShapeError(f"{name} must have shape ({spec}), got {tuple(x.shape)}")
    for tok, size in zip(tokens, shape):
        if tok.isdigit():
            if size != int(tok):
                raise ShapeError(f"{name} must have shape ({spec}), got {tuple(x.shape)}")
        else:
            bound = dims.setdefault(tok, size)
            if bound != size:
                raise ShapeError(
                    f"{name} has {tok}={size} but {tok}={bound} elsewhere (shape ({spec}), got {tuple(x.shape)})")


def first_text_or_bool(value: Any) -> tuple[int, Any] | None:
    """``(position, item)`` of the first text or boolean in ``value`` (a number or (nested) lists and tuples of
    them, positions counted in reading order), else None: numpy would take "12.5" and True as numbers, while a
    quoted value in a number field is a damaged export more often than not."""
    if isinstance(value, list) and {int, float}.issuperset(map(type, value)):
        return None  # the common case, a flat list of numbers, at C speed (COCO / OpenPose files hold millions)
    stack, position = [value], 0
    while stack:
        item = stack.pop()
        if isinstance(item, (list, tuple)):
            stack.extend(reversed(item))
        elif isinstance(item, (str, bool)):
            return position, item
        else:
            position += 1
    return None


def number_array(raw: Any, file: Any, field: str, fix: str) -> np.ndarray:
    """A file's list of numbers (nested lists allowed) as a flat float64 array; a quoted number or a boolean
    (:func:`first_text_or_bool`), or anything numpy cannot read as numbers, is a :class:`DisposeInputError`
    naming ``file`` and ``field``, with ``fix``."""
    odd = first_text_or_bool(raw) if isinstance(raw, list) else None
    if odd is not None:  # numpy would read "12.5" as a number: a quoted value in a number field is refused
        raise DisposeInputError(f"keypoint value {odd[0]} is {odd[1]!r:.20}, not a number", file=file, field=field,
                                fix=f"{fix} (unquoted)")
    try:
        return np.asarray(raw, dtype=np.float64).ravel()
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer beyond any float (10**400)
        raise DisposeInputError("keypoints are not numbers", file=file, field=field, fix=fix) from None


def check_equal_fields(name_a: str, value_a: Any, name_b: str, value_b: Any, fix: str) -> None:
    """Raise :class:`DisposeInputError` naming field ``name_a`` when two config fields that must agree differ."""
    if value_a != value_b:
        raise DisposeInputError(f"{name_a}={value_a} but {name_b}={value_b}", field=name_a, fix=fix)


def check_choice(value: Any, allowed: Sequence[Any], field: str, what: str | None = None) -> Any:
    """``value`` if it is one of ``allowed``, else a :class:`DisposeInputError` naming ``field`` and the valid
    values (message ``unknown <what> <value>``; ``what`` defaults to the field name)."""
    if value not in allowed:
        raise DisposeInputError(f"unknown {what or field} {value!r}", field=field, fix=f"use one of {list(allowed)}")
    return value


@dataclass(frozen=True)
class Range:
    """An interval of valid finite values for :func:`check_real`; None = unbounded, ``*_open`` excludes the bound."""

    low: float | None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, x: float) -> bool:
        return math.isfinite(x) and (self.low is None or x > self.low or (x == self.low and not self.low_open)) \
            and (self.high is None or x < self.high or (x == self.high and not self.high_open))

    def __str__(self) -> str:
        lo = "(-inf" if self.low is None else f"{'(' if self.low_open else '['}{self.low:g}"
        hi = "inf)" if self.high is None else f"{self.high:g}{')' if self.high_open else ']'}"
        return f"{lo}, {hi}"


def is_integer(value: object) -> bool:
    """An int or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_integer(value: object, name: str, low: int, high: int | None, fix: str) -> None:
    """Refuse ``value`` unless it is an integer in [low, high] (``high`` None: no upper bound), naming ``name``."""
    if not is_integer(value) or value < low or (high is not None and value > high):
        rng = f">= {low}" if high is None else f"in {low}..{high}"
        raise DisposeInputError(f"{name} must be an integer {rng}, got {value!r}", field=name, fix=fix)


def check_real(value: object, name: str, valid: Range, fix: str) -> None:
    """Refuse ``value`` unless it is a real number (not a bool) in ``valid``, naming ``name``."""
    real = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not (real and value in valid):
        raise DisposeInputError(f"{name} must be a finite number in {valid}, got {value!r}", field=name, fix=fix)
