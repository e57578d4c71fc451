"""Growth of the multi-view tuples of :mod:`dispose.assignment.hypergraph` (integer bookkeeping, numpy).

Nodes of a batch of B frames of one rig are numbered globally (frame-major, then view-major, then
detection order): global id ``g = offsets[f, v] + i``. A tuple is a (V,) row of global ids or
``DUSTBIN``; all its nodes belong to one frame. The 2-view pre-filter arrives as lookup tables
(:class:`CompatTables`): ``dense[g, w, k]`` says whether node k of view w (of g's frame, w after g's
view) passes the pre-filter with g.

**Exact growth** (:func:`grow_exact`) is the view-by-view extension of the module docstring of
``hypergraph``, batched over frames: each partial tuple carries the AND of its members' table rows
(``acc``, a bitmask per view, or booleans when a view has more than ``MAX_BITMASK_NODES`` nodes), so
a child costs one AND instead of one gather per member. A frame whose partial tuples exceed
``max_edges`` drops out (``failed``).

**Dominant growth** (:func:`grow_dominant`, one frame): tuples with >= 2 real nodes never branch, so
they are *chains*, one per pre-filter-compatible seed pair, updated in place. Each chain keeps its
summed pair error towards every node of every later view (``acc``, inf where a member is
incompatible; one flat table whose rows are (chain, later view)) and adds the error rows of each node
it takes, so the extension test reads one row instead of summing over members. The sums run in view
order, as the per-member loop did, so every decision is the same bit for bit.

**Order.** The view-by-view growth lists, at view v, the tuples extended with the dustbin (in their
order) and then the extended ones (by parent, then node). By induction that is the lexicographic
order of ``(real_{V-1}, ..., real_1, n_0, n_1, ..., n_{V-1})`` with ``real_v`` = "has a node in
view v" and ``n_v`` its index (dustbin first), which :func:`tuple_order` sorts by.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dispose.assignment.types import DUSTBIN

# Bitmask growth packs one view's nodes into an int64 (sign bit unused).
MAX_BITMASK_NODES = 62
# Mean pair error given to tuples with <= 1 real node when the dominant growth caps its tuples (kept first).
LOW_TUPLE_RANK_ERROR = -1.0
# Relative slack of the dominant growth's vectorised pre-screen ``sum <= confident * n`` (a superset of
# ``sum / n <= confident`` in float32 and float64); the exact test then runs on the rows that pass.
SCREEN_SLACK = 1e-6
# Bits per int64 word when the growth-order key is packed for sorting (sign bit unused).
KEY_WORD_BITS = 62


@dataclass(frozen=True)
class NodeLayout:
    """Where each global node sits. counts/offsets: (B, V); view/frame/local: (G,) int64; valid: (G,) bool."""

    counts: np.ndarray
    offsets: np.ndarray
    view: np.ndarray
    frame: np.ndarray
    local: np.ndarray
    valid: np.ndarray

    @staticmethod
    def from_counts(counts: np.ndarray, valid: np.ndarray) -> NodeLayout:
        """Layout of nodes stored frame-major, then view-major, from (B, V) node counts."""
        counts = np.asarray(counts, dtype=np.int64).reshape(len(counts), -1)
        B, V = counts.shape
        offsets = (np.cumsum(counts.reshape(-1)) - counts.reshape(-1)).reshape(B, V)
        flat = counts.reshape(-1)
        cell = np.repeat(np.arange(B * V), flat)
        local = np.arange(cell.size) - np.repeat(offsets.reshape(-1), flat)
        return NodeLayout(counts=counts, offsets=offsets, view=cell % max(V, 1), frame=cell // max(V, 1),
                          local=local, valid=np.asarray(valid, dtype=bool))

    @property
    def num_nodes(self) -> int:
        return int(self.view.size)

    @property
    def width(self) -> int:
        """Columns of the per-view tables: the largest node count of any (frame, view), at least 1."""
        return max(int(self.counts.max(initial=0)), 1)


@dataclass(frozen=True)
class CompatTables:
    """The pre-filter as lookup tables over the G global nodes (n = layout width, V views).

    Attributes:
        dense: (G, V, n) bool, ``[g, w, k]``: node k of view w of g's frame passes the pre-filter with g
            (only ``w > view(g)``; both nodes valid).
        bits: (G, V) int64 bit-packing of ``dense``, or None when n > ``MAX_BITMASK_NODES``.
        error: (G, V, n) pair error px^2 where ``dense``, inf elsewhere.
        full_dense: (B, V, n) bool, ``k < counts[f, v]`` (what the empty tuple may take).
        full_bits: (B, V) int64 bit-packing of ``full_dense`` (None with ``bits``).
    """

    dense: np.ndarray
    bits: np.ndarray | None
    error: np.ndarray
    full_dense: np.ndarray
    full_bits: np.ndarray | None


def compat_tables(layout: NodeLayout, a: np.ndarray, b: np.ndarray, error: np.ndarray, ok: np.ndarray
                  ) -> CompatTables:
    """Tables from the pre-filter of node pairs ``(a, b)`` (Q,), ``view(a) < view(b)``, errors (Q,), ok (Q,)."""
    G, V, n = layout.num_nodes, layout.counts.shape[1], layout.width
    a, b = a[ok], b[ok]
    dense = np.zeros((G, V, n), dtype=bool)
    dense[a, layout.view[b], layout.local[b]] = True
    err = np.full((G, V, n), np.inf, dtype=error.dtype)
    err[a, layout.view[b], layout.local[b]] = error[ok]
    full_dense = np.arange(n) < layout.counts[..., None]
    if n > MAX_BITMASK_NODES:
        return CompatTables(dense, None, err, full_dense, None)
    weights = np.left_shift(np.int64(1), np.arange(n, dtype=np.int64))
    return CompatTables(dense, (dense * weights).sum(-1), err, full_dense, (full_dense * weights).sum(-1))


def tuple_order(T: np.ndarray) -> np.ndarray:
    """Permutation that puts tuples (P, V) of one frame (local node indices or DUSTBIN) in growth order.

    The key ``(real_{V-1}, ..., real_1, n_0 + 1, ..., n_{V-1} + 1)`` is packed into a few int64 words
    (most significant first), then sorted lexicographically.
    """
    P, V = T.shape
    if P <= 1 or V == 0:
        return np.arange(P)
    width = int(T.max() + 1).bit_length()
    cols = [(T[:, v] >= 0, 1) for v in range(V - 1, 0, -1)] + [(T[:, v] + 1, width) for v in range(V)]
    words, word, used = [], np.zeros(P, dtype=np.int64), 0
    for col, bits in cols:
        if used + bits > KEY_WORD_BITS:
            words.append(word)
            word, used = np.zeros(P, dtype=np.int64), 0
        word = (word << bits) | col
        used += bits
    words.append(word)
    return np.lexsort(words[::-1])


_BYTE_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)  # set bits of each byte


def popcount(x: np.ndarray) -> np.ndarray:
    """Set bits of each element of an (N,) int64 array of non-negative bit masks, (N,) int64
    (``np.bitwise_count`` from numpy 2.0 on; a byte table on numpy 1.x)."""
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(x).astype(np.int64)
    return _BYTE_POPCOUNT[np.ascontiguousarray(x, dtype=np.int64).view(np.uint8).reshape(-1, 8)].sum(1)


def _children(col: np.ndarray, bits: bool, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(parent row, node index) of every allowed extension, from the rows' accumulated masks of one view."""
    ok = ((col[:, None] >> np.arange(width, dtype=np.int64)) & 1).astype(bool) if bits else col
    return np.nonzero(ok)


