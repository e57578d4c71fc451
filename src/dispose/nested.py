"""``map_tensors``: apply a function to every tensor of a nested structure (batches, caches, results).

Containers are rebuilt, never modified in place: tensors, NamedTuples, tuples, lists, dicts and
dataclasses (their ``init`` fields, through ``dataclasses.replace``).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import torch


def map_tensors(obj: Any, fn: Callable[[torch.Tensor], Any],
                objects: Callable[[Any], Any] | None = None) -> Any:
    """``obj`` with ``fn`` applied to each of its tensors.

    ``objects``, when given, maps any other object with a callable ``.to`` (e.g. :class:`Cameras`,
    checked before the dataclass rule); everything else is returned as is.
    """
    if isinstance(obj, torch.Tensor):
        return fn(obj)
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):  # NamedTuple
        return type(obj)(*(map_tensors(x, fn, objects) for x in obj))
    if isinstance(obj, (tuple, list)):
        return type(obj)(map_tensors(x, fn, objects) for x in obj)
    if isinstance(obj, dict):
        return {k: map_tensors(v, fn, objects) for k, v in obj.items()}
    if isinstance(obj, type):
        return obj
    if objects is not None and callable(getattr(obj, "to", None)):
        return objects(obj)
    if dataclasses.is_dataclass(obj):
        return dataclasses.replace(obj, **{f.name: map_tensors(getattr(obj, f.name), fn, objects)
                                           for f in dataclasses.fields(obj) if f.init})
    return obj
