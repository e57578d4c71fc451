"""Host (numpy) run of the log-domain Sinkhorn sweep, for CPU scores that need no gradient.

The log-domain update of view v (:func:`dispose.assignment.sinkhorn.log_domain_sweeps`)

    u += (target_v - mask_v * logsumexp_group(u, group_v))[group_v]

costs ~12 eager ATen calls, each with a few microseconds of dispatch that dwarf the
arithmetic on a few hundred hyperedges. Here the same update runs on numpy arrays
with the edges of every view pre-sorted by group (``np.ufunc.reduceat`` over
contiguous segments): the same per-group max shift (a finite one where a group holds
only ``-inf``, whose edges stay ``-inf``), the same ``SUM_FLOOR`` before the log, the
same Gauss-Seidel order, so the result equals the torch sweep up to float rounding (tested to 1e-12) and stays
in the log domain: no exp of an unshifted score, never NaN or Inf for finite input.

Only used without autograd (inference, benchmarks); training keeps the torch sweep.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def empty_shift(dtype: np.dtype) -> float:
    """Shift of a group whose edges are all -inf: finite in ``dtype`` and far below any finite score
    (they are clamped to +-1e6, ``sinkhorn.SCORE_LIMIT``), so that -inf - shift stays -inf and no
    inf - inf occurs (half the dtype's most negative value: -1.7e38 in float32, -9e307 in float64)."""
    return float(np.finfo(dtype).min) / 2


@dataclass(frozen=True)
class SegmentTables:
    """Per-view segment layout of one plan's groups (numpy, score-independent).

    For view v, the edges in enforced groups, sorted by group, form K_v contiguous segments
    (one per non-empty enforced group); edges of unenforced groups are not touched in view v.

    Attributes:
        order: V arrays (P_v,) int64, the edges of enforced groups sorted by group (stable).
        starts: V arrays (K_v,) int64, the first sorted position of every segment.
        segment: V arrays (P_v,) int64, the segment of every sorted position.
        target: V arrays (K_v,) float, the segments' log target masses.
    """

    order: tuple[np.ndarray, ...]
    starts: tuple[np.ndarray, ...]
    segment: tuple[np.ndarray, ...]
    target: tuple[np.ndarray, ...]


def build_segment_tables(groups: np.ndarray, target: np.ndarray, mask: np.ndarray) -> SegmentTables:
    """Segments of a plan: ``groups`` (V, E') group ids, ``target`` / ``mask`` (V, G) per group.

    One stable sort of the (view, group) keys of all views at once, over the edges whose group is
    enforced (the others are not rescaled in that view); view v's entries are then a contiguous
    run of the sorted keys, and its segments the ones starting there.
    """
    V, E_all = groups.shape
    G = target.shape[1]
    keys = (groups + (np.arange(V) * G)[:, None]).ravel()  # (V * E',) unique over views
    flat_edge = np.tile(np.arange(E_all), V)
    on = mask.ravel()[keys] > 0
    keys, flat_edge = keys[on], flat_edge[on]
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    new = np.empty(sorted_keys.shape, dtype=bool)
    new[:1] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    segment = np.cumsum(new) - 1
    bounds = np.searchsorted(sorted_keys, np.arange(V + 1) * G)  # (V + 1,) first entry of each view
    first = np.searchsorted(starts, bounds)  # (V + 1,) first segment of each view
    seg_target = target.ravel()[sorted_keys[starts]]
    rows = [slice(bounds[v], bounds[v + 1]) for v in range(V)]
    segs = [slice(first[v], first[v + 1]) for v in range(V)]
    return SegmentTables(
        order=tuple(flat_edge[order[r]] for r in rows),
        starts=tuple(starts[k] - bounds[v] for v, k in enumerate(segs)),
        segment=tuple(segment[r] - first[v] for v, r in enumerate(rows)),
        target=tuple(seg_target[k] for k in segs))


def host_log_sweeps(tab: SegmentTables, u: np.ndarray, num_iters: int, sum_floor: float) -> np.ndarray:
    """``num_iters`` log-domain sweeps of start scores ``u`` (E',) -> new (E',) array (``u`` is kept).

    Per view: ``y = u - shift`` per group, ``u = y + target - log(sum exp y)`` on the view's
    enforced edges (the same map as ``u += target - logsumexp``, without re-adding the shift).
    """
    u = u.copy()
    floor_shift = u.dtype.type(empty_shift(u.dtype))
    views = tuple((o, s, g, t) for o, s, g, t in zip(tab.order, tab.starts, tab.segment, tab.target) if o.size)
    for _ in range(num_iters):
        for order, starts, segment, target in views:
            xs = u.take(order)
            # per-group max shift; a group of -inf edges only gets the finite floor_shift (its edges
            # stay -inf whatever its update, so this matches the torch sweep's shift of 0 there)
            shift = np.maximum(np.maximum.reduceat(xs, starts), floor_shift)
            y = xs - shift.take(segment)
            sums = np.add.reduceat(np.exp(y), starts)
            u[order] = y + (target - np.log(np.maximum(sums, sum_floor))).take(segment)
    return u
