"""Typed configs <-> YAML/JSON dicts, for any nested (frozen) dataclass.

Every config in the project is a dataclass of ints, floats, strings, bools,
tuples and nested config dataclasses, defined next to the code that uses it.
:func:`config_to_dict` / :func:`config_from_dict` convert them losslessly, and
:func:`config_from_dict` rejects unknown keys and values of the wrong type by their
key path, so that a typo in a YAML file is an error, not a silently ignored setting
or a traceback from deep inside training.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import re
import types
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


def changed_keys(before: Any, after: Any, where: str = "", missing: Any = None,
                 stored_order: bool = False) -> list[tuple[str, Any, Any]]:
    """``(dotted key path, before, after)`` of every leaf that differs between two config dicts.

    A key that one side lacks reads as ``missing``. Keys come sorted, or with ``stored_order`` in
    ``before``'s order followed by the keys only ``after`` has (so that an error names the first
    stored setting that differs).
    """
    if isinstance(before, dict) and isinstance(after, dict):
        keys = (list(before) + [k for k in after if k not in before] if stored_order
                else sorted(set(before) | set(after), key=str))
        out = []
        for k in keys:
            out += changed_keys(before.get(k, missing), after.get(k, missing), f"{where}.{k}" if where else str(k),
                                missing, stored_order)
        return out
    return [] if before == after else [(where, before, after)]


# The optional classmethod of a config class that names keys belonging to another config:
# ``{dotted key path below it: (what the key is, the fix)}``, e.g. a Stage II key in a Stage I run config.
OTHER_KEYS_METHOD = "other_config_keys"
# a config class's ``RETIRED_KEYS``: names of fields it no longer has (nothing read them) that files written
# before may still hold; :func:`config_from_dict` drops them instead of refusing those files
RETIRED_KEYS_ATTR = "RETIRED_KEYS"


def _other_keys(cls: type) -> dict[str, tuple[str, str]]:
    method = getattr(cls, OTHER_KEYS_METHOD, None)
    return dict(method()) if callable(method) else {}


def config_from_dict(cls: type[T], data: dict, where: str = "", file: str | Path | None = None,
                     other_keys: dict[str, tuple[str, str]] | None = None) -> T:
    """Build ``cls`` from ``data``; missing keys take defaults, unknown keys and wrong types raise.

    Every value is checked against its field's annotation (int, float, bool, str, Literal, Optional,
    tuples / lists of those, nested config dataclasses): ints are accepted (and converted) for floats and
    lists for tuples, but a bool is no int and an int no bool. Errors name ``file`` and the key path
    (``where`` is the path of ``data`` itself, e.g. ``"train"``). An unknown key that ``other_keys``
    (default: ``cls.other_config_keys()``, when the class has it) names as another config's is called so;
    the class's ``RETIRED_KEYS`` (fields it no longer has) are dropped.
    """
    if not isinstance(data, dict):
        raise DisposeInputError(f"expected a mapping for {cls.__name__}, got {data!r}", file=file,
                                field=where or None, fix="write `key: value` lines")
    other_keys = _other_keys(cls) if other_keys is None else other_keys
    prefix = f"{where}." if where else ""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    retired = set(getattr(cls, RETIRED_KEYS_ATTR, ()))
    data = {k: v for k, v in data.items() if k not in retired}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        _refuse_unknown(cls, unknown, sorted(fields), prefix, file, other_keys)
    kwargs = {}
    for name, value in data.items():
        path, hint = prefix + name, hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = config_from_dict(hint, value, path, file, other_keys)
            continue
        try:
            kwargs[name] = _typed(value, hint)
        except _Mismatch as e:
            default = fields[name].default  # the example of the fix (YAML flow syntax = JSON)
            example = "" if default is dataclasses.MISSING else f", e.g. {name}: {json.dumps(default, default=str)}"
            raise DisposeInputError(f"expected {_describe(hint)}, got {value!r}{e.detail}", file=file, field=path,
                                    fix=f"write {_describe(hint)}{example}") from None
    try:
        return cls(**kwargs)
    except DisposeInputError as e:  # a __post_init__ check: add the file it came from
        if file is None or e.file is not None:
            raise
        out = DisposeInputError(str(e), file=file)
        out.field, out.fix = e.field, e.fix
        raise out from None


def _refuse_unknown(cls: type, unknown: list, fields: list[str], prefix: str, file, other_keys: dict) -> None:
    """The error for the ``unknown`` keys of ``cls``: another config's key (``other_keys``) is named as
    such, else the closest valid key is suggested."""
    foreign = next((f"{prefix}{k}" for k in unknown if f"{prefix}{k}" in other_keys), None)
    named = foreign[len(prefix):] if foreign is not None else str(unknown[0])  # the key the message is about
    close = difflib.get_close_matches(named, fields, n=1)
    guess = f"did you mean {close[0]!r}? " if close else ""
    message, fix = f"unknown key(s) {unknown} for {cls.__name__}", f"{guess}valid keys: {fields}"
    if foreign is not None:
        what, how = other_keys[foreign]
        message += f": '{foreign}' is {what}"
        fix = f"{how}; {'or ' + guess if guess else ''}valid keys here: {fields}"
    raise DisposeInputError(message, file=file, field=", ".join(f"{prefix}{k}" for k in unknown), fix=fix)


class _Mismatch(Exception):
    """A value does not fit an annotation (``detail``: where inside it, e.g. " (item 2)")."""

    def __init__(self, detail: str = ""):
        super().__init__(detail)
        self.detail = detail


# PyYAML (YAML 1.1) reads 1e-4 (no dot) as a string; accept it for float fields.
_EXPONENT_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _typed(value: Any, hint: Any) -> Any:
    """``value`` as annotation ``hint`` (int -> float, list -> tuple), or raise :class:`_Mismatch`."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in (a for a in args if a is not type(None)):
            try:
                return _typed(value, arg)
            except _Mismatch:
                pass
        raise _Mismatch()
    if origin is typing.Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
        raise _Mismatch()
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise _Mismatch()
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise _Mismatch(f" ({len(value)} given)")
            items = list(zip(value, args))
        else:
            items = [(v, args[0] if args else Any) for v in value]
        out = []
        for i, (v, arg) in enumerate(items):
            try:
                out.append(_typed(v, arg))
            except _Mismatch:
                raise _Mismatch(f" (item {i}: {v!r})") from None
        return tuple(out) if origin is tuple else out
    if hint is float:
        if isinstance(value, str) and _EXPONENT_FLOAT.fullmatch(value):
            return float(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise _Mismatch()
    if hint in (int, bool, str):
        if type(value) is not hint:  # not isinstance: True is an int to Python, not to a config
            raise _Mismatch()
        return value
    if dataclasses.is_dataclass(hint):
        raise _Mismatch()  # a dataclass inside a tuple / union: not a config shape
    return value  # other annotations (dict, Any, ...) are not checked


_NAMES = {int: ("an integer", "integers"), float: ("a number", "numbers"), bool: ("true or false", "true/false"),
          str: ("a string", "strings")}


def _describe(hint: Any, plural: bool = False) -> str:
    """What annotation ``hint`` asks for, in words ("a list of 2 numbers")."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a, plural) for a in args)
    if origin is typing.Literal:
        return f"one of {list(args)}"
    if origin in (tuple, list):
        head = "lists" if plural else "a list"
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(set(args)) > 1:
                return f"{head} [{', '.join(_describe(a) for a in args)}]"
            return f"{head} of {len(args)} {_describe(args[0], True)}"
        return f"{head} of {_describe(args[0], True)}" if args else head
    if dataclasses.is_dataclass(hint):
        return "mappings" if plural else "a mapping"
    return _NAMES[hint][plural] if hint in _NAMES else getattr(hint, "__name__", str(hint))


def save_config(cfg: Any, path: str | Path) -> None:
    """Write a config as YAML (atomically)."""
    atomic_write_text(path, yaml.safe_dump(config_to_dict(cfg), sort_keys=False))


YAML_FIX = "correct the YAML there: `key: value` lines, nested keys indented by spaces (no tabs)"


def yaml_error_text(error: yaml.YAMLError) -> str:
    """A PyYAML error in one line, with its line and column (1-based): PyYAML's own text spans several
    lines and names the input ``"<unicode string>"``."""
    problem = getattr(error, "problem", None)
    mark = getattr(error, "problem_mark", None)
    if isinstance(error, yaml.reader.ReaderError):  # a character YAML does not allow: its position in the text
        code = ord(error.character) if isinstance(error.character, str) else int(error.character)
        return f"invalid YAML: character U+{code:04X} at position {error.position} of the file ({error.reason})"
    if problem is None:
        return " ".join(str(error).split())
    text = f"invalid YAML at line {mark.line + 1}, column {mark.column + 1}: {problem}" if mark else problem
    context, start = getattr(error, "context", None), getattr(error, "context_mark", None)
    if context:
        text += f" ({context}" + (f" from line {start.line + 1}, column {start.column + 1})" if start else ")")
    return text


def read_yaml(path: str | Path, field: str | None = None, mapping: bool = True) -> Any:
    """The YAML document in ``path`` (an empty file: ``{}``), with one-line errors naming the file, ``field``
    (the flag that named it) and a fix: a file that is missing or cannot be read, malformed YAML (its line
    and column), and, with ``mapping``, a document that is not a mapping of keys."""
    path = Path(path)
    if not path.exists():
        raise DisposeInputError("config file not found", file=path, field=field, fix="check the path")
    if path.is_dir():
        raise DisposeInputError("is a folder, not a config file", file=path, field=field,
                                fix="pass the YAML file itself")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DisposeInputError(f"cannot read config: {e}", file=path, field=field,
                                fix="pass a readable YAML text file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise DisposeInputError(yaml_error_text(e), file=path, field=field, fix=YAML_FIX) from None
    data = {} if data is None else data
    if mapping and not isinstance(data, dict):
        raise DisposeInputError(f"the config must be a YAML mapping, got {type(data).__name__} {data!r:.60}",
                                file=path, field=field,
                                fix="write `key: value` lines, e.g. `train: {max_steps: 1000}`")
    return data


def load_config(cls: type[T], path: str | Path) -> T:
    """Read a YAML config written by :func:`save_config` (or by hand)."""
    path = Path(path)
    return config_from_dict(cls, read_yaml(path), file=path)
