"""Optimiser and learning-rate schedule: Adam, linear warmup, then cosine.

The release (``configs/model/Pose.yaml``) trains with Adam and a Lightning
``SequentialLR([LinearLR(start_factor=1e-8, total_iters=W), CosineAnnealingLR(T_max, eta_min)],
milestones=[W])``. As a multiplicative factor of the base learning rate ``lr``
at optimiser step ``s`` (0-based, the factor used *by* step ``s``):

- ``s < W``: ``f = a + (1 - a) * s / W`` (``a = warmup_start_factor``), so
  ``f(0) = a`` and the factor reaches 1 at ``s = W``;
- ``s >= W``: ``f = m + (1 - m) * (1 + cos(pi * (s - W) / T)) / 2`` with
  ``m = eta_min / lr``.

``cosine_span`` picks ``T``: ``"max_steps"`` (release: ``T_max = max_steps``;
because the cosine only starts after the warmup it is *not* fully annealed at
the last step) or ``"after_warmup"`` (``T = max_steps - W``: reaches ``eta_min``
exactly at ``s = max_steps``). The factor is a pure function of the step, so a
resumed run gets the same rates as an uninterrupted one.

>>> cfg = OptimConfig()
>>> lr_factor(0, cfg, 25_000)
1e-08
>>> lr_factor(cfg.warmup_steps, cfg, 25_000)
1.0
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import torch

from dispose.checks import check_choice
from dispose.errors import DisposeInputError

COSINE_SPANS = ("max_steps", "after_warmup")


@dataclass(frozen=True)
class OptimConfig:
    """Adam + warmup/cosine settings (defaults: the release's pose training).

    Attributes:
        lr: base learning rate (release: 3e-4, ``configs/model/Pose.yaml``;
            paper Sec. 4: 4e-4, see :meth:`paper`).
        betas: Adam betas (release: (0.9, 0.999)).
        weight_decay: Adam L2 weight decay (release: 0).
        eps: Adam epsilon (release: torch default 1e-8).
        warmup_steps: linear warmup length W in optimiser steps (release: 1000;
            500 for warm-started fine-tuning, see :meth:`release_warmstart`).
        warmup_start_factor: factor of ``lr`` at step 0 (release: LinearLR start_factor 1e-8).
        eta_min: cosine floor in absolute learning-rate units (release: 1e-6).
        cosine_span: ``"max_steps"`` (release: T_max = max_steps, not fully annealed)
            or ``"after_warmup"`` (anneals to ``eta_min`` exactly at max_steps).
        grad_clip_norm: clip the global gradient L2 norm to this (release: Lightning
            gradient_clip_val 1.1, algorithm "norm"); 0 disables clipping.
    """

    lr: float = 3e-4  # release: configs/model/Pose.yaml; paper: 4e-4
    betas: tuple[float, float] = (0.9, 0.999)  # release
    weight_decay: float = 0.0  # release
    eps: float = 1e-8  # release: torch.optim.Adam default
    warmup_steps: int = 1000  # release: LinearLR total_iters (500 for warm-starts)
    warmup_start_factor: float = 1e-8  # release: LinearLR start_factor
    eta_min: float = 1e-6  # release: CosineAnnealingLR eta_min
    cosine_span: str = "max_steps"  # release: T_max = max_steps
    grad_clip_norm: float = 1.1  # release: trainer gradient_clip_val

    def __post_init__(self) -> None:
        check_choice(self.cosine_span, COSINE_SPANS, "optim.cosine_span", "cosine span")
        if not self.lr > 0:
            raise DisposeInputError(f"lr must be > 0, got {self.lr}", field="optim.lr", fix="use 3e-4")
        if self.warmup_steps < 0:
            raise DisposeInputError(f"warmup_steps must be >= 0, got {self.warmup_steps}",
                                    field="optim.warmup_steps", fix="use 1000")
        if not 0 < self.warmup_start_factor <= 1:
            raise DisposeInputError(f"warmup_start_factor must be in (0, 1], got {self.warmup_start_factor}",
                                    field="optim.warmup_start_factor", fix="use 1e-8")
        if self.eta_min < 0 or self.eta_min > self.lr:
            raise DisposeInputError(f"eta_min must be in [0, lr], got {self.eta_min}", field="optim.eta_min",
                                    fix="use 1e-6")
        if self.grad_clip_norm < 0:
            raise DisposeInputError(f"grad_clip_norm must be >= 0, got {self.grad_clip_norm}",
                                    field="optim.grad_clip_norm", fix="use 1.1, or 0 to disable clipping")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise DisposeInputError(f"betas must be two numbers in [0, 1), got {self.betas}",
                                    field="optim.betas", fix="use (0.9, 0.999)")

    @classmethod
    def paper(cls) -> "OptimConfig":
        """The paper's pose-training rate (Sec. 4: Adam, lr 4e-4); everything else as released."""
        return cls(lr=4e-4)

    @classmethod
    def release_warmstart(cls) -> "OptimConfig":
        """Release fine-tuning from Panoptic weights (Shelf, Campus, MM-OR): 500 warmup steps."""
        return cls(warmup_steps=500)

    @classmethod
    def release_backbone(cls) -> "OptimConfig":
        """Release 2D backbone training: lr 1e-4, T_max 20k (``configs/task/backbone.yaml``).

        The reference facts do not state the backbone's clipping; it is kept at the default.
        """
        return cls(lr=1e-4)


def lr_factor(step: int, cfg: OptimConfig, max_steps: int) -> float:
    """Multiplicative factor of ``cfg.lr`` used by optimiser step ``step`` (0-based).

    Args:
        step: optimiser steps already taken (>= 0).
        cfg: the schedule.
        max_steps: total optimiser steps of the run (> 0).
    """
    w = cfg.warmup_steps
    if step < w:
        a = cfg.warmup_start_factor
        return a + (1.0 - a) * step / w
    span = max_steps if cfg.cosine_span == "max_steps" else max(max_steps - w, 1)
    progress = min(step - w, span) / span
    floor = cfg.eta_min / cfg.lr
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_optimizer(params: Iterable[torch.nn.Parameter] | Iterable[dict], cfg: OptimConfig) -> torch.optim.Adam:
    """Adam over the parameters that require gradients (frozen ones are left out).

    ``params`` is a module's ``parameters()`` or a list of param-group dicts.
    """
    params = list(params)
    if params and isinstance(params[0], dict):
        groups = [{**g, "params": [p for p in g["params"] if p.requires_grad]} for g in params]
    else:
        groups = [{"params": [p for p in params if p.requires_grad]}]
    groups = [g for g in groups if g["params"]]
    if not groups:
        raise DisposeInputError("the model has no trainable parameters", field="params",
                                fix="unfreeze at least one parameter (requires_grad=True)")
    return torch.optim.Adam(groups, lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps,
                            weight_decay=cfg.weight_decay)


def make_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig,
                   max_steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    """A LambdaLR applying :func:`lr_factor`; call ``.step()`` once after every optimiser step."""
    if max_steps < 1:
        raise DisposeInputError(f"max_steps must be >= 1, got {max_steps}", field="max_steps",
                                fix="train for at least one step")

    def factor(step: int) -> float:  # a plain function, so LambdaLR's state_dict stays JSON-able
        return lr_factor(step, cfg, max_steps)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
