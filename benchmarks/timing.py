"""Timing helper shared by the benchmarks."""

from __future__ import annotations

import time


def best_time(fn, repeats: int):
    """(the last result of fn(), the best wall time in seconds over ``repeats`` calls)."""
    result, best = None, float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return result, best