def grow_exact(tables: CompatTables, layout: NodeLayout, frames: np.ndarray, max_edges: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pairwise-consistent partial tuple of ``frames`` (all at once).

    The tuples are kept in blocks, one per view that created them (a tuple extended with the dustbin
    stays where it is), so each view only writes the new children; a block created at view v keeps
    its masks for the views after v only.

    Returns ``(T, tf, failed)``: T (P, V) global ids of the tuples of the frames that fit, each frame's
    rows in growth order, tf (P,) their frames, and ``failed`` (B,) bool, the frames whose partial tuples
    (the empty one and those with one node included) would exceed ``max_edges``.
    """
    B, V = layout.counts.shape
    bits = tables.bits is not None
    table, full = (tables.bits, tables.full_bits) if bits else (tables.dense, tables.full_dense)
    chosen = np.zeros(B, dtype=bool)
    chosen[frames] = True
    first = np.nonzero((layout.view == 0) & layout.valid & chosen[layout.frame])[0]
    frames = np.asarray(frames, dtype=np.int64)
    tf = np.concatenate([frames, layout.frame[first]])
    T = np.full((tf.size, V), DUSTBIN, dtype=np.int64)
    T[frames.size:, 0] = first
    blocks = [(T, tf, np.concatenate([full[frames], full[layout.frame[first]] & table[first]]), 0)]
    rows = np.bincount(tf, minlength=B)
    failed = np.zeros(B, dtype=bool)
    for v in range(1, V):
        cols = [acc[:, v - col0] for _, _, acc, col0 in blocks]
        per_row = [popcount(c) if bits else c.sum(1) for c in cols]  # children of each tuple
        rows = rows + sum(np.bincount(b[1], weights=n, minlength=B) for b, n in zip(blocks, per_row)).astype(np.int64)
        over = rows > max_edges
        if over.any():  # the frames that would not fit drop out before their children are written
            failed |= over
            rows[over] = 0
            keep = [~over[tf] for _, tf, _, _ in blocks]
            blocks = [(T[k], tf[k], acc[k], col0) for (T, tf, acc, col0), k in zip(blocks, keep)]
            cols = [c[k] for c, k in zip(cols, keep)]
        parts = []
        for (T, tf, acc, col0), col in zip(blocks, cols):
            p, j = _children(col, bits, layout.width)
            g = layout.offsets[tf[p], v] + j
            child = T[p]
            child[:, v] = g
            parts.append((child, tf[p], acc[p, v + 1 - col0:] & table[g, v + 1:]))
        blocks.append((*(np.concatenate(x) for x in zip(*parts)), v + 1))
    T, tf = (np.concatenate([b[i] for b in blocks]) for i in (0, 1))
    return T, tf, failed


def greedy_clique_sizes(tables: CompatTables, layout: NodeLayout) -> np.ndarray:
    """(B,) size of a pairwise-compatible node set per frame, grown greedily from every valid node.

    A set of m such nodes has 2^m subsets, all pairwise-consistent tuples, so the exact growth of a
    frame with ``2 ** size > max_edges`` must fail: this lower bound lets it be skipped.
    """
    B, V = layout.counts.shape
    seeds = np.nonzero(layout.valid)[0]
    acc = tables.dense[seeds]  # (S, V, n), fancy indexing copies
    size = np.ones(seeds.size, dtype=np.int64)
    for w in range(1, V):
        ok = acc[:, w] & (layout.view[seeds] < w)[:, None]
        has = np.nonzero(ok.any(1))[0]
        k = np.argmin(np.where(ok[has], tables.error[seeds[has], w], np.inf), 1)
        g = layout.offsets[layout.frame[seeds[has]], w] + k
        acc[has] &= tables.dense[g]
        size[has] += 1
    out = np.zeros(B, dtype=np.int64)
    np.maximum.at(out, layout.frame[seeds], size)
    return out


@dataclass
class _Chains:
    """Mutable state of :func:`grow_dominant` (one frame): C chains, sorted by the view of their 2nd node."""

    members: np.ndarray  # (C, V) global ids or DUSTBIN
    seed: np.ndarray  # (C, 2) the seed pair, first node in the earlier view
    n_real: np.ndarray  # (C,)
    err_sum: np.ndarray  # (C,) summed pair error over all member pairs, px^2
    alive: np.ndarray  # (C,) bool, seeded from a surviving 1-node tuple and not capped away
    start: np.ndarray  # (V + 1,) chains seeded at view s: [start[s], start[s + 1])
    acc: np.ndarray  # (R, n) summed pair error of chain c towards node k of view w > s(c) in row
    #                  row0[c] + w (each chain's later views are consecutive rows), inf if a member is incompatible
    row0: np.ndarray  # (C,)


def _seed_chains(tables: CompatTables, layout: NodeLayout, frame: int) -> _Chains:
    """One chain per compatible pair of the frame's nodes (not yet alive)."""
    V, n = layout.counts.shape[1], layout.width
    a, w, k = np.nonzero(tables.dense[layout.frame == frame])
    order = np.argsort(w, kind="stable")
    a, w, k = a[order] + int(layout.offsets[frame, 0]), w[order], k[order]
    b = layout.offsets[frame, w] + k
    C = a.size
    members = np.full((C, V), DUSTBIN, dtype=np.int64)
    members[np.arange(C), layout.view[a]] = a
    members[np.arange(C), w] = b
    later = V - w - 1  # rows of each chain
    row0 = np.cumsum(later) - later - w - 1
    return _Chains(members=members, seed=np.stack([a, b], 1), n_real=np.full(C, 2, dtype=np.int64),
                   err_sum=tables.error[a, w, k], alive=np.zeros(C, dtype=bool),
                   start=np.searchsorted(w, np.arange(V + 1)),
                   acc=np.empty((int(later.sum()), n), dtype=tables.error.dtype), row0=row0)


def _extend_chains(ch: _Chains, tables: CompatTables, v: int, n_v: int, first: int, confident: float) -> None:
    """Chains seeded before view v take their best node of view v (lowest summed error), if confident."""
    act = int(ch.start[v])
    added = ch.acc[ch.row0[:act] + v, :n_v]
    n_real = ch.n_real[:act]
    screen = np.where(ch.alive[:act], confident * n_real * (1 + SCREEN_SLACK), -1.0)
    rows = np.nonzero((added <= screen[:, None]).any(1))[0]
    sub = added[rows]
    cand = np.isfinite(sub) & (sub / n_real[rows, None].astype(sub.dtype) <= confident)
    take = cand.any(1)
    c, sub, cand = rows[take], sub[take], cand[take]
    best = np.argmin(np.where(cand, sub, np.inf), 1)
    g = first + best
    ch.members[c, v] = g
    ch.err_sum[c] = ch.err_sum[c] + sub[np.arange(c.size), best]
    ch.n_real[c] += 1
    V = ch.members.shape[1]
    if v + 1 < V:  # each grown chain adds its new node's error rows to its later views' rows (in place)
        idx = ((ch.row0[c] + v + 1)[:, None] + np.arange(V - v - 1)).reshape(-1)
        rows = tables.error[g, v + 1:].reshape(-1, ch.acc.shape[1])
        torch.from_numpy(ch.acc).index_add_(0, torch.from_numpy(idx), torch.from_numpy(rows))  # ~25% faster than +=


def _start_chains(ch: _Chains, tables: CompatTables, low: np.ndarray, lo: int, v: int) -> None:
    """The chains seeded at view v come alive if their first node's 1-node tuple exists; their sums start."""
    new = np.arange(ch.start[v], ch.start[v + 1])
    ch.alive[new] = low[ch.seed[new, 0] - lo]
    if new.size:  # the rows of chains seeded at v are consecutive, view-minor
        seeds = ch.seed[new]
        first = int(ch.row0[new[0]]) + v + 1
        sums = tables.error[seeds[:, 0], v + 1:] + tables.error[seeds[:, 1], v + 1:]
        ch.acc[first: first + sums.shape[0] * sums.shape[1]] = sums.reshape(-1, ch.acc.shape[1])


def _cap(ch: _Chains, layout: NodeLayout, frame: int, low: np.ndarray, empty: bool, v: int, max_edges: int
         ) -> bool:
    """Keep the ``max_edges`` partial tuples with the lowest mean pair error (ties: growth order).

    Tuples with <= 1 node rank first. Updates ``low`` and ``ch.alive`` in place; returns whether the
    empty tuple survives.
    """
    lo = int(layout.offsets[frame, 0])
    nodes = np.nonzero(low)[0] + lo
    chains = np.nonzero(ch.alive[: ch.start[v + 1]])[0]
    n_low = int(empty) + nodes.size
    T = np.full((n_low + chains.size, ch.members.shape[1]), DUSTBIN, dtype=np.int64)
    T[np.arange(int(empty), n_low), layout.view[nodes]] = nodes
    T[n_low:] = ch.members[chains]  # views after v are still dustbins
    n_real = ch.n_real[chains]
    pairs = (n_real * (n_real - 1) // 2).astype(ch.err_sum.dtype)
    mean = np.concatenate([np.full(n_low, LOW_TUPLE_RANK_ERROR, dtype=ch.err_sum.dtype), ch.err_sum[chains] / pairs])
    rank = np.empty(T.shape[0], dtype=np.int64)
    rank[tuple_order(_to_local(T, layout.offsets[frame]))] = np.arange(T.shape[0])
    keep = np.zeros(T.shape[0], dtype=bool)
    keep[np.lexsort((rank, mean))[:max_edges]] = True
    low[nodes - lo] = keep[int(empty):n_low]
    ch.alive[chains] = keep[n_low:]
    return empty and bool(keep[0])


def _to_local(T: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Global ids (P, V) of one frame with view offsets (V,) -> local indices (DUSTBIN kept)."""
    return np.where(T >= 0, T - offsets, DUSTBIN)


def grow_dominant(tables: CompatTables, layout: NodeLayout, frame: int, max_edges: int, confident: float
                  ) -> tuple[np.ndarray, bool]:
    """Dominant growth of one frame: (C, V) global ids of its tuples with >= 2 real nodes, in growth order,
    and whether the cap dropped some.

    Tuples with <= 1 real node branch exactly (dustbin and every compatible node); the others take,
    in each later view, their compatible node of lowest summed pair error if its mean pair error with
    the members is <= ``confident`` (px^2), else the dustbin. When the partial tuples exceed
    ``max_edges`` after a view, those with the lowest mean pair error are kept (<= 1 real node first).
    """
    counts, offsets = layout.counts[frame], layout.offsets[frame]
    ch = _seed_chains(tables, layout, frame)
    lo = int(offsets[0])
    low = np.zeros(int(counts.sum()), dtype=bool)  # whether each node's 1-node tuple exists
    low[: counts[0]] = layout.valid[lo: lo + counts[0]]
    empty, capped = True, False
    for v in range(1, counts.size):
        if counts[v] == 0:
            continue
        _extend_chains(ch, tables, v, int(counts[v]), int(offsets[v]), confident)
        _start_chains(ch, tables, low, lo, v)
        if empty:
            low[offsets[v] - lo: offsets[v] - lo + counts[v]] = True
        if int(empty) + int(low.sum()) + int(ch.alive[: ch.start[v + 1]].sum()) > max_edges:
            empty, capped = _cap(ch, layout, frame, low, empty, v, max_edges), True
    T = ch.members[ch.alive]
    return T[tuple_order(_to_local(T, offsets))], capped


def grow_tuples(layout: NodeLayout, a: np.ndarray, b: np.ndarray, error: np.ndarray, compat: np.ndarray,
                max_edges: int, confident: float, max_exact_clique: int = 0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pairwise-consistent V-tuples with >= 2 real nodes of every frame, and how each frame was grown.

    Per frame: exact (every pairwise-consistent tuple), unless the frame holds a pairwise-compatible
    set of more than ``max_exact_clique`` nodes (0: no such limit; :func:`greedy_clique_sizes`) or its
    partial tuples would exceed ``max_edges``; then :func:`grow_dominant`.

    Args:
        layout: the nodes of B frames.
        a, b: (Q,) node pairs of one frame with ``view(a) < view(b)``; error: (Q,) their pair error
            px^2; compat: (Q,) bool, they pass the pre-filter.
        max_edges: cap on partial tuples per frame.
        confident: px^2, the dominant growth's mean pair error bound.
        max_exact_clique: largest compatible node set grown exactly (0: any).

    Returns:
        ``(T, tf, truncated, dominant)``: T (E, V) global node ids or DUSTBIN, frame-major and each
        frame's tuples in growth order; tf (E,) their frames; truncated (B,) bool, the frames where
        ``max_edges`` dropped tuples; dominant (B,) bool, the frames grown by :func:`grow_dominant`.
    """
    B, V = layout.counts.shape
    tables = compat_tables(layout, a, b, error, compat)
    truncated = np.zeros(B, dtype=bool)
    dominant = np.zeros(B, dtype=bool)
    by_clique = 0 < max_exact_clique < V
    if 2 ** V > max_edges or by_clique:
        size = greedy_clique_sizes(tables, layout)
        dominant = size > max_exact_clique if by_clique else dominant
        if 2 ** V > max_edges:  # a clique of m nodes proves >= 2^m partial tuples: the exact growth would fail
            truncated = (size >= int(max_edges).bit_length()) & ~dominant
            dominant = dominant | truncated
    parts, frames = [], []
    if not dominant.all():
        T, tf, failed = grow_exact(tables, layout, np.nonzero(~dominant)[0], max_edges)
        truncated |= failed
        dominant |= failed
        multi = (T >= 0).sum(1) >= 2
        parts, frames = [T[multi]], [tf[multi]]
    for f in np.nonzero(dominant)[0]:
        T_f, capped = grow_dominant(tables, layout, int(f), max_edges, confident)
        truncated[f] |= capped
        parts.append(T_f)
        frames.append(np.full(T_f.shape[0], f, dtype=np.int64))
    if not parts:
        return np.zeros((0, V), dtype=np.int64), np.zeros(0, dtype=np.int64), truncated, dominant
    T, tf = np.concatenate(parts), np.concatenate(frames)
    order = np.argsort(tf, kind="stable")
    return T[order], tf[order], truncated, dominant
