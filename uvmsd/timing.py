"""Loop timing: the sleep-then-spin wait and the per-tick statistics.

The control thread records each tick's wake-up error (how late it woke after its deadline) and
compute time (wake to the end of the tick) into preallocated arrays: a ring of the last
``window`` ticks for the live status and a histogram of the whole run (0.1 us bins up to 20 ms,
plus the exact maximum) for the exit summary. Percentiles are computed off the control thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

BIN_US = 0.1
BINS = 200_000  # 0.1 us .. 20 ms; the last bin collects everything beyond


def wait_until(deadline_ns: int, spin_ns: int, clock=time.monotonic_ns,
               before: Callable[[float], None] | None = None) -> int:
    """Sleep until ``spin_ns`` before ``deadline_ns`` (monotonic ns), call ``before(deadline
    s)`` when given, then spin to the deadline; returns the wake-up time (ns, >= the deadline;
    later when ``before`` ran past it). Real-time; holds the GIL only while spinning."""
    now = clock()
    rest = deadline_ns - spin_ns - now
    if rest > 0:
        time.sleep(rest * 1e-9)
    if before is not None:
        before(deadline_ns * 1e-9)
    now = clock()
    while now < deadline_ns:
        now = clock()
    return now


class TimingStats:
    """Wake-up error and compute time per tick (us), overruns and skipped ticks.

    ``record`` is real-time (no allocation beyond float temporaries); everything else runs
    off the control thread and may read a slightly torn window (cosmetic only).
    """

    def __init__(self, window: int):
        self.window = max(int(window), 1)
        self.wake = np.zeros(self.window)
        self.compute = np.zeros(self.window)
        self.wake_hist = np.zeros(BINS, np.int64)
        self.compute_hist = np.zeros(BINS, np.int64)
        self.count = 0
        self.overruns = 0
        self.skipped = 0
        self.wake_max = 0.0
        self.compute_max = 0.0

    def record(self, wake_us: float, compute_us: float) -> None:
        """One tick (real-time)."""
        j = self.count % self.window
        self.wake[j] = wake_us
        self.compute[j] = compute_us
        b = int(wake_us * 10.0)
        self.wake_hist[b if 0 <= b < BINS else (BINS - 1 if b > 0 else 0)] += 1
        b = int(compute_us * 10.0)
        self.compute_hist[b if 0 <= b < BINS else (BINS - 1 if b > 0 else 0)] += 1
        if wake_us > self.wake_max:
            self.wake_max = wake_us
        if compute_us > self.compute_max:
            self.compute_max = compute_us
        self.count += 1

    def window_stats(self) -> dict[str, float]:
        """p50/p99/max of the last ``window`` ticks (us; not real-time)."""
        n = min(self.count, self.window)
        if n == 0:
            return {k: float("nan") for k in ("wake_p50_us", "wake_p99_us", "wake_max_us",
                                              "compute_p50_us", "compute_p99_us",
                                              "compute_max_us")}
        wake, compute = self.wake[:n].copy(), self.compute[:n].copy()
        w50, w99 = _p50_p99(wake)
        c50, c99 = _p50_p99(compute)
        return {"wake_p50_us": w50, "wake_p99_us": w99,
                "wake_max_us": float(wake.max()), "compute_p50_us": c50,
                "compute_p99_us": c99, "compute_max_us": float(compute.max())}

    def run_stats(self) -> dict[str, float]:
        """p50/p99/max over the whole run (us, 0.1 us resolution; not real-time)."""
        return {
            "wake_p50_us": _hist_percentile(self.wake_hist, 50),
            "wake_p99_us": _hist_percentile(self.wake_hist, 99),
            "wake_max_us": self.wake_max,
            "compute_p50_us": _hist_percentile(self.compute_hist, 50),
            "compute_p99_us": _hist_percentile(self.compute_hist, 99),
            "compute_max_us": self.compute_max,
        }


def _p50_p99(a: np.ndarray) -> tuple[float, float]:
    """The 50th and 99th percentiles of ``a`` (linearly interpolated, as ``np.percentile``),
    partitioning ``a`` in place: ~6x cheaper than ``np.percentile``, whose ~0.2 ms per 10,000
    samples (and ~5-12 ms for its first call, which imports ``numpy.ma``) the supervisor held
    the GIL for while the control thread woke."""
    last = len(a) - 1
    pos = (0.5 * last, 0.99 * last)
    lo = [int(h) for h in pos]
    a.partition(sorted({k for i in lo for k in (i, min(i + 1, last))}))
    p50, p99 = (float(a[i] + (h - i) * (a[min(i + 1, last)] - a[i]))
                for i, h in zip(lo, pos, strict=True))
    return p50, p99


def _hist_percentile(hist: np.ndarray, p: float) -> float:
    total = int(hist.sum())
    if total == 0:
        return float("nan")
    k = int(np.searchsorted(np.cumsum(hist), p / 100.0 * total))
    return (min(k, BINS - 1) + 1) * BIN_US  # upper edge of the bin: never optimistic


def percentiles(samples_us: np.ndarray) -> dict[str, float]:
    """p50/p99/max of an array of samples (us)."""
    if len(samples_us) == 0:
        return {"p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    p50, p99 = np.percentile(samples_us, (50, 99))
    return {"p50_us": float(p50), "p99_us": float(p99), "max_us": float(np.max(samples_us))}
