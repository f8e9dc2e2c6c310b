"""`uvmsd bench hil`: the daemon over the HIL loopback — latency from a MAVLink state message to
the CAN command computed from it, the CAN bus load measured against the computed one, and the
TRUE tool error against the same scenario in lock-step.

Set-up (:class:`HilRig`): ``uvmsd canhub`` and ``uvmsd sim-server`` as subprocesses on loopback,
the :class:`drivers.backend.HardwareBackend` in this process, and on it the DAEMON's own loop
(:func:`daemon_run`: :class:`uvmsd.daemon.Daemon` with its tick, modes, watchdogs and real-time
executive, telemetry off) running the scenario. The sim-server stamps each ATTITUDE with the
moment it sends it (``time_boot_ms``, boot = its ``boot_monotonic``; CLOCK_MONOTONIC is shared by
the processes), so the latency of a message is ``(time the first write using it returned) -
(boot + time_boot_ms)`` (:class:`LatencyProbe`): the transport, the wait for the next tick and
the tick's computation. Resolution 1 ms (``time_boot_ms``). The bus load is the hub's frame and
byte count over the run (SIGUSR1 statistics), ``47 + 8 dlc`` bits per frame (no stuffing),
against :func:`drivers.can.bus_loads` (nominal and worst-case stuffing). The TRUE tool error is
the sim-server's tool-point trace against the reference the daemon tracked, over the scenario
from the moment the daemon started it; the lock-step figure is :func:`uvmsd.closedloop.run`
of the same scenario and duration.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import Backend, Command, Measurements
from ..control.types import ToolReference
from ..errors import ProcessError
from ..scenario import load_scenario
from .procs import free_port, read_event, spawn, stop

NAME = "hil"
HELP = ("the daemon over the HIL loopback: MAVLink-to-CAN latency (p50/p99), CAN bus load "
        "measured vs computed, tool error vs lock-step")

HIL_CONFIG = Path(__file__).resolve().parents[2] / "config" / "odin-hil.yaml"
SIM_READY_S = 60.0  # s for the sim-server to start (imports, model; a loaded machine)
HOMING_S = 30.0  # s a scenario's start may take beyond its duration (homing, retried)


def with_ports(cfg: Any, mavlink_url: str, can_port: int) -> Any:
    """``cfg`` with ``backend.mavlink.url`` replaced and every socketcand bus on ``can_port``."""
    b = cfg.backend
    buses = tuple(dataclasses.replace(x, port=can_port) if x.interface == "socketcand" else x
                  for x in b.can.buses)
    backend = dataclasses.replace(
        b, mavlink=dataclasses.replace(b.mavlink, url=mavlink_url),
        can=dataclasses.replace(b.can, buses=buses))
    return dataclasses.replace(cfg, backend=backend)


class HilRig:
    """canhub + sim-server subprocesses and a configured HardwareBackend (context manager).

    On entry: the hub on a free port, the backend configured (MAVLink ``udpin`` on a free
    loopback port), the sim-server started against both and ready. With ``sim=False`` the
    backend is left for the daemon to configure and the sim-server for :meth:`start_sim` (the
    daemon first, as on a vehicle). ``sim_args``:
    extra sim-server arguments (``--scenario``, ``--rate``, ``--trace-hz``). On exit everything
    is shut down and the sim-server's final JSON (true state, trace) is in ``final``.
    """

    def __init__(self, cfg: Any, config_path: str | os.PathLike[str] = HIL_CONFIG,
                 sim_args: tuple[str, ...] = (), sim: bool = True):
        self.start_with_sim = sim
        self.base_cfg = cfg
        self.config_path = str(config_path)
        self.sim_args = tuple(sim_args)
        self.hub: subprocess.Popen | None = None
        self.sim: subprocess.Popen | None = None
        self.backend: Any = None
        self.final: dict = {}
        self.boot = math.nan

    def __enter__(self) -> HilRig:
        from drivers.backend import HardwareBackend

        try:
            self.hub = spawn("canhub", "--port", "0")
            self.can_port = int(read_event(self.hub, "ready", 30.0)["port"])
            # with the sim-server later, the daemon configures the backend (its receive
            # threads start at the daemon's priority) on a port chosen here
            self.mavlink_port = 0 if self.start_with_sim else free_port(socket.SOCK_DGRAM)
            self.cfg = with_ports(self.base_cfg, f"udpin:127.0.0.1:{self.mavlink_port}",
                                  self.can_port)
            self.backend = HardwareBackend.from_config(self.cfg)
            if self.start_with_sim:
                self.backend.configure()
                self.start_sim()
        except BaseException:
            self.__exit__()
            raise
        return self

    def start_sim(self) -> None:
        """Start the sim-server against the hub and the backend; returns when it is ready."""
        port = self.mavlink_port or self.backend.mavlink.local_port
        self.sim = spawn("sim-server", "-c", self.config_path, "--mavlink",
                         f"udpout:127.0.0.1:{port}", "--can-port", str(self.can_port),
                         *self.sim_args)
        self.boot = float(read_event(self.sim, "ready", SIM_READY_S)["boot_monotonic"])

    def hub_stats(self) -> dict:
        """The hub's statistics now (SIGUSR1)."""
        assert self.hub is not None
        self.hub.send_signal(signal.SIGUSR1)
        return read_event(self.hub, "stats", 10.0)

    def __exit__(self, *exc: object) -> None:
        if self.backend is not None:
            self.backend.shutdown()
        if self.sim is not None:
            self.final = stop(self.sim, "final")
        if self.hub is not None:
            stop(self.hub, "stopped")


