"""The Stage I hypergraph and the association result type, shared by the diffusion model and the
training-free solvers.

A frame's hypergraph has nodes = 2D candidates (a detection's root, or a whole
detected person) in each of V views, and hyperedges = tuples with at most one
node per view. Hyperedges are a flat integer table ``edges`` of shape (E, V)
whose entry ``edges[e, v]`` is the node's index *within view v*
(0..num_nodes[v]-1), or ``DUSTBIN`` (-1) where the hyperedge has no node in v.
Nodes are also numbered globally (view-major): global id = ``node_offsets[v] + i``.

An :class:`Association` is what every cross-view association method returns: for each of P
people, which detection of each of V views belongs to them (``DUSTBIN`` = not detected in that
view). Detection indices are *within* a view, in the order of
:attr:`dispose.data.frames.ViewDetections.poses`.

>>> a = Association(edges=torch.tensor([[0, -1, 2]]), scores=torch.tensor([0.9]), method="demo")
>>> a.num_people, a.num_views, a.views_per_person().tolist()
(1, 3, [2])
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from dispose.errors import ShapeError

DUSTBIN = -1


@dataclass(frozen=True)
class Hypergraph:
    """Pruned correspondence hypergraph of one frame.

    Attributes:
        edges: (E, V) long, node index within each view or DUSTBIN.
        num_nodes: V real node counts.
        node_uv: (M, J, 2) pixels of every node (M = sum(num_nodes)); J = 1 for roots.
        node_score: (M, J) confidences.
        node_view: (M,) long, the view of each node.
        cue: (E,) geometric cue z_e in [0, 1].
        d_geom: (E,) weighted mean squared reprojection error, px^2 (0 for single-view edges).
        points: (E, J, 3) world mm, triangulation of each multi-view edge (0 for single-view).
        num_real: (E,) long, number of non-dustbin entries.
        truncated: True when ``max_edges`` limited the support (a warning was issued): the exact growth
            would have exceeded it, or the dominant growth dropped tuples to meet it.
        dominant: True when the support was grown by dominant extension (not every sub-edge of a
            person; :mod:`dispose.assignment.hypergraph`).
    """

    edges: torch.Tensor
    num_nodes: tuple[int, ...]
    node_uv: torch.Tensor
    node_score: torch.Tensor
    node_view: torch.Tensor
    cue: torch.Tensor
    d_geom: torch.Tensor
    points: torch.Tensor
    num_real: torch.Tensor
    truncated: bool = False
    dominant: bool = False

    @property
    def num_views(self) -> int:
        return len(self.num_nodes)

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def node_offsets(self) -> torch.Tensor:
        """(V,) global id of each view's first node."""
        n = torch.tensor((0,) + self.num_nodes[:-1], dtype=torch.long)
        return torch.cumsum(n, 0)

    def global_edges(self) -> torch.Tensor:
        """(E, V) global node ids, DUSTBIN kept as -1."""
        g = self.edges + self.node_offsets.to(self.edges.device)[None, :]
        return torch.where(self.edges == DUSTBIN, torch.full_like(g, DUSTBIN), g)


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
