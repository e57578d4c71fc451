"""The flat incidence list and per-graph padding of a batch of hypergraphs, built once per batch.

Dimension legend: M nodes (global ids), E hyperedges, I incidences (real node-in-edge
entries), B graphs. Shared by the denoiser's layers and reused over all diffusion steps.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
import torch.nn.functional as F

from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.checks import check_shape
from dispose.errors import DisposeInputError


@dataclass(frozen=True)
class HypergraphLayout:
    """Flat incidence list and per-graph padding of a batch of hypergraphs (built once).

    Attributes:
        inc_node: (I,) long, global node id of each incidence.
        inc_edge: (I,) long, its edge id (sorted ascending).
        edge_batch: (E,) long graph of each edge; node_batch: (M,) graph of each node.
        num_nodes, num_edges, num_graphs: M, E, B.
        edge_count: (E, 1) float number of real members (>= 1 for the division).
        dense_pos: (E,) long slot of each edge in its graph's padded row.
        max_edges: longest graph (padded row length).
        pad_mask: (B, max_edges) bool, True = padding (None when no graph is padded).
        dense_is_view: edges are already graph-major with equal counts, so the padded
            (B, max_edges, d) tensor is a plain view of the flat (E, d) one.
    """

    inc_node: torch.Tensor
    inc_edge: torch.Tensor
    edge_batch: torch.Tensor
    node_batch: torch.Tensor
    num_nodes: int
    num_edges: int
    num_graphs: int
    edge_count: torch.Tensor
    dense_pos: torch.Tensor
    max_edges: int
    pad_mask: torch.Tensor | None
    dense_is_view: bool = False

    @staticmethod
    def build(edges: torch.Tensor, num_nodes: int, edge_batch: torch.Tensor | None = None,
              node_batch: torch.Tensor | None = None, num_graphs: int | None = None) -> "HypergraphLayout":
        """Layout of (E, V) hyperedges holding global node ids (``DUSTBIN`` = -1 where absent).

        Args:
            edges: (E, V) long; V may be the largest view count of the batch (pad with -1).
            num_nodes: M, total nodes.
            edge_batch, node_batch: graph index of each edge / node (default: one graph).
            num_graphs: B (default ``max(batch) + 1``).
        """
        check_shape(edges, "E V", None, "edges")
        E, device = int(edges.shape[0]), edges.device
        edge_batch = torch.zeros(E, dtype=torch.long, device=device) if edge_batch is None else edge_batch.long()
        node_batch = (torch.zeros(num_nodes, dtype=torch.long, device=device) if node_batch is None
                      else node_batch.long())
        check_shape(edge_batch, "E", {"E": E}, "edge_batch")
        check_shape(node_batch, "M", {"M": num_nodes}, "node_batch")
        real = edges != DUSTBIN
        if bool((edges[real] < 0).any()) or bool((edges[real] >= num_nodes).any()):
            raise DisposeInputError(f"edges hold node ids outside [0, {num_nodes}) other than {DUSTBIN}",
                                    field="edges", fix="use global node ids (Hypergraph.global_edges())")
        inc_edge, slot = real.nonzero(as_tuple=True)
        inc_node = edges[inc_edge, slot]
        if bool((edge_batch[inc_edge] != node_batch[inc_node]).any()):
            raise DisposeInputError("an edge links a node of another graph", field="edges",
                                    fix="offset each graph's node ids by the nodes of the graphs before it")
        if num_graphs is None:
            num_graphs = int(max(int(edge_batch.max()) if E else -1,
                                 int(node_batch.max()) if num_nodes else -1)) + 1
        num_graphs = max(num_graphs, 1)
        if (E and int(edge_batch.max()) >= num_graphs) or (num_nodes and int(node_batch.max()) >= num_graphs):
            raise DisposeInputError(f"batch indices exceed num_graphs={num_graphs}", field="edge_batch",
                                    fix="pass one timestep per graph")
        count = torch.bincount(edge_batch, minlength=num_graphs)
        order = torch.argsort(edge_batch, stable=True)
        start = torch.cumsum(count, 0) - count
        dense_pos = torch.empty_like(edge_batch)
        dense_pos[order] = torch.arange(E, device=device) - start[edge_batch[order]]
        max_edges = max(int(count.max()), 1)
        pad = torch.arange(max_edges, device=device)[None, :] >= count[:, None]
        pad[count == 0, 0] = False  # an empty graph attends to one dummy slot instead of producing NaN
        members = torch.bincount(inc_edge, minlength=E).clamp_min(1).to(torch.float32)[:, None]
        is_view = E == num_graphs * max_edges and bool((edge_batch[1:] >= edge_batch[:-1]).all())
        return HypergraphLayout(inc_node, inc_edge, edge_batch, node_batch, num_nodes, E, num_graphs,
                                members, dense_pos, max_edges, pad if bool(pad.any()) else None, is_view)

    @staticmethod
    def from_hypergraphs(graphs: Sequence[Hypergraph]) -> "HypergraphLayout":
        """Batch frames' :class:`~dispose.assignment.types.Hypergraph` s (any view counts).

        Graph b's nodes get global ids after those of graphs 0..b-1 and its edges follow
        theirs, so per-edge / per-node tensors are ``torch.cat`` of the graphs' own.
        """
        if not graphs:
            raise DisposeInputError("no hypergraphs to batch", field="graphs", fix="pass at least one frame")
        v_max = max(g.num_views for g in graphs)
        edges, eb, nb, offset = [], [], [], 0
        for b, g in enumerate(graphs):  # per frame, not per edge
            ge = g.global_edges()
            ge = torch.where(ge == DUSTBIN, ge, ge + offset)
            edges.append(F.pad(ge, (0, v_max - g.num_views), value=DUSTBIN))
            m = sum(g.num_nodes)
            eb.append(torch.full((g.num_edges,), b, dtype=torch.long))
            nb.append(torch.full((m,), b, dtype=torch.long))
            offset += m
        dev = edges[0].device
        return HypergraphLayout.build(torch.cat(edges), offset, torch.cat(eb).to(dev), torch.cat(nb).to(dev),
                                      len(graphs))

    def per_edge(self, x: torch.Tensor) -> torch.Tensor:
        """(B, ...) per-graph values -> (E, ...); (1, ...) (shared by all graphs) -> a broadcast view."""
        return x.expand(self.num_edges, *x.shape[1:]) if x.shape[0] == 1 else x.index_select(0, self.edge_batch)

    def per_node(self, x: torch.Tensor) -> torch.Tensor:
        """(B, ...) per-graph values -> (M, ...); (1, ...) (shared by all graphs) -> a broadcast view."""
        return x.expand(self.num_nodes, *x.shape[1:]) if x.shape[0] == 1 else x.index_select(0, self.node_batch)
