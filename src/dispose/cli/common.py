"""Small helpers shared by the command handlers: torch threads, frame ranges, JSON output, printing."""
from __future__ import annotations

import json
from pathlib import Path

import torch

from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write_text


def set_threads(n: int | None) -> None:
    if n:
        torch.set_num_threads(int(n))


def parse_range(text: str | None, flag: str = "--frames") -> range | None:
    """``"300:601"`` -> range(300, 601); None -> None."""
    if text is None:
        return None
    try:
        a, b = text.split(":")
        return range(int(a), int(b))
    except ValueError:
        raise DisposeInputError(f"bad frame range '{text}'", field=flag, fix="write START:STOP, e.g. 300:601") from None


def write_json(path: str | Path | None, data: dict) -> None:
    if path:
        atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False, default=float))
        print(f"wrote {path}")
