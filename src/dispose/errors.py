"""Errors raised on bad user input.

Every reader and public entry point converts malformed input into a
:class:`DisposeInputError` whose message names the file, the field and the fix,
instead of letting a numpy/torch traceback escape from deep inside the library.
"""
from __future__ import annotations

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


def user_stacklevel() -> int:
    """The ``stacklevel`` for ``warnings.warn`` that names the caller of the library, however deep inside
    dispose the warning is raised: the first frame outside the dispose package (the user's line), or in
    ``dispose.cli`` (the command line is the library's user; it shows dispose's warnings as one-liners).
    Call it in the function that calls ``warnings.warn``."""
    import sys
    frame, level = sys._getframe(1), 1  # level 1 = the function that calls warnings.warn
    while frame is not None:
        path = Path(frame.f_code.co_filename).resolve()
        if not path.is_relative_to(_PACKAGE_DIR) or path.is_relative_to(_CLI_DIR):
            break
        frame, level = frame.f_back, level + 1
    return level
