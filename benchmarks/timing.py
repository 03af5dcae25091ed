"""Timing helper shared by the benchmark scripts (run as ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 2, best: bool = False) -> float:
    """Median (or, with ``best``, minimum) seconds per call of ``fn`` over ``repeats`` (after ``warmup``).

    The minimum is reported alongside the median because this shared 2-core machine has noisy
    neighbours: the median moves by ±30 % between runs, the minimum by a few per cent.
    """
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    samples.sort()
    return samples[0] if best else samples[len(samples) // 2]
