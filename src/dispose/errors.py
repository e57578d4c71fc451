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
