"""``dispose bench stage1`` / ``sinkhorn``: Stage I latency split and sparse vs dense Sinkhorn."""
from __future__ import annotations


from dispose.assignment.hypergraph import HypergraphConfig
from dispose.assignment.hypergraph_bench import bench_hypergraph
from dispose.assignment.sinkhorn_dense import bench_sinkhorn

# Dense tensors above this many entries are not built (memory grows as (N+1)^V).
MAX_DENSE_ENTRIES = 2_000_000
BYTES_PER_SCORE = 8  # float64


def bench_sinkhorn_rows(quick: bool = False) -> list[dict]:
    """Sparse (on a pruned support) vs dense (full tensor) Sinkhorn, 4 sweeps, N = 10 slots per view.

    ``sparse_ms``: the default log-domain kernel end to end (support checks + plan); the planned
    columns reuse one plan: the default kernel (numpy on the host), the same sweeps in torch (the
    training path) and the opt-in exp-domain kernel (``run_sinkhorn(kernel="auto")``).
    """
    rows = []
    cases = ((5, 300),) if quick else ((3, 100), (4, 200), (5, 300), (5, 1000), (6, 600))
    for V, E in cases:
        N = 10
        dense_entries = (N + 1) ** V
        if dense_entries > MAX_DENSE_ENTRIES:
            continue
        r = bench_sinkhorn(V=V, N=N, num_edges=E, num_iters=4, repeats=5 if quick else 20)
        rows.append({"bench": "sinkhorn", "V": V, "N": N, "edges": r.num_edges, "dense_entries": r.dense_entries,
                     "sparse_ms": 1000 * r.sparse_s, "sparse_planned_ms": 1000 * r.sparse_planned_s,
                     "sparse_planned_torch_ms": 1000 * r.sparse_planned_torch_s,
                     "sparse_planned_exp_ms": 1000 * r.sparse_planned_exp_s, "dense_ms": 1000 * r.dense_s,
                     "speedup": r.dense_s / r.sparse_s, "speedup_planned": r.dense_s / r.sparse_planned_s,
                     "speedup_planned_exp": r.dense_s / r.sparse_planned_exp_s,
                     "sparse_mib": r.num_edges * (V + 1) * BYTES_PER_SCORE / 2**20,
                     "dense_mib": r.dense_entries * BYTES_PER_SCORE / 2**20})
    return rows


def bench_hypergraph_rows(quick: bool = False) -> list[dict]:
    """Support size and build time against V and K (root candidates, J = 1)."""
    views, people = ((3, 5), (1, 4)) if quick else ((3, 5, 7, 10, 31), (1, 4, 10))
    out = []
    for mode in ("release", "scaled"):
        for row in bench_hypergraph(views, people, repeats=2 if quick else 5,
                                    cfg=HypergraphConfig(pairwise_mode=mode)):
            out.append({"bench": "hypergraph", "pairwise_mode": mode, **row})
    return out


def bench_stage1_rows(quick: bool = False) -> list[dict]:
    """Hypergraph support rows, then the full Stage I latency split (graph, Sinkhorn, denoiser, decode)."""
    rows = bench_hypergraph_rows(quick)
    try:
        from dispose.bench.stage1_model import bench_stage1_model_rows
    except ImportError:  # the Stage I model bench lands with the model
        return rows
    return rows + bench_stage1_model_rows(quick)
