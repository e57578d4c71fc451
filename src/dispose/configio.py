"""Typed configs <-> YAML/JSON dicts, for any nested (frozen) dataclass.

Every config in the project is a dataclass of ints, floats, strings, bools,
tuples and nested config dataclasses, defined next to the code that uses it.
:func:`config_to_dict` / :func:`config_from_dict` convert them losslessly, and
:func:`config_from_dict` rejects unknown keys by name so that a typo in a YAML
file is an error, not a silently ignored setting.
"""
from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write_text

T = TypeVar("T")


def config_to_dict(cfg: Any) -> Any:
    """A plain dict (lists for tuples) of a config dataclass, recursively."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (tuple, list)):
        return [config_to_dict(x) for x in cfg]
    return cfg


def config_from_dict(cls: type[T], data: dict, where: str = "config") -> T:
    """Build ``cls`` from ``data``; missing keys take defaults, unknown keys raise."""
    if not isinstance(data, dict):
        raise DisposeInputError(f"expected a mapping for {cls.__name__}, got {type(data).__name__}", field=where)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise DisposeInputError(f"unknown keys {unknown} for {cls.__name__}", field=where,
                                fix=f"valid keys: {sorted(names)}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value, hint = data[f.name], hints[f.name]
        if dataclasses.is_dataclass(hint):
            value = config_from_dict(hint, value, f"{where}.{f.name}")
        elif isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[f.name] = value
    return cls(**kwargs)


def save_config(cfg: Any, path: str | Path) -> None:
    """Write a config as YAML (atomically)."""
    atomic_write_text(path, yaml.safe_dump(config_to_dict(cfg), sort_keys=False))


def load_config(cls: type[T], path: str | Path) -> T:
    """Read a YAML config written by :func:`save_config` (or by hand)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise DisposeInputError(f"cannot read config: {e}", file=path) from None
    try:
        return config_from_dict(cls, data)
    except DisposeInputError as e:
        raise DisposeInputError(str(e), file=path) from None