def wait_for_state(backend: Backend, timeout: float) -> bool:
    """Wait (not real-time) until the backend has a vehicle attitude, position and every joint;
    False after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        t = time.monotonic()
        m = backend.read(t, 0.0)
        stamps = [m.vehicle.attitude_stamp, m.vehicle.position_stamp, *m.joints.stamp]
        if all(t - s < 0.5 for s in stamps):
            return True
        time.sleep(0.01)
    return False


class LatencyProbe(Backend):
    """``backend`` (a :class:`~drivers.backend.HardwareBackend`) as it is, noting for each new
    MAVLink attitude the moment the first write after its arrival returned: ``arrivals``
    (monotonic s, the attitude's autopilot time s); :meth:`latencies` against the sim-server's
    ``boot_monotonic``. The lifecycle is the wrapped backend's."""

    def __init__(self, backend: Any):
        super().__init__()
        self.inner = backend
        self.state = backend.state
        self.arrivals: list[tuple[float, float]] = []
        self._seen = backend.mavlink.attitude_time

    def latencies(self, boot: float) -> list[float]:
        """Message to command latencies (s)."""
        return [t - (boot + stamp) for t, stamp in self.arrivals]

    def prepare(self, t: float) -> None:
        self.inner.prepare(t)

    def read(self, t: float, dt: float) -> Measurements:
        return self.inner.read(t, dt)

    def _write(self, t: float, dt: float, command: Command) -> bool:
        ok = self.inner.write(t, dt, command)
        newest = self.inner.mavlink.attitude_time
        if newest != self._seen:
            self._seen = newest
            self.arrivals.append((time.monotonic(), newest))
        return ok

    def stats(self) -> dict[str, Any]:
        return self.inner.stats()

    def _on_configure(self) -> None:
        self.inner.configure()

    def _on_activate(self) -> None:
        self.inner.activate()

    def _on_deactivate(self) -> None:
        self.inner.deactivate()

    def _on_shutdown(self) -> None:
        self.inner.shutdown()


@dataclasses.dataclass
class DaemonRun:
    """What :func:`daemon_run` gives: the daemon's exit summary (`uvmsd run --json`), the
    reference it tracked (``path``, sampled at backend time = monotonic s, ``None`` when no plan
    started), when the plan started (``t0``) and when the daemon began STOPPING (``t_stop``),
    monotonic s."""

    summary: dict[str, Any]
    path: Any
    t0: float
    t_stop: float


def daemon_run(cfg: Any, backend: Backend, scenario: str, duration: float | None = None,
               plant: Callable[[], None] | None = None) -> DaemonRun:
    """The daemon of ``cfg`` on ``backend`` running ``scenario`` (the daemon's own loop:
    real-time executive, modes, watchdogs; telemetry off, no signal handlers) until the
    scenario is done (at the latest ``SIM_READY_S + duration + HOMING_S`` s after its first
    tick), or for ``duration`` s when given. ``plant()``, when given, starts the
    plant once the daemon is waiting for its inputs (the daemon first, as on a vehicle, where it
    catches the arm as the nodes come up; within ``SIM_READY_S``). Not real-time (the daemon's
    control thread is); returns when the daemon has stopped."""
    from ..daemon import Daemon, RunOptions

    if plant is not None:  # the plant's start-up counts against the inputs watchdog
        watchdog = dataclasses.replace(cfg.loop.watchdog, inputs_timeout_s=max(
            cfg.loop.watchdog.inputs_timeout_s, SIM_READY_S))
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, watchdog=watchdog))
    daemon = Daemon(cfg, RunOptions(duration=duration, scenario=scenario, telemetry=False,
                                    signals=False), backend=backend)
    if duration is None:  # a plan that never ends (an aborted move) is a failed run, not a hang
        daemon.tick.stop_after = SIM_READY_S + daemon.scenario.duration + HOMING_S
    plan, started = daemon.tick.plan, []
    assert plan is not None

    def recorded(t0: float, p0: np.ndarray, R0: np.ndarray) -> Any:
        path = plan(t0, p0, R0)
        started.append((t0, path))
        return path

    daemon.tick.plan = recorded
    out: dict[str, Any] = {}

    def body() -> None:
        try:
            out["summary"] = daemon.run()
        except BaseException as e:  # noqa: BLE001 - raised on the caller's thread below
            out["error"] = e

    thread = threading.Thread(target=body, name="bench-daemon")
    thread.start()
    try:
        if plant is not None:
            while thread.is_alive() and daemon.tick.ticks == 0:
                time.sleep(0.01)
            plant()
    except BaseException:
        daemon.tick.request_stop("bench: the plant did not start")
        raise
    finally:
        thread.join()
    if "error" in out:
        raise ProcessError(f"HIL: the daemon failed: {out['error']!r}") from out["error"]
    t0, path = started[-1] if started else (math.nan, None)
    return DaemonRun(out["summary"], path, t0, daemon.tick.modes.since)


