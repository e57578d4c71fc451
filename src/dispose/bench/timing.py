"""Timing helpers: median wall-clock of repeated calls, peak resident memory."""
from __future__ import annotations

import resource
import statistics
import time
from typing import Callable


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict:
    """Median / min / mean wall-clock milliseconds of ``fn()`` over ``repeats`` calls after ``warmup``."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(1000.0 * (time.perf_counter() - t0))
    return {"median_ms": statistics.median(samples), "min_ms": min(samples), "mean_ms": statistics.fmean(samples),
            "repeats": repeats}


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, MiB (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
