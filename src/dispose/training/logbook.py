"""The training log ``log.jsonl``: one JSON record per line, appended as training runs.

Records (see docs/training.md):

- ``{"kind": "train", "step", "loss", "parts": {name: value}, "grad_norm", "lr", "skipped", "elapsed_s"}``:
  means over the steps since the previous record (non-finite values left out;
  ``loss`` is null when every step of the window was skipped), averaged over ranks;
  ``lr`` is the rate used by the last step, ``skipped`` the run's total of skipped steps.
- ``{"kind": "eval", "step", "metrics": {name: value}}``: an ``evaluate`` callback's result.

On resume, records after the checkpoint's step are dropped (:func:`truncate_log`),
so the log of a resumed run matches that of an uninterrupted one.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from dispose.fileio import atomic_write_text


@dataclass
class LogWindow:
    """Per-rank sums over the steps since the last log record (picklable, merged over ranks)."""

    loss: float = 0.0
    n: int = 0
    grad_norm: float = 0.0
    n_grad: int = 0
    parts: dict = field(default_factory=dict)
    part_n: dict = field(default_factory=dict)

    def add(self, loss: float, parts: Mapping[str, float], grad_norm: float) -> None:
        if math.isfinite(loss):
            self.loss += loss
            self.n += 1
        if math.isfinite(grad_norm):
            self.grad_norm += grad_norm
            self.n_grad += 1
        for k, v in parts.items():
            if math.isfinite(v):
                self.parts[k] = self.parts.get(k, 0.0) + v
                self.part_n[k] = self.part_n.get(k, 0) + 1

    @staticmethod
    def merge(windows: list["LogWindow"]) -> dict:
        n = sum(w.n for w in windows)
        ng = sum(w.n_grad for w in windows)
        names = sorted({k for w in windows for k in w.parts})
        parts = {k: sum(w.parts.get(k, 0.0) for w in windows) / sum(w.part_n.get(k, 0) for w in windows)
                 for k in names}
        return {"loss": sum(w.loss for w in windows) / n if n else None, "parts": parts,
                "grad_norm": sum(w.grad_norm for w in windows) / ng if ng else None}


def append_record(path: Path, record: dict) -> None:
    """Append one JSON record (a line) to the log at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")


def _record_step(line: str) -> float:
    """The step of a log line (inf for blank or torn lines, so they are dropped on resume)."""
    try:
        return float(json.loads(line).get("step", math.inf))
    except (json.JSONDecodeError, AttributeError, TypeError, ValueError):
        return math.inf


def truncate_log(path: Path, step: int) -> None:
    """Drop records after ``step`` (and torn lines) from the log at ``path``, atomically."""
    if path.exists():
        kept = [ln for ln in path.read_text().splitlines() if _record_step(ln) <= step]
        atomic_write_text(path, "".join(ln + "\n" for ln in kept))
