"""Timing helpers: median wall-clock of repeated calls, peak resident memory."""
from __future__ import annotations

import statistics
import sys
import time
from typing import Callable, Optional

try:
    import resource  # POSIX
except ImportError:  # Windows: no peak-memory figure (None)
    resource = None

# ru_maxrss is in KiB on Linux and in bytes on macOS
MAXRSS_BYTES_PER_UNIT = 1 if sys.platform == "darwin" else 1024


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


def _maxrss_mib(who: str) -> Optional[float]:
    if resource is None:
        return None
    usage = resource.getrusage(getattr(resource, who))
    return usage.ru_maxrss * MAXRSS_BYTES_PER_UNIT / 2.0 ** 20


def peak_rss_mib() -> Optional[float]:
    """Peak resident set size of this process so far, MiB; None where the platform has no ``resource``
    module (Windows)."""
    return _maxrss_mib("RUSAGE_SELF")


def children_peak_rss_mib() -> Optional[float]:
    """The largest peak resident set size of this process's finished child processes (e.g. the workers of
    a closed :class:`~dispose.pipeline.parallel.ParallelRunner`), MiB; None without ``resource``."""
    return _maxrss_mib("RUSAGE_CHILDREN")