def true_errors(final: dict, path: Any, since: float, until: float) -> np.ndarray:
    """Errors (m) of the sim-server's TRUE tool-point trace against ``path`` (both on the
    monotonic clock, s) for the samples with ``since <= t <= until``."""
    trace = final.get("trace", {})
    t = np.asarray(trace.get("t", []), float)
    p = np.asarray(trace.get("p_e", []), float).reshape(-1, 3)
    keep = (t >= since) & (t <= until)
    ref = ToolReference()
    return np.array([np.linalg.norm(pk - path.sample(tk, ref).p)
                     for tk, pk in zip(t[keep], p[keep], strict=True)])


def true_summary(final: dict, run: DaemonRun, duration: float) -> dict[str, float]:
    """TRUE tool error of the daemon's run from the sim-server's trace over ``duration`` s of
    the scenario (cut where the daemon began stopping): RMS and the mean over the last second
    (m); ``nan`` without a trace or a plan."""
    nan = {"ee_true_rms_error_m": math.nan, "ee_true_final_error_m": math.nan}
    if run.path is None:
        return nan
    until = min(run.t0 + duration, run.t_stop)
    err = true_errors(final, run.path, run.t0, until)
    last = true_errors(final, run.path, until - 1.0, until)
    return {"ee_true_rms_error_m": float(np.sqrt(np.mean(err**2))) if err.size else math.nan,
            "ee_true_final_error_m": float(np.mean(last)) if last.size else math.nan}


def _percentile(x: list[float], q: float) -> float:
    return float(np.percentile(x, q)) if x else math.nan


