"""`uvmsd run`: the daemon. Builds the plant backend, the tick and the telemetry link from the
config, sets up real time, runs the control thread and supervises it from the main thread.

The main thread (the supervisor) wakes every ``SUPERVISOR_WAKE_S`` for a few microseconds: it
forwards mode changes and faults to the telemetry link and the log and passes shore commands
to the tick (so a command takes effect within ~20 ms of its acceptance), and
``loop.status_rate_hz`` times a second shows the live status line; it feeds the systemd
watchdog while the loop is healthy, and handles SIGTERM/SIGINT: the first begins STOPPING
(hold, ramp to the safe action, exit 0 within 0.5 s); a second aborts at once, still writing
the safe action.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..backend import Backend
from ..config.postures import postures
from ..errors import UvmsError
from ..model import build_model
from ..telemetry.encode import json_finite
from ..trajectory import ToolLimits
from . import rt
from .executive import Executive
from .link import open_link
from .mission import Mission, Passes, Shifted, load_mission
from .modes import Flag, Mode
from .notify import Notifier
from .tick import DaemonTick, Plan

Sink = Callable[[str], None]
SUPERVISOR_WAKE_S = 0.02  # s: shore commands and events wait at most this long for the supervisor


@dataclass
class RunOptions:
    """What `uvmsd run` adds to the config. ``duration`` (s) stops the daemon (default: run
    until a signal; with a scenario, its duration); ``scenario``/``mission`` name a reference
    (``mission`` overrides ``loop.mission``); ``record_dir`` overrides the MCAP directory;
    ``telemetry`` overrides ``telemetry.enabled``; ``posture`` names a posture of the config to
    move the arm to at start (with a plan: the plan's start posture). ``status`` receives the
    live status line,
    ``log`` the event lines. ``signals`` installs the SIGTERM/SIGINT handlers (main thread
    only); ``environ`` replaces ``os.environ`` for sd_notify (tests)."""

    duration: float | None = None
    scenario: str | None = None
    mission: str | None = None
    record_dir: str | None = None
    telemetry: bool | None = None
    posture: str | None = None
    status: Sink | None = None
    log: Sink | None = None
    signals: bool = True
    environ: dict[str, str] | None = None


def make_backend(cfg: Any, model: Any, scenario: Any = None, mission: Mission | None = None
                 ) -> Backend:
    """The backend of ``cfg.backend.kind``: the in-process simulated ODIN, started at the
    scenario's (or mission's) initial state, or the MAVLink + CAN hardware (not real-time)."""
    if cfg.backend.kind == "hardware":
        try:
            from drivers.backend import HardwareBackend
        except ImportError as e:
            raise UvmsError(
                f"backend.kind hardware: the MAVLink + CAN backend is not available ({e})"
            ) from None
        return HardwareBackend.from_config(cfg)
    from sim.backend import SimBackend, SimOptions

    from ..scenario import Initial, sim_options

    initial = Initial()
    options = SimOptions(plant_rate_hz=max(1000.0, cfg.loop.fast_rate_hz))
    if scenario is not None:
        initial = scenario.initial
        options = sim_options(scenario, options.plant_rate_hz)
    elif mission is not None and mission.initial is not None:
        initial = mission.initial
    eta0, q0 = initial.state(model, cfg.control.q_0)
    return SimBackend(model, options, eta0, q0)


def plan_of(cfg: Any, scenario: Any, mission: Mission | None) -> Plan | None:
    """What the tick starts when its inputs are ready: the scenario's reference or the
    mission's passes from the tool's pose then, or None."""
    if scenario is not None:
        from ..scenario import trajectory

        def scenario_plan(t0: float, p0: np.ndarray, R0: np.ndarray) -> Any:
            path = Shifted(trajectory(scenario.reference, p0, R0), t0)
            return _Ended(path, t0 + scenario.duration)

        return scenario_plan
    if mission is not None:
        limits = ToolLimits.of(cfg.loop.motion)
        return lambda t0, p0, R0: Passes(mission, t0, p0, R0, limits)
    return None


class _NoPosture:
    posture = ""


@dataclass(frozen=True)
class _Ended:
    """A trajectory that the daemon considers done at ``end`` (s)."""

    path: Any
    end: float

    def sample(self, t: float, out: Any) -> Any:
        return self.path.sample(t, out)


class Daemon:
    """The daemon for ``cfg`` (see the module doc) on ``backend`` (default: the config's,
    :func:`make_backend`; the HIL bench passes its own); ``run()`` returns the exit summary."""

    def __init__(self, cfg: Any, options: RunOptions | None = None,
                 backend: Backend | None = None):
        self.cfg = cfg
        self.options = opts = options or RunOptions()
        scenario = mission = None
        if opts.scenario:
            from ..scenario import load_scenario

            scenario = load_scenario(opts.scenario, cfg)
        mission_name = opts.mission if opts.mission is not None else cfg.loop.mission
        if mission_name and scenario is None:
            mission = load_mission(mission_name, cfg)
        plant, settings = cfg.plant, cfg.control
        if scenario is not None:
            from ..scenario import scenario_plant, scenario_settings

            plant, settings = scenario_plant(cfg, scenario), scenario_settings(cfg, scenario)
        self.model = build_model(plant)
        duration = opts.duration
        exit_when_done = scenario is not None and duration is None
        known = postures(cfg)
        start = opts.posture or (scenario or mission or _NoPosture).posture
        if start and start not in known:
            raise UvmsError(f"posture {start!r}: not in the config's postures "
                            f"({', '.join(sorted(known))})")
        self.backend = backend or make_backend(cfg, self.model, scenario, mission)
        self.tick = DaemonTick(self.model, settings, cfg.loop, plan_of(cfg, scenario, mission),
                               exit_when_done=exit_when_done, stop_after=duration,
                               postures=known, start_posture=start)
        self.scenario, self.mission = scenario, mission
        self.notifier = Notifier(opts.environ)
        self.link: Any = None
        self.link_note = ""
        self.executive: Executive | None = None
        self.reports: list[rt.StepReport] = []
        self.exit_code = 0
        self._signals = 0
        self._signum = 0
        self._abort = threading.Event()

    # ------------------------------------------------------------------ signals

    def _on_signal(self, signum: int, frame: object) -> None:
        self._signals += 1
        self._signum = signum
        name = signal.Signals(signum).name
        if self._signals == 1:
            self.tick.request_stop(name)
            self.notifier.stopping(f"stopping ({name})")
        else:
            self.exit_code = 128 + signum
            if self.executive is not None:
                self.executive.abort()
            self._abort.set()

    # ------------------------------------------------------------------ run

    def run(self) -> dict[str, Any]:
        """Run until stopped; returns the summary (not real-time; call on the main thread when
        ``options.signals``)."""
        cfg, opts, tick = self.cfg, self.options, self.tick
        loop = cfg.loop
        nice = rt.get_nice()
        self.reports = [rt.raise_priority()]  # before the link's process and the drivers' threads
        self.link, self.link_note = open_link(cfg, self.model.n, opts.record_dir, opts.telemetry)
        old_handlers = {}
        if opts.signals:
            for s in (signal.SIGTERM, signal.SIGINT):
                old_handlers[s] = signal.signal(s, self._on_signal)
        old_switch = sys.getswitchinterval()
        gc_frozen = memory_locked = helpers_fifo = False
        try:
            self.backend.activate()
            # the drivers' threads are running now; those started later inherit the policy
            rtc = loop.realtime
            helper = rtc.helper_priority if rtc.priority > 0 else 0
            self.reports.append(rt.helper_threads(helper))
            helpers_fifo = self.reports[-1].ok and helper > 0
            window = int(loop.stats_window_s * loop.fast_rate_hz)
            self.executive = ex = Executive(self.backend, tick, loop.fast_rate_hz, loop.realtime,
                                            self.link, window)
            if loop.realtime.switch_interval_us > 0:
                sys.setswitchinterval(loop.realtime.switch_interval_us * 1e-6)
            if loop.realtime.lock_memory:
                self.reports.append(rt.lock_memory())
                memory_locked = self.reports[-1].ok
            if loop.realtime.gc_freeze:
                self.reports.append(rt.freeze_gc())
                gc_frozen = True
            # the first status before the loop starts: the telemetry queue starts its feeder
            # thread on its first message, which holds the GIL for ~4 ms the first ticks would
            # wait for
            self.link.status(self.status_dict())
            t_start = time.monotonic()
            ex.start()
            ex.started.wait(5.0)
            self._supervise(ex)
            ex.join(1.0 if not self._abort.is_set() else 0.2)
            self.reports += ex.reports
            wall = time.monotonic() - t_start
        finally:
            self.backend.shutdown()  # deactivate: the backend's own safe command
            self.notifier.stopping("stopped")
            if self.link is not None:
                self.link.close(timeout=0.5 if self._abort.is_set() else 2.0)
            if gc_frozen:
                rt.thaw_gc()
            if memory_locked:
                rt.unlock_memory()
            if helpers_fifo:
                rt.normal_threads()
            sys.setswitchinterval(old_switch)
            rt.set_nice(nice)
            for s, h in old_handlers.items():
                signal.signal(s, h)
            self.notifier.close()
        if self.exit_code == 0 and (ex.error is not None or tick.failed):
            self.exit_code = 1
        return self.summary(wall)

    def _supervise(self, ex: Executive) -> None:
        """The supervisor loop on the calling thread until the control thread ends."""
        loop, tick, link, notifier = self.cfg.loop, self.tick, self.link, self.notifier
        period = 1.0 / loop.status_rate_hz
        wake = min(period, SUPERVISOR_WAKE_S)
        if notifier.watchdog_s > 0:
            wake = min(wake, notifier.watchdog_s / 4)
        healthy_ns = max(20 * ex.period_ns, 100_000_000)
        ready = False
        last_watchdog = last_timing = last_status = -math.inf
        last_state: tuple = ()
        for r in self.reports:
            self._log(f"realtime: {r.step}: {'ok' if r.ok else 'REFUSED'}: {r.detail}")
        self._log(self.link_note)
        while not ex.done.wait(wake):
            now = time.monotonic()
            if not ready and tick.ticks > 0:
                ready = True
                for r in ex.reports:
                    self._log(f"realtime: {r.step}: {'ok' if r.ok else 'REFUSED'}: {r.detail}")
                notifier.ready(self.status_text(ex))
            self._forward_events()
            for _ in range(8):
                cmd = link.poll_command()
                if cmd is None:
                    break
                tick.command(cmd)
            healthy = self.healthy(ex, healthy_ns)
            due = now - last_watchdog >= notifier.watchdog_s / 2
            if healthy and notifier.watchdog_s > 0 and due:
                notifier.watchdog()
                last_watchdog = now
            if now - last_status >= period:
                last_status = now
                text = self.status_text(ex)
                state = (tick.mode, tick.motion, tick.flags)
                if now - last_timing >= 1.0 or state != last_state:  # each second, on change
                    last_timing, last_state = now, state
                    notifier.status(text)
                    link.status(self.status_dict())
                    link.timing(self.timing_dict(ex))
                if self.options.status is not None:
                    self.options.status(text)
            if self._abort.is_set():
                break
        self._forward_events()

    @staticmethod
    def healthy(ex: Executive, within_ns: int) -> bool:
        """The loop is healthy (the watchdog may be fed): the control thread has not died and
        finished a tick within the last ``within_ns``. FAULT is a controlled state, not ill
        health: a restart would not repair a sensor (not real-time)."""
        return (ex.error is None and not ex.done.is_set()
                and time.monotonic_ns() - ex.last_tick_ns < within_ns)

    def _forward_events(self) -> None:
        events = self.tick.events
        while events:
            t, kind, fields = events.popleft()
            self.link.event(kind, **fields)
            self._log(f"{kind}: " + ", ".join(f"{k}={v}" for k, v in fields.items()))

    def _log(self, text: str) -> None:
        if self.options.log is not None and text:
            self.options.log(text)

    # ------------------------------------------------------------------ reports

    def status_text(self, ex: Executive) -> str:
        """The one-line live status (not real-time)."""
        tick, s = self.tick, ex.stats.window_stats()
        flags = " DEGRADED" if tick.flags & Flag.DEGRADED else ""
        return (
            f"{tick.mode.name:<11} {tick.motion:<10} tool {1e3 * tick.ee_error:6.1f} mm  drift "
            f"{1e3 * tick.drift:6.1f} mm  wake p50/p99/max {s['wake_p50_us']:.1f}/"
            f"{s['wake_p99_us']:.1f}/{s['wake_max_us']:.0f} us  compute p99 "
            f"{s['compute_p99_us']:.0f} us  overruns {ex.stats.overruns}{flags}"
        )

    def status_dict(self) -> dict[str, Any]:
        """Latest status for the telemetry link (not real-time)."""
        tick = self.tick
        return {"mode": tick.mode.name, "reason": tick.modes.reason,
                "hold": tick.hold_kind, "motion": tick.motion, "hold_reason": tick.hold_reason,
                "flags": int(tick.flags), "degraded": bool(tick.flags & Flag.DEGRADED),
                "faults": tick.faults, "fault_reason": tick.fault_reason,
                "ee_error_m": tick.ee_error, "vehicle_drift_m": tick.drift,
                "u_slow_active": tick.step.law.u_slow_active, "ticks": tick.ticks}

    def timing_dict(self, ex: Executive) -> dict[str, Any]:
        """Window timing for the telemetry link (not real-time)."""
        d = ex.stats.window_stats()
        d.update(ticks=ex.stats.count, overruns=ex.stats.overruns, skipped=ex.stats.skipped,
                 rate_hz=self.cfg.loop.fast_rate_hz, window_s=self.cfg.loop.stats_window_s,
                 dropped=int(getattr(self.link, "dropped", 0)))
        return d

    def summary(self, wall: float) -> dict[str, Any]:
        """The exit summary (`uvmsd run --json`)."""
        ex, tick = self.executive, self.tick
        assert ex is not None
        stats = ex.stats.run_stats()
        law = tick.step.law
        before = tick.mode_before_stop if tick.mode is Mode.STOPPING else tick.mode
        out = {
            "ticks": ex.stats.count,
            "overruns": ex.stats.overruns,
            "skipped": ex.stats.skipped,
            **{k: round(v, 2) for k, v in stats.items()},
            "faults": tick.faults,
            "fault_reason": tick.fault_reason,
            "controller_faults": law.fault_count,
            "ee_rms_error_m": tick.ee_rms,
            "ee_max_error_m": tick.ee_max,
            "vehicle_drift_max_m": tick.drift_max,
            "mode": before.name,
            "final_mode": tick.mode.name,
            "stop_reason": tick.stop_reason,
            "degraded_ticks": tick.degraded_ticks,
            "safe_action_ticks": tick.safe_ticks,
            "saturated_ticks": tick.saturated_ticks,
            "torque_saturated_ticks": tick.torque_saturated_ticks,
            "refused_plans": tick.refused_plans,
            "aborted_moves": tick.aborted_moves,
            "joint_moves": tick.homings,
            "motion": tick.motion,
            "refused_commands": tick.refused_commands + getattr(self.link, "rejected_commands", 0),
            "vehicle_resets": tick.vehicle_resets,
            "stop_s": tick.stop_s,
            "last_command_safe": bool(tick.flags & Flag.SAFE_ACTION),
            "telemetry": self.link_note,
            "telemetry_dropped": int(getattr(self.link, "dropped", 0)),
            "realtime": [r.as_dict() for r in self.reports],
            "fast_rate_hz": self.cfg.loop.fast_rate_hz,
            "slow_rate_hz": self.cfg.loop.slow_rate_hz,
            "backend": self.cfg.backend.kind,
            "scenario": self.scenario.name if self.scenario is not None else "",
            "mission": self.mission.name if self.mission is not None else "",
            "wall_s": wall,
            "error": repr(ex.error) if ex.error is not None else "",
            "exit_code": self.exit_code,
            "backend_stats": self.backend.stats(),
        }
        return json_finite(out)
