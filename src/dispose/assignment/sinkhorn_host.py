"""Host (numpy) run of the log-domain Sinkhorn sweep, for CPU scores that need no gradient.

The log-domain update of view v (:func:`dispose.assignment.sinkhorn.log_domain_sweeps`)

    u += (target_v - mask_v * logsumexp_group(u, group_v))[group_v]

costs ~12 eager ATen calls, each with a few microseconds of dispatch that dwarf the
arithmetic on a few hundred hyperedges. Here the same update runs on numpy arrays
with the edges of every view pre-sorted by group (``np.ufunc.reduceat`` over
contiguous segments): the same per-group max shift (a finite one where a group holds only
``-inf``, whose edges stay ``-inf``), the same ``SUM_FLOOR`` before the log, the same Gauss-Seidel order, so
the result equals the torch sweep up to float rounding (tested to 1e-12) and stays
in the log domain: no exp of an unshifted score, never NaN or Inf for finite input.

Only used without autograd (inference, benchmarks); training keeps the torch sweep.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


# Shift of a group whose edges are all -inf: finite, below any finite score (they are clamped to
# +-1e6, sinkhorn.SCORE_LIMIT), so that -inf - shift stays -inf and no inf - inf occurs.
EMPTY_SHIFT = -1.0e300


@dataclass(frozen=True)
class SegmentTables:
    """Per-view segment layout of one plan's groups (numpy, score-independent).

    For view v, the E' edges sorted by group form K_v contiguous segments (one per non-empty
    group).

    Attributes:
        order: V arrays (E',) int64, the edges sorted by their group in view v (stable).
        starts: V arrays (K_v,) int64, the first sorted position of every segment.
        segment_of_sorted: V arrays (E',) int64, the segment of every sorted position.
        segment_of_edge: V arrays (E',) int64, the segment of every edge (original order).
        target: V arrays (K_v,) float, the segments' log target masses (0 where unconstrained).
        mask: V arrays (K_v,) float, 1 where a segment's marginal is enforced, else 0.
    """

    order: tuple[np.ndarray, ...]
    starts: tuple[np.ndarray, ...]
    segment_of_sorted: tuple[np.ndarray, ...]
    segment_of_edge: tuple[np.ndarray, ...]
    target: tuple[np.ndarray, ...]
    mask: tuple[np.ndarray, ...]


def build_segment_tables(groups: np.ndarray, target: np.ndarray, mask: np.ndarray) -> SegmentTables:
    """Segments of a plan: ``groups`` (V, E') group ids, ``target`` / ``mask`` (V, G) per group.

    One stable sort of the (view, group) keys of all views at once; view v's rows are then the
    sorted positions v * E' .. (v + 1) * E' - 1 and its segments the ones starting there.
    """
    V, E_all = groups.shape
    keys = (groups + (np.arange(V) * target.shape[1])[:, None]).ravel()  # (V * E',) unique over views
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    new = np.empty(sorted_keys.shape, dtype=bool)
    new[:1] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    segment_of_sorted = np.cumsum(new) - 1
    segment_of_flat = np.empty_like(segment_of_sorted)
    segment_of_flat[order] = segment_of_sorted
    seg_target, seg_mask = target.ravel()[sorted_keys[starts]], mask.ravel()[sorted_keys[starts]]
    first = np.searchsorted(starts, np.arange(V + 1) * E_all)  # (V + 1,) first segment of each view
    rows = [slice(v * E_all, (v + 1) * E_all) for v in range(V)]
    segs = [slice(first[v], first[v + 1]) for v in range(V)]
    return SegmentTables(
        order=tuple(order[r] - v * E_all for v, r in enumerate(rows)),
        starts=tuple(starts[k] - v * E_all for v, k in enumerate(segs)),
        segment_of_sorted=tuple(segment_of_sorted[r] - first[v] for v, r in enumerate(rows)),
        segment_of_edge=tuple(segment_of_flat[r] - first[v] for v, r in enumerate(rows)),
        target=tuple(seg_target[k] for k in segs), mask=tuple(seg_mask[k] for k in segs))


def host_log_sweeps(tab: SegmentTables, u: np.ndarray, num_iters: int, sum_floor: float) -> np.ndarray:
    """``num_iters`` log-domain sweeps of start scores ``u`` (E',) -> new (E',) array (``u`` is kept)."""
    u = u.copy()
    if u.size == 0:
        return u
    views = tuple(zip(tab.order, tab.starts, tab.segment_of_sorted, tab.segment_of_edge, tab.target, tab.mask))
    for _ in range(num_iters):
        for order, starts, seg_sorted, seg_edge, target, mask in views:
            xs = u.take(order)
            # per-group max shift; a group of -inf edges only gets the finite EMPTY_SHIFT (its edges
            # stay -inf whatever its update, so this matches the torch sweep's shift of 0 there)
            shift = np.maximum(np.maximum.reduceat(xs, starts), EMPTY_SHIFT)
            sums = np.add.reduceat(np.exp(xs - shift.take(seg_sorted)), starts)
            lse = np.log(np.maximum(sums, sum_floor)) + shift
            u += (target - mask * lse).take(seg_edge)
    return u
