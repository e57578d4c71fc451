"""Loss-curve PNGs from a training ``log.jsonl`` .

Drawn on a bare ``matplotlib.figure.Figure`` with the Agg canvas: no pyplot
global state, no display. One figure, three panels: the total loss, every loss part, and the learning
rate, against the optimiser step. Each series is drawn raw (faint) and smoothed
with a bias-corrected exponential moving average (solid). Panels use a log
y-axis when all their values are positive, else a linear one.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write


@dataclass(frozen=True)
class CurvesConfig:
    """Plot settings.

    Attributes:
        smoothing: EMA weight of the past in [0, 1) (0: no smoothing; TensorBoard-style).
        raw_alpha: opacity of the unsmoothed curves.
        width_in / height_in: figure size in inches; dpi: resolution.
        not_losses: logged parts that are statistics, not losses, left out of the "loss parts" panel (they
            stay in the log).
    """

    smoothing: float = 0.9
    raw_alpha: float = 0.25
    width_in: float = 14.0
    height_in: float = 4.0
    dpi: int = 100
    not_losses: tuple[str, ...] = ("positives",)  # Stage I logs its labelled hyperedges per frame among the parts


def ema(values: np.ndarray, smoothing: float) -> np.ndarray:
    """Bias-corrected EMA: ``s_t = (w s_{t-1} + (1 - w) x_t)``, divided by ``1 - w^t``; NaNs are skipped.

    >>> ema(np.array([1.0, 1.0, 1.0]), 0.9).tolist()
    [1.0, 1.0, 1.0]
    """
    out = np.full(values.shape, np.nan)
    acc, norm = 0.0, 0.0
    for i, x in enumerate(values):
        if np.isfinite(x):
            acc = smoothing * acc + (1.0 - smoothing) * x
            norm = smoothing * norm + (1.0 - smoothing)
        if norm > 0:
            out[i] = acc / norm
    return out


def read_train_log(log_jsonl: str | Path) -> list[dict]:
    """The ``"train"`` records of a log, in file order."""
    path = Path(log_jsonl)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise DisposeInputError(f"cannot read training log: {e}", file=path) from None
    records = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            raise DisposeInputError(f"line {n} is not JSON", file=path,
                                    fix="the log is written by dispose training") from None
        if rec.get("kind", "train") == "train":
            records.append(rec)
    return records


def _series(records: list[dict]) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    steps = np.array([r["step"] for r in records], dtype=float)
    total = np.array([np.nan if r.get("loss") is None else r["loss"] for r in records], dtype=float)
    names = sorted({k for r in records for k in r.get("parts", {})})
    parts = {k: np.array([r.get("parts", {}).get(k, np.nan) for r in records], dtype=float) for k in names}
    lr = np.array([r.get("lr", np.nan) for r in records], dtype=float)
    return steps, {"total": total}, parts, lr


def loss_parts(parts: dict[str, np.ndarray], cfg: CurvesConfig) -> dict[str, np.ndarray]:
    """The logged parts drawn in the "loss parts" panel: all but ``cfg.not_losses``."""
    return {k: v for k, v in parts.items() if k not in cfg.not_losses}


def _panel(ax, steps: np.ndarray, series: dict[str, np.ndarray], title: str, cfg: CurvesConfig) -> None:
    finite = [v[np.isfinite(v)] for v in series.values()]
    positive = all(f.size == 0 or (f > 0).all() for f in finite) and any(f.size for f in finite)
    for i, (name, values) in enumerate(series.items()):
        color = f"C{i % 10}"
        ax.plot(steps, values, color=color, alpha=cfg.raw_alpha, linewidth=0.8)
        ax.plot(steps, ema(values, cfg.smoothing), color=color, linewidth=1.5, label=name)
    if positive:
        ax.set_yscale("log")
    ax.set_title(title)
    ax.set_xlabel("step")
    ax.grid(True, alpha=0.3)
    if len(series) > 1:
        ax.legend(fontsize="small")


def plot_loss_curves(log_jsonl: str | Path, png_path: str | Path, cfg: CurvesConfig = CurvesConfig()) -> Path:
    """Draw the total loss, its parts and the learning rate of ``log_jsonl`` into ``png_path`` (atomic)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    records = read_train_log(log_jsonl)
    steps, total, parts, lr = _series(records)
    fig = Figure(figsize=(cfg.width_in, cfg.height_in), dpi=cfg.dpi)
    FigureCanvasAgg(fig)
    with warnings.catch_warnings():  # one record (or a constant series) makes matplotlib widen a flat axis, saying so
        warnings.filterwarnings("ignore", message="Attempting to set identical", category=UserWarning)
        axes = fig.subplots(1, 3)
        _panel(axes[0], steps, total, "loss", cfg)
        _panel(axes[1], steps, loss_parts(parts, cfg), "loss parts", cfg)
        axes[2].plot(steps, lr, color="C0")
        if np.isfinite(lr).any() and (lr[np.isfinite(lr)] > 0).all():
            axes[2].set_yscale("log")
        axes[2].set_title("learning rate")
        axes[2].set_xlabel("step")
        axes[2].grid(True, alpha=0.3)
        if not records:
            axes[0].text(0.5, 0.5, "no training records yet", ha="center", transform=axes[0].transAxes)
        fig.tight_layout()
        atomic_write(png_path, lambda tmp: fig.savefig(tmp, format="png"))
    return Path(png_path)
