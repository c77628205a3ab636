"""The benchmarks' shared timer (not a ``bench_*`` module, so ``python -m benchmarks`` does not run it)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def median_seconds(fn: Callable[[], object], repeats: int = 3, *, warmup: bool = False) -> float:
    """Median wall time of ``repeats`` calls of ``fn`` (the machine is shared: medians, not means); ``warmup``
    calls it once first, untimed (imports, compilation)."""
    if warmup:
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)
