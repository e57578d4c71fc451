"""Errors raised on bad user input.

Every reader and public entry point converts malformed input into a
:class:`DisposeInputError` whose message names the file, the field and the fix,
instead of letting a numpy/torch traceback escape from deep inside the library.
"""
from __future__ import annotations

import sys
import sysconfig
from pathlib import Path


class DisposeInputError(ValueError):
    """Bad user input: the message says which file, which field, and how to fix it."""

    def __init__(self, message: str, *, file: str | Path | None = None, field: str | None = None,
                 fix: str | None = None):
        parts = []
        if file is not None:
            parts.append(f"{file}")
        if field is not None:
            parts.append(f"field '{field}'")
        head = ": ".join(parts)
        text = f"{head}: {message}" if head else message
        if fix:
            text += f" (fix: {fix})"
        super().__init__(text)
        self.message = message  # without the file / field / fix parts
        self.file = None if file is None else str(file)
        self.field = field
        self.fix = fix


class ShapeError(DisposeInputError):
    """A tensor has the wrong shape; the message shows expected and actual shapes."""


_PACKAGE_DIR = Path(__file__).resolve().parent
_CLI_DIR = _PACKAGE_DIR / "cli"
# Python's own and the installed packages' code: not the user's line (dispose itself may be installed there)
_NOT_USER_DIRS = tuple({Path(p).resolve() for key in ("stdlib", "platstdlib", "purelib", "platlib")
                        if (p := sysconfig.get_paths().get(key))})


def user_stacklevel() -> int:
    """The ``stacklevel`` for ``warnings.warn`` that names the caller of the library, however deep inside
    dispose the warning is raised: the first frame in ``dispose.cli`` (the command line is the library's user;
    it shows dispose's warnings as one-liners) or in the user's code (outside dispose, Python's library and the
    installed packages; frames such as ``<string>`` or ``<frozen runpy>`` are skipped); when there is none
    (e.g. in a worker process), the outermost dispose frame. Call it in the function that calls
    ``warnings.warn``."""
    frame, level = sys._getframe(1), 1  # level 1 = the function that calls warnings.warn
    outermost = 1
    while frame is not None:
        name = frame.f_code.co_filename
        if not name.startswith("<"):
            path = Path(name).resolve()
            if path.is_relative_to(_CLI_DIR):
                return level
            if path.is_relative_to(_PACKAGE_DIR):
                outermost = level
            elif not any(path.is_relative_to(d) for d in _NOT_USER_DIRS):
                return level
        frame, level = frame.f_back, level + 1
    return outermost


# ours: names a message lists before "and N more" (a calibration may hold ~500 Panoptic cameras)
MAX_NAMES_LISTED = 12


def listed_names(names, limit: int = MAX_NAMES_LISTED) -> str:
    """``'a', 'b', ... and N more``: at most ``limit`` of ``names`` for a message."""
    names = [str(n) for n in names]
    shown = ", ".join(f"'{n}'" for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")
