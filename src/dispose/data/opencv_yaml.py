"""OpenCV ``FileStorage`` YAML files (``cv2.FileStorage(..., cv2.FILE_STORAGE_WRITE)`` with a ``.yml`` name).

Such a file starts with the directive ``%YAML:1.0`` (which standard YAML parsers refuse: the
colon) and stores matrices as tagged mappings::

    K_01: !!opencv-matrix
       rows: 3
       cols: 3
       dt: d
       data: [ 1000., 0., 640., 0., 1000., 360., 0., 0., 1. ]

:func:`read_opencv_yaml` returns the top-level mapping with every matrix as a float64 numpy array of
shape (rows, cols) (``!!opencv-nd-matrix``: its ``sizes``). Every other scalar stays text, as written
(a camera list ``- 01`` keeps the name "01"; YAML would make it the number 1): the callers convert
the numbers they expect with :func:`number`. OpenCV itself is not needed.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dispose.configio import yaml_error_text
from dispose.errors import DisposeInputError
from dispose.fileio import read_utf8_text

MATRIX_TAG = "tag:yaml.org,2002:opencv-matrix"  # what `!!opencv-matrix` expands to
ND_MATRIX_TAG = "tag:yaml.org,2002:opencv-nd-matrix"
# the spellings of non-finite numbers that OpenCV writes (and YAML's own)
_SPECIAL = {".nan": math.nan, ".inf": math.inf, "+.inf": math.inf, "-.inf": -math.inf}
FIX = "write an OpenCV FileStorage YAML file (cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE))"


class _Matrix:
    """A matrix node as parsed, before its checks (they need the file name and the key)."""

    def __init__(self, fields: dict, nd: bool):
        self.fields, self.nd = fields, nd


class _DuplicateKey(Exception):
    def __init__(self, key: str, line: int):
        self.key, self.line = key, line


class _TextLoader(yaml.SafeLoader):
    """SafeLoader without implicit typing: every plain scalar is text (names such as 01 stay "01"); a key
    given twice in one mapping is refused (YAML would keep the last one silently)."""

    yaml_implicit_resolvers: dict = {}

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = str(self.construct_object(key_node, deep=deep))
            if key in seen:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_TextLoader.add_constructor(MATRIX_TAG, lambda loader, node: _Matrix(loader.construct_mapping(node, deep=True), False))
_TextLoader.add_constructor(ND_MATRIX_TAG, lambda loader, node: _Matrix(loader.construct_mapping(node, deep=True),
                                                                        True))


def number(value: Any, path: str | Path, field: str) -> float:
    """A scalar of the file (text as written, e.g. ``"1.5e+03"`` or ``".Nan"``) as a float."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    text = value.strip().lower() if isinstance(value, str) else None
    if text in _SPECIAL:
        return _SPECIAL[text]
    try:
        return float(text)
    except (TypeError, ValueError):
        raise DisposeInputError(f"expected a number, got {value!r:.60}", file=path, field=field,
                                fix="write a number") from None


def _count(value: Any, path: str | Path, field: str) -> int:
    n = number(value, path, field)
    if not (n.is_integer() and n >= 0):
        raise DisposeInputError(f"expected a count (0, 1, 2, ...), got {value!r:.40}", file=path, field=field,
                                fix=FIX)
    return int(n)


def _matrix(m: _Matrix, path: str | Path, key: str) -> np.ndarray:
    """The float64 array of a matrix node: ``data`` reshaped to (rows, cols), or to ``sizes`` (nd)."""
    need = ("sizes", "dt", "data") if m.nd else ("rows", "cols", "dt", "data")
    missing = [k for k in need if k not in m.fields]
    if missing:
        raise DisposeInputError(f"matrix without {', '.join(missing)}", file=path, field=key,
                                fix=f"give an opencv-matrix {', '.join(need)}")
    data = m.fields["data"]
    if not isinstance(data, list):
        data = [data]
    values = np.array([number(x, path, f"{key}.data") for x in data], dtype=np.float64)
    if m.nd:
        sizes = m.fields["sizes"]
        shape = tuple(_count(s, path, f"{key}.sizes") for s in (sizes if isinstance(sizes, list) else [sizes]))
    else:
        shape = (_count(m.fields["rows"], path, f"{key}.rows"), _count(m.fields["cols"], path, f"{key}.cols"))
    if values.size != int(np.prod(shape)):
        raise DisposeInputError(f"holds {values.size} numbers for a matrix of shape {shape}", file=path,
                                field=f"{key}.data", fix="write rows x cols numbers in data")
    return values.reshape(shape)


def _resolve(value: Any, path: str | Path, key: str) -> Any:
    if isinstance(value, _Matrix):
        return _matrix(value, path, key)
    if isinstance(value, dict):
        return {str(k): _resolve(v, path, f"{key}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_resolve(v, path, f"{key}[{i}]") for i, v in enumerate(value)]
    return value


def read_opencv_yaml(path: str | Path) -> dict[str, Any]:
    """The top-level mapping of an OpenCV FileStorage YAML file: matrices as (rows, cols) float64 arrays,
    other scalars as text, sequences as lists. A missing file, malformed YAML (its line and column) or a
    document that is not a mapping is a :class:`DisposeInputError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DisposeInputError("file not found" if not path.exists() else "is a folder, not a file", file=path,
                                fix="pass an existing OpenCV YAML file")
    lines = read_utf8_text(path).splitlines()
    # "%YAML:1.0" (OpenCV's spelling) is no YAML directive; the line is dropped, keeping line numbers
    if lines and lines[0].startswith("%YAML"):
        lines[0] = ""
        if len(lines) < 2 or not lines[1].startswith("---"):
            lines.insert(1, "---")
    try:
        data = yaml.load("\n".join(lines), Loader=_TextLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as e:
        tab = "'\\t'" in str(e)  # OpenCV refuses tabs too
        raise DisposeInputError(yaml_error_text(e), file=path,
                                fix="indent with spaces, not tabs" if tab else FIX) from None
    except _DuplicateKey as e:
        raise DisposeInputError(f"gives the key {e.key!r} twice (line {e.line}; which one is meant?)", file=path,
                                field=e.key, fix="keep one value per key") from None
    data = {} if data in (None, "") else data  # a file of the header alone (no null resolver: "")
    if not isinstance(data, dict):
        raise DisposeInputError("expected a mapping of keys at the top", file=path, field="<root>", fix=FIX)
    return {str(k): _resolve(v, path, str(k)) for k, v in data.items()}
