"""The daemon's control thread: :class:`Executive` runs the one control loop
(:class:`~uvmsd.control_loop.ControlLoop`: read -> tick -> write -> record) on a
:class:`~uvmsd.control_loop.RealTime` clock on its own thread, with the tick's record handed to
the telemetry ring (a shared-memory slot: no serialization here). Nothing else runs on that
thread, and nothing CPU-heavy runs beside it in the process: the supervisor (status,
sd_notify, commands) wakes a few times a second for microseconds.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from ..backend import Backend
from ..config.loop import RealtimeConfig
from ..control_loop import ControlLoop, RealTime
from ..timing import TimingStats
from .rt import StepReport, thread_setup


class Executive:
    """Runs ``tick`` at ``rate_hz`` against ``backend`` on its own thread (``start``/``join``):
    the :class:`ControlLoop` on a :class:`RealTime` clock, each tick's record to ``link``.

    ``abort()`` (any thread) ends the loop at the next tick with the safe action. ``done`` is set
    when the thread has ended; ``error`` holds an exception that ended it (the safe action is
    still written). ``last_tick_ns`` (monotonic) says when the last tick finished.
    """

    def __init__(self, backend: Backend, tick: Any, rate_hz: float, rt: RealtimeConfig,
                 link: Any = None, window: int = 5000, clock=time.monotonic_ns):
        self.rt, self.link = rt, link
        self.loop = ControlLoop(backend, tick, RealTime(rate_hz, rt.spin_us, clock),
                                TimingStats(window))
        self.period_ns = self.loop.clock.period_ns
        self.dt = self.loop.clock.dt
        self.stats = self.loop.stats
        self.reports: list[StepReport] = []
        self.done = threading.Event()
        self.started = threading.Event()
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None

    @property
    def last_tick_ns(self) -> int:
        """When the last tick ended (monotonic ns)."""
        return self.loop.last_tick_ns

    def start(self) -> None:
        """Start the control thread (not real-time)."""
        self._thread = threading.Thread(target=self._run, name="uvmsd-control", daemon=True)
        self._thread.start()

    def abort(self) -> None:
        """Stop at the next tick with the safe action (any thread)."""
        self.loop.stop()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the thread; True when it has ended."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self.done.is_set()

    def _run(self) -> None:
        rt = self.rt
        self.reports = thread_setup(rt.priority, tuple(rt.cpus), rt.timer_slack_ns)
        link = self.link if getattr(self.link, "active", True) else None
        if link is not None:
            tick = self.loop.tick

            def publish(i: int, wake_us: float, compute_us: float) -> None:
                rec = link.claim()
                if rec is not None:
                    tick.fill(rec, wake_us, compute_us)
                    link.commit()

            self.loop.record = publish
        try:
            self.started.set()
            self.loop.run()
        except BaseException as e:  # noqa: BLE001 - the safe action was written; report it
            self.error = e
        finally:
            self.done.set()