def run(cfg: Any, duration: float | None = None, scenario: str = "reach",
        config_path: str | os.PathLike[str] = HIL_CONFIG) -> dict[str, Any]:
    """The benchmark (figures in ms, us, m and fractions of the bitrate); ``duration`` (s,
    default the scenario's); ``config_path`` is the file the sim-server reads (the same plant as
    ``cfg``)."""
    from drivers.can import bus_loads

    from ..closedloop import run as lockstep

    sc = load_scenario(scenario, cfg)
    seconds = sc.duration if duration is None else duration
    with HilRig(cfg, config_path, sim_args=("--scenario", scenario, "--rate", "ATTITUDE=50",
                               "--trace-hz", "50"), sim=False) as rig:
        probe = LatencyProbe(rig.backend)
        before: dict[str, Any] = {}

        def plant() -> None:  # the counts start with the nodes answering
            rig.start_sim()
            before.update(rig.hub_stats(), unanswered=probe.stats()["can"]["unanswered"])

        result = daemon_run(rig.cfg, probe, scenario, duration, plant=plant)
        after = rig.hub_stats()
        stats = probe.stats()
        rig_cfg = rig.cfg
    reference, _ = lockstep(cfg, sc, duration=seconds)
    summary = result.summary
    span = after["monotonic"] - before["monotonic"]
    frames = after["frames_in"] - before["frames_in"]
    data_bytes = after["payload_bytes"] - before["payload_bytes"]
    bitrate = rig_cfg.backend.can.buses[0].bitrate
    computed = bus_loads(rig_cfg.backend.can, rig_cfg.loop.fast_rate_hz)[0]
    lat_ms = [1e3 * x for x in probe.latencies(rig.boot)]
    true = true_summary(rig.final, result, seconds)
    return {
        "scenario": scenario, "duration_s": seconds,
        "fast_rate_hz": rig_cfg.loop.fast_rate_hz,
        "latency_samples": len(lat_ms),
        "latency_p50_ms": round(_percentile(lat_ms, 50), 3),
        "latency_p99_ms": round(_percentile(lat_ms, 99), 3),
        "latency_max_ms": round(max(lat_ms), 3) if lat_ms else math.nan,
        "can_frames_per_s": round(frames / span, 1),
        "can_load_measured": round((47 * frames + 8 * data_bytes) / span / bitrate, 4),
        "can_load_computed": round(computed.nominal, 4),
        "can_load_computed_worst": round(computed.worst, 4),
        "ee_rms_error_m": summary["ee_rms_error_m"],
        **true,
        "lockstep_ee_rms_error_m": reference["ee_rms_error_m"],
        "hil_over_lockstep": true["ee_true_rms_error_m"] / reference["ee_rms_error_m"],
        "overruns": summary["overruns"], "ticks": summary["ticks"],
        "skipped": summary["skipped"],
        "wake_p99_us": summary["wake_p99_us"], "compute_p50_us": summary["compute_p50_us"],
        "compute_p99_us": summary["compute_p99_us"],
        "faults": summary["faults"], "stop_reason": summary["stop_reason"],
        "can_unanswered": stats["can"]["unanswered"] - before["unanswered"],
    }


def add_arguments(parser: Any) -> None:
    parser.add_argument("--duration", type=float, default=None,
                        help="closed-loop seconds (default: the scenario's)")
    parser.add_argument("--scenario", default="reach", help="scenario (default reach)")


def main(args: Any, cfg: Any) -> int:
    """Print the figures (or JSON). Uses ``config/odin-hil.yaml`` unless ``-c`` is given."""
    from ..config import load_config

    del cfg  # the command's default config is the in-process one: read the HIL config

    path = args.config or HIL_CONFIG
    result = run(load_config(path), args.duration, args.scenario, path)
    if args.json:
        print(json.dumps(result))
        return 0
    width = max(len(k) for k in result)
    for key, value in result.items():
        print(f"{key:<{width}}  {value:.6g}" if isinstance(value, float)
              else f"{key:<{width}}  {value}")
    return 0
