"""The result type shared by every cross-view association solver.

An :class:`Association` lists, for each of P people, which detection of each of
V views belongs to them (``-1`` = :data:`~dispose.assignment.types.DUSTBIN`, the
person is not detected in that view). Detection indices are *within* a view, in
the order of :attr:`dispose.data.frames.ViewDetections.poses`.

>>> import torch
>>> a = Association(edges=torch.tensor([[0, -1, 2]]), scores=torch.tensor([0.9]), method="demo")
>>> a.num_people, a.num_views, a.views_per_person().tolist()
(1, 3, [2])
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from dispose.assignment.types import DUSTBIN
from dispose.errors import ShapeError


@dataclass(frozen=True)
class Association:
    """Cross-view correspondences of one frame.

    Attributes:
        edges: (P, V) long, detection index within view v, or -1 (dustbin).
        scores: (P,) float, the solver's confidence in each person (solver-specific scale).
        method: name of the solver that produced it (e.g. ``"mvpose"``).
    """

    edges: torch.Tensor
    scores: torch.Tensor
    method: str

    def __post_init__(self) -> None:
        if self.edges.dim() != 2:
            raise ShapeError(f"Association.edges must have shape (P, V), got {tuple(self.edges.shape)}")
        if self.scores.shape != (self.edges.shape[0],):
            raise ShapeError(f"Association.scores must have shape (P={self.edges.shape[0]},), "
                             f"got {tuple(self.scores.shape)}")
        if self.edges.dtype != torch.long:
            raise ShapeError(f"Association.edges must be torch.long, got {self.edges.dtype}")

    @property
    def num_people(self) -> int:
        return int(self.edges.shape[0])

    @property
    def num_views(self) -> int:
        return int(self.edges.shape[1])

    def views_per_person(self) -> torch.Tensor:
        """(P,) number of views in which each person is detected."""
        return (self.edges != DUSTBIN).sum(dim=1)

    @staticmethod
    def empty(num_views: int, method: str) -> "Association":
        """An association with no people."""
        return Association(edges=torch.full((0, num_views), DUSTBIN, dtype=torch.long),
                           scores=torch.zeros(0, dtype=torch.float64), method=method)
