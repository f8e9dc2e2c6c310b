"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_calls(fn: Callable[[], object], calls: int, warmup: int = 200) -> np.ndarray:
    """Wall time of each of ``calls`` calls of ``fn`` in microseconds (after a warm-up)."""
    for _ in range(warmup):
        fn()
    out = np.empty(calls)
    clock = time.perf_counter_ns
    for i in range(calls):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e3


def interleaved(
    fns: dict[str, Callable[[], object]], calls: int, rounds: int = 10
) -> dict[str, np.ndarray]:
    """Time several functions in alternating rounds so that machine noise hits them alike."""
    per_round = max(1, calls // rounds)
    samples: dict[str, list[np.ndarray]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            samples[name].append(time_calls(fn, per_round, warmup=50))
    return {name: np.concatenate(parts) for name, parts in samples.items()}


def stats(samples_us: np.ndarray) -> dict[str, float]:
    """Median and p99 (microseconds), rounded for reports."""
    return {
        "median_us": round(float(np.median(samples_us)), 2),
        "p99_us": round(float(np.percentile(samples_us, 99)), 2),
    }
