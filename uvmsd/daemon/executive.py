"""The control thread: a multirate cyclic executive on absolute deadlines.

Each fast tick: wait for the deadline (sleep, then spin the last ``spin_us``), read the backend
(the simulated plant advances to now IN this thread), run :meth:`DaemonTick.tick`, write the
command, hand the tick's record to the telemetry ring (a shared-memory slot: no serialization
here), record the timing. Deadlines advance by whole periods (``next += period``); a tick that
ends after the next deadline is an overrun, and deadlines lost entirely are skipped (counted)
rather than run late one after another, so the phase of the slow task is kept.

Nothing else runs on this thread, and nothing CPU-heavy runs beside it in the process: the
supervisor (status, sd_notify, commands) wakes a few times a second for microseconds.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from ..backend import Backend
from ..config.loop import RealtimeConfig
from .rt import StepReport, thread_setup
from .tick import DaemonTick
from .timing import TimingStats, wait_until


class Executive:
    """Runs ``tick`` at ``rate_hz`` against ``backend`` on its own thread (``start``/``join``).

    ``abort()`` (any thread) ends the loop at the next tick with the safe action. ``done`` is set
    when the thread has ended; ``error`` holds an exception that ended it (the safe action is
    still written). ``last_tick_ns`` (monotonic) says when the last tick finished.
    """

    def __init__(self, backend: Backend, tick: DaemonTick, rate_hz: float, rt: RealtimeConfig,
                 link: Any = None, window: int = 5000, clock=time.monotonic_ns):
        self.backend, self.tick, self.rt, self.link = backend, tick, rt, link
        self.period_ns = int(round(1e9 / rate_hz))
        self.dt = self.period_ns * 1e-9
        self.clock = clock
        self.stats = TimingStats(window)
        self.reports: list[StepReport] = []
        self.done = threading.Event()
        self.started = threading.Event()
        self.error: BaseException | None = None
        self.last_tick_ns = 0
        self._abort = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the control thread (not real-time)."""
        self._thread = threading.Thread(target=self._run, name="uvmsd-control", daemon=True)
        self._thread.start()

    def abort(self) -> None:
        """Stop at the next tick with the safe action (any thread)."""
        self._abort = True

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the thread; True when it has ended."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self.done.is_set()

    def _run(self) -> None:
        rt = self.rt
        self.reports = thread_setup(rt.priority, tuple(rt.cpus), rt.timer_slack_ns)
        backend, tick, stats, clock = self.backend, self.tick, self.stats, self.clock
        link = self.link if getattr(self.link, "active", True) else None
        period, spin, dt = self.period_ns, int(rt.spin_us * 1e3), self.dt
        t = clock() * 1e-9
        try:
            deadline = clock() + period
            i = 0
            self.started.set()
            while not self._abort:
                now = wait_until(deadline, spin, clock)
                t = now * 1e-9
                meas = backend.read(t, dt)
                backend.write(t, dt, tick.tick(i, t, meas))
                written = clock()
                wake_us = (now - deadline) * 1e-3
                if link is not None:
                    rec = link.claim()
                    if rec is not None:
                        tick.fill(rec, wake_us, (written - now) * 1e-3)
                        link.commit()
                end = clock()
                stats.record(wake_us, (end - now) * 1e-3)
                self.last_tick_ns = end
                if tick.finished:
                    break
                deadline += period
                i += 1
                if end > deadline:
                    stats.overruns += 1
                    while deadline + period <= end:  # whole periods lost: skip them
                        deadline += period
                        i += 1
                        stats.skipped += 1
        except BaseException as e:  # noqa: BLE001 - the actuators must get the safe action
            self.error = e
        finally:
            try:
                backend.write(t, dt, tick.safe_command())
            finally:
                self.done.set()
