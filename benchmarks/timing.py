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


def wall_and_cpu(fn: Callable[[], object]) -> tuple[float, float]:
    """Wall and process-CPU seconds of one call of ``fn``.

    The CPU time is the robust figure on a shared machine for single-threaded work (one torch thread,
    MuJoCo single-threaded): it excludes the time spent waiting for a core.
    """
    start, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - start, time.process_time() - cpu


class Interleaved:
    """Best and median of timings of several variants measured in turn (``add`` per repeat), wall and CPU.

    Interleaving the variants within each repeat exposes them to the same load on a noisy machine.
    """

    def __init__(self, kinds) -> None:
        self.wall: dict[str, list[float]] = {kind: [] for kind in kinds}
        self.cpu: dict[str, list[float]] = {kind: [] for kind in kinds}

    def add(self, kind: str, wall: float, cpu: float) -> None:
        self.wall[kind].append(wall)
        self.cpu[kind].append(cpu)

    def best(self) -> dict[str, float]:
        return {kind: min(v) for kind, v in self.wall.items()}

    def median(self) -> dict[str, float]:
        return {kind: sorted(v)[len(v) // 2] for kind, v in self.wall.items()}

    def best_cpu(self) -> dict[str, float]:
        return {kind: min(v) for kind, v in self.cpu.items()}
