"""``dispose bench``: speed and memory benchmarks; prints a table and writes JSON rows."""
from __future__ import annotations

import json
import platform

from dispose.bench.timing import peak_rss_mib
from dispose.cli.common import provenance, set_threads, write_json
from dispose.data.paths import default_data_root


def _print_rows(rows: list[dict]) -> None:
    """One aligned table per kind of row (``bench`` key, and solver rows apart)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r.get("bench"), "solver" in r, "error" in r), []).append(r)
    for group in groups.values():
        _print_table(group)
        print()


def _print_table(rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    def fmt(v):
        return f"{v:.3f}" if isinstance(v, float) else str(v)
    width = {k: max(len(k), *(len(fmt(r.get(k, ""))) for r in rows)) for k in keys}
    print("  ".join(k.rjust(width[k]) for k in keys))
    for r in rows:
        print("  ".join(fmt(r.get(k, "")).rjust(width[k]) for k in keys))


def run(args) -> int:
    set_threads(args.threads)
    what = ("sinkhorn", "stage1", "solvers", "pipeline") if args.what == "all" else (args.what,)
    rows: list[dict] = []
    for w in what:
        if w == "solvers":
            from dispose.bench.solvers import bench_solvers_shelf, bench_solvers_synthetic
            views, people = ((3, 5), (1, 4)) if args.quick else ((3, 5, 8, 31), (1, 4, 10))
            part = bench_solvers_synthetic(views, people, frames=3 if args.quick else 10)
            shelf = default_data_root() / "shelf"
            if shelf.is_dir():
                part += bench_solvers_shelf(shelf, max_frames=10 if args.quick else None)
        elif w == "sinkhorn":
            from dispose.bench.stage1 import bench_sinkhorn_rows
            part = bench_sinkhorn_rows(quick=args.quick)
        elif w == "stage1":
            from dispose.bench.stage1 import bench_stage1_rows
            part = bench_stage1_rows(quick=args.quick)
        else:
            from dispose.bench.pipeline import bench_pipeline_rows
            part = bench_pipeline_rows(quick=args.quick, threads=args.threads)
        print(f"\n== bench {w} ==")
        _print_rows(part)
        rows += part
    meta = {**provenance(getattr(args, "argv", None)), "machine": platform.machine(), "quick": bool(args.quick),
            "peak_rss_mib": peak_rss_mib()}
    print(f"\n{json.dumps(meta)}")
    write_json(args.json, {"meta": meta, "rows": rows})
    return 0
