"""Timing helper shared by the benchmark scripts (run them from anywhere: ``python benchmarks/bench_x.py``)."""

from __future__ import annotations

import statistics
import time


def timeit(fn, repeats: int, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in milliseconds."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)
