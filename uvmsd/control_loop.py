"""The control loop, the one every run goes through: read the measurements -> tick -> write the
command -> record, ticked by a clock. The clock is the only thing that differs between runs:

- :class:`RealTime`, the daemon's (and so the loop and HIL benches'): absolute deadlines
  (``next += period``) on CLOCK_MONOTONIC, sleep to ``spin_us`` before the deadline, let the
  backend prepare the tick (:meth:`~uvmsd.backend.Backend.prepare`: the simulated ODIN
  integrates its plant there, in time the loop would sleep, as a real plant moves on between
  ticks), then spin.
  A tick that ends after the next deadline is an overrun, and deadlines lost entirely are
  skipped (counted) rather than run late one after another, so the phase of the slow task is
  kept; the backend time is the wake-up time.
- :class:`LockStep`, `uvmsd sim`'s: simulated time ``t = i dt``, no waiting (faster than real
  time); the plant advances when the backend is read.

Outside the daemon package: `uvmsd sim` and the benches run it without loading the daemon.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from .backend import Backend, Command, Measurements
from .timing import TimingStats, wait_until


class Tick(Protocol):
    """What the loop ticks: :class:`~uvmsd.daemon.tick.DaemonTick`, or the lock-step run's."""

    finished: bool  # True: the loop ends after this tick

    def tick(self, i: int, t: float, meas: Measurements) -> Command:
        """The command of fast tick ``i`` at backend time ``t`` (s; real-time)."""
        ...

    def safe_command(self) -> Command:
        """The safe action, written when the loop ends however it ends."""
        ...


Prepare = Callable[[float], None]
"""``prepare(t)``: the backend's work before the tick at ``t`` (:meth:`Backend.prepare`)."""

Record = Callable[[int, float, float], None]
"""``record(i, wake_us, compute_us)`` after tick ``i``'s write: how late it woke after its
deadline and how long from the wake-up to the write returning (us)."""


class RealTime:
    """Absolute deadlines every ``1 / rate_hz`` on ``now`` (monotonic ns): sleep, then spin the
    last ``spin_us`` (real-time)."""

    running = True

    def __init__(self, rate_hz: float, spin_us: float = 0.0, now=time.monotonic_ns):
        self.period_ns = int(round(1e9 / rate_hz))
        self.dt = self.period_ns * 1e-9
        self.spin_ns = int(spin_us * 1e3)
        self.now = now
        self.i = 0
        self.deadline = 0

    def start(self) -> float:
        """The first deadline one period from now; returns the time now (s)."""
        now = self.now()
        self.i, self.deadline = 0, now + self.period_ns
        return now * 1e-9

    def wait(self, before: Prepare | None = None) -> tuple[float, int, int]:
        """Wait for the deadline of tick ``i``, calling ``before(deadline s)`` ahead of the
        last spin: its time (s), the wake-up (ns) and how late that was (ns)."""
        woke = wait_until(self.deadline, self.spin_ns, self.now, before)
        return woke * 1e-9, woke, woke - self.deadline

    def advance(self, end: int, stats: TimingStats) -> None:
        """The next deadline after a tick that ended at ``end`` (ns): an overrun when it has
        passed, and whole periods lost are skipped."""
        period = self.period_ns
        self.deadline += period
        self.i += 1
        if end > self.deadline:
            stats.overruns += 1
            while self.deadline + period <= end:
                self.deadline += period
                self.i += 1
                stats.skipped += 1


class LockStep:
    """``ticks`` ticks of simulated time ``t = i / rate_hz`` back to back; ``now`` (ns, wall)
    only times them."""

    def __init__(self, rate_hz: float, ticks: int, now=time.perf_counter_ns):
        self.dt = 1.0 / rate_hz
        self.ticks = ticks
        self.now = now
        self.i = 0

    @property
    def running(self) -> bool:
        """Ticks are left."""
        return self.i < self.ticks

    def start(self) -> float:
        """Simulated time 0."""
        self.i = 0
        return 0.0

    def wait(self, before: Prepare | None = None) -> tuple[float, int, int]:
        """Tick ``i``'s simulated time (s) after ``before(it)``, the wall time then (ns), never
        late."""
        t = self.i * self.dt
        if before is not None:
            before(t)
        return t, self.now(), 0

    def advance(self, end: int, stats: TimingStats) -> None:
        """The next tick."""
        self.i += 1


Clock = RealTime | LockStep


class ControlLoop:
    """``tick`` against ``backend`` on ``clock`` (see the module doc); ``run()`` on the calling
    thread until the tick is finished, the clock has run out or ``stop()`` is called (any
    thread). The safe action is written at the end whatever ended it; an exception propagates
    after that. ``last_tick_ns`` (clock ns) says when the last tick ended."""

    def __init__(self, backend: Backend, tick: Tick, clock: Clock, stats: TimingStats,
                 record: Record | None = None):
        self.backend, self.tick, self.clock, self.stats = backend, tick, clock, stats
        self.record = record
        self.last_tick_ns = 0
        self._stop = False

    def stop(self) -> None:
        """End the loop after the tick in progress (any thread)."""
        self._stop = True

    def run(self) -> None:
        """Read -> tick -> write -> record each tick (real-time)."""
        backend, tick, clock, stats, record = (self.backend, self.tick, self.clock, self.stats,
                                               self.record)
        now, dt = clock.now, clock.dt
        t = clock.start()
        try:
            while clock.running and not self._stop:
                i = clock.i
                t, woke, late = clock.wait(backend.prepare)
                backend.write(t, dt, tick.tick(i, t, backend.read(t, dt)))
                wake_us = late * 1e-3
                if record is not None:
                    record(i, wake_us, (now() - woke) * 1e-3)
                end = now()
                stats.record(wake_us, (end - woke) * 1e-3)
                self.last_tick_ns = end
                if tick.finished:
                    break
                clock.advance(end, stats)
        finally:
            backend.write(t, dt, tick.safe_command())
