"""Small helpers for ``testbed bench``: a result row and a median timer."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["BenchRow", "median_time"]


@dataclass(frozen=True)
class BenchRow:
    """One figure of the benchmark table.

    Attributes:
        name: what was measured.
        value: the measured figure.
        unit: its unit (``us``, ``ms``, ``s``, ``x``, ...).
        target: the goal as text (``<= 20 us``), empty when there is none.
        ok: whether the goal was met (None when there is no goal).
        how: how it was measured (the call or command).
    """

    name: str
    value: float
    unit: str
    target: str = ""
    ok: bool | None = None
    how: str = ""


def median_time(fn: Callable[[], object], repeat: int = 2000, warmup: int = 50) -> float:
    """Median wall time of one call of ``fn`` [s], over ``repeat`` calls after ``warmup``."""
    for _ in range(warmup):
        fn()
    times = np.empty(repeat)
    clock = time.perf_counter
    for i in range(repeat):
        t0 = clock()
        fn()
        times[i] = clock() - t0
    return float(np.median(times))
