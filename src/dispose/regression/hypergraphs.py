"""Incidence lists of the two Stage II hypergraphs (release: graph_decoder.py; paper Sec. 3.2).

Both are returned as an :class:`Incidence`: a (2, nnz) ``index`` whose first row
is a node id and second row a hyperedge id (the format of
``torch_geometric.nn.HypergraphConv``), plus per-hyperedge ``kind`` and ``slot``
telling which learned embedding serves as its attribute.

Stage 1, multi-view hypergraph. Nodes are projected joints ``(v, n, j)`` with id
``(v * N + n) * J + j``. Hyperedges:

- ``v * N + n`` (kind :data:`KIND_PERSON`, slot n): all joints of person n in view v;
- ``V * N + n * J + j`` (kind :data:`KIND_JOINT`, slot j): joint j of person n across views.

Stage 2, person-part hypergraph. Nodes are joints ``(n, j)`` with id ``n * J + j``.
Hyperedges:

- ``n`` (kind :data:`KIND_PERSON`, slot n): all joints of person n;
- ``N + n * G + g`` (kind :data:`KIND_PART`, slot g): part g of person n (G parts).

Every hyperedge joins nodes of ONE person, so the people of several frames can be
concatenated along N (a batch of frames): no hyperedge crosses frames. ``instance``
(N,) then gives each person's slot within its frame (the ``slot`` of its person
hyperedges, i.e. which instance embedding is its attribute; default ``n``).

Invalid nodes are left out of ``index`` (they stay isolated); the numbering of
nodes and hyperedges does not depend on validity, so features can be reshaped
back to ``(V, N, J, d)`` / ``(N, J, d)``. Cost: nnz <= 2 V N J and N J (1 + parts
per joint).

>>> import torch
>>> g = multiview_incidence(torch.ones(2, 1, 3, dtype=torch.bool))
>>> g.num_nodes, g.num_edges, int(g.index.shape[1])
(6, 5, 12)
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import torch

from dispose.checks import check_shape
from dispose.data.skeletons import PANOPTIC15_PARTS

KIND_PERSON = 0  # attribute: instance embedding of the hyperedge's person
KIND_JOINT = 1  # attribute: joint-type embedding
KIND_PART = 2  # attribute: body-part embedding

PANOPTIC15_PART_GROUPS: tuple[tuple[int, ...], ...] = tuple(PANOPTIC15_PARTS.values())


class Incidence(NamedTuple):
    """A hypergraph as a sparse incidence list.

    index: (2, nnz) long, rows (node id, hyperedge id).
    kind: (E,) long, KIND_* of each hyperedge.
    slot: (E,) long, the embedding row (person, joint type or part) of each hyperedge.
    num_nodes: total node count (valid or not).
    num_edges: E.
    """

    index: torch.Tensor
    kind: torch.Tensor
    slot: torch.Tensor
    num_nodes: int
    num_edges: int


def _instances(instance: torch.Tensor | None, N: int, device) -> torch.Tensor:
    """(N,) long instance slot of each person (default ``arange(N)``)."""
    if instance is None:
        return torch.arange(N, device=device)
    check_shape(instance, "N", {"N": N}, "instance")
    return instance.to(device=device, dtype=torch.long)


def multiview_incidence(valid: torch.Tensor, instance: torch.Tensor | None = None) -> Incidence:
    """Stage-1 hypergraph over projected joints.

    Args:
        valid: (V, N, J) bool, True where joint j of person n projects validly into view v.
        instance: optional (N,) long, each person's instance slot (default ``n``; see the module docstring).

    Returns:
        :class:`Incidence` with V*N*J nodes and V*N + N*J hyperedges.
    """
    check_shape(valid, "V N J", name="valid")
    V, N, J = valid.shape
    dev = valid.device
    v, n, j = torch.meshgrid(torch.arange(V, device=dev), torch.arange(N, device=dev),
                             torch.arange(J, device=dev), indexing="ij")
    node = ((v * N + n) * J + j)[valid]
    person_edge = (v * N + n)[valid]
    joint_edge = (V * N + n * J + j)[valid]
    index = torch.stack([torch.cat([node, node]), torch.cat([person_edge, joint_edge])])
    kind = torch.cat([torch.full((V * N,), KIND_PERSON, device=dev), torch.full((N * J,), KIND_JOINT, device=dev)])
    slot = torch.cat([_instances(instance, N, dev).repeat(V), torch.arange(J, device=dev).repeat(N)])
    return Incidence(index, kind, slot, V * N * J, V * N + N * J)


def _part_table(J: int, parts: Sequence[Sequence[int]], device) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat (joint, part) membership pairs, each (M,) long."""
    joints, groups = [], []
    for g, members in enumerate(parts):
        for j in members:
            if not 0 <= j < J:
                raise ValueError(f"part {g} names joint {j}, but there are {J} joints")
            joints.append(j)
            groups.append(g)
    return (torch.tensor(joints, dtype=torch.long, device=device),
            torch.tensor(groups, dtype=torch.long, device=device))


def person_part_incidence(valid: torch.Tensor, parts: Sequence[Sequence[int]] = PANOPTIC15_PART_GROUPS,
                          instance: torch.Tensor | None = None) -> Incidence:
    """Stage-2 hypergraph over the joints of each person.

    Args:
        valid: (N, J) bool, True for joints of valid persons (nodes to keep).
        parts: G groups of joint indices (default Panoptic-15 torso/head/arms/legs).
        instance: optional (N,) long, each person's instance slot (default ``n``; see the module docstring).

    Returns:
        :class:`Incidence` with N*J nodes and N + N*G hyperedges.
    """
    check_shape(valid, "N J", name="valid")
    N, J = valid.shape
    dev = valid.device
    G = len(parts)
    n, j = torch.meshgrid(torch.arange(N, device=dev), torch.arange(J, device=dev), indexing="ij")
    node = (n * J + j)[valid]
    person_edge = n[valid]
    pj, pg = _part_table(J, parts, dev)  # (M,)
    pn = torch.arange(N, device=dev)[:, None].expand(N, pj.numel())  # (N, M)
    keep = valid[pn, pj[None].expand_as(pn)]
    part_node = (pn * J + pj[None])[keep]
    part_edge = (N + pn * G + pg[None])[keep]
    index = torch.stack([torch.cat([node, part_node]), torch.cat([person_edge, part_edge])])
    kind = torch.cat([torch.full((N,), KIND_PERSON, device=dev), torch.full((N * G,), KIND_PART, device=dev)])
    slot = torch.cat([_instances(instance, N, dev), torch.arange(G, device=dev).repeat(N)])
    return Incidence(index, kind, slot, N * J, N + N * G)
