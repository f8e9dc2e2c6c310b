"""`uvmsd bench hil`: the HIL loopback — latency from a MAVLink state message to the CAN command
computed from it, and the CAN bus load measured against the computed one.

Set-up (:class:`HilRig`): ``uvmsd canhub`` and ``uvmsd sim-server`` as subprocesses on loopback,
the :class:`drivers.backend.HardwareBackend` in this process, and a real-time closed loop
(:func:`realtime_loop`: read -> vehicle estimator -> evaluate -> slow/fast controller -> write,
absolute deadlines) on the ``reach`` scenario. The sim-server stamps each ATTITUDE with the
moment it sends it (``time_boot_ms``, boot = its ``boot_monotonic``; CLOCK_MONOTONIC is shared by
the processes), so the latency of a message is ``(time the first write using it returned) -
(boot + time_boot_ms)``: the transport, the wait for the next tick and the tick's computation.
Resolution 1 ms (``time_boot_ms``). The bus load is the hub's frame and byte count over the run
(SIGUSR1 statistics), ``47 + 8 dlc`` bits per frame (no stuffing), against
:func:`drivers.can.bus_loads` (nominal and worst-case stuffing).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import Backend, Command
from ..closedloop import scenario_settings
from ..control.step import ControlStep
from ..control.types import ToolReference
from ..errors import ProcessError
from ..model import build_model
from ..scenario import Scenario, load_scenario, trajectory
from .procs import read_event, spawn, stop

NAME = "hil"
HELP = "HIL loopback: MAVLink-to-CAN latency (p50/p99) and CAN bus load, measured vs computed"

HIL_CONFIG = Path(__file__).resolve().parents[2] / "config" / "odin-hil.yaml"
Tick = Callable[[int, float, Backend], None]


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
    loopback port), the sim-server started against both and ready. ``sim_args``: extra
    sim-server arguments (``--scenario``, ``--rate``, ``--trace-hz``). On exit everything is
    shut down and the sim-server's final JSON (true state, trace) is in ``final``.
    """

    def __init__(self, cfg: Any, config_path: str | os.PathLike[str] = HIL_CONFIG,
                 sim_args: tuple[str, ...] = ()):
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
            self.cfg = with_ports(self.base_cfg, "udpin:127.0.0.1:0", self.can_port)
            self.backend = HardwareBackend.from_config(self.cfg)
            self.backend.configure()
            port = self.backend.mavlink.local_port
            self.sim = spawn("sim-server", "-c", self.config_path, "--mavlink",
                                   f"udpout:127.0.0.1:{port}", "--can-port",
                                   str(self.can_port), *self.sim_args)
            self.boot = float(read_event(self.sim, "ready", 60.0)["boot_monotonic"])
        except BaseException:
            self.__exit__()
            raise
        return self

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


def realtime_loop(cfg: Any, backend: Backend, scenario: Scenario, duration: float,
                  controller: str | None = None, on_tick: Tick | None = None) -> dict[str, Any]:
    """The closed loop of :func:`uvmsd.closedloop.run` against an active ``backend`` in real
    time: the fast task every ``1 / loop.fast_rate_hz`` (absolute deadlines), the slow task
    every ``loop.slow_every`` ticks; the reference starts from the first measured tool pose.

    Returns the MEASURED tool errors (m, tool point at the estimated state vs the reference:
    ``ee_rms_error_m``, ``ee_final_error_m`` = mean over the last second), the tick overruns,
    the loop start ``t0`` (monotonic s) and the reference (``path``, time since ``t0``).
    ``on_tick(i, t_after_write, backend)`` runs after each write (measurements).
    """
    model = build_model(cfg.plant)
    step = ControlStep(model, scenario_settings(cfg, scenario, controller))
    period = 1.0 / cfg.loop.fast_rate_hz
    slow_every = cfg.loop.slow_every
    ticks = int(round(duration / period))
    ref = ToolReference()
    errors = np.zeros(ticks)
    overruns = 0
    path = None
    t0 = time.monotonic()
    next_tick = t0
    for i in range(ticks):
        t = time.monotonic() - t0
        meas = backend.read(t, period)
        est = step.state(t, meas, t - float(np.min(meas.joints.stamp)))
        data = step.evaluate(est)
        if path is None:
            path = trajectory(scenario.reference, data.p_e.copy(), data.R_e.copy())
        path.sample(t, ref)
        out = step.control(t, est, ref, slow=i % slow_every == 0)
        backend.write(t, period, Command(out.tau_m, out.tau_v))
        errors[i] = float(np.linalg.norm(data.p_e - ref.p))
        if on_tick is not None:
            on_tick(i, time.monotonic(), backend)
        next_tick += period
        delay = next_tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            overruns += 1
    last = errors[-max(int(round(1.0 / period)), 1):]
    return {
        "ee_rms_error_m": float(np.sqrt(np.mean(errors**2))),
        "ee_final_error_m": float(np.mean(last)),
        "ticks": ticks, "overruns": overruns, "faults": step.law.fault_count,
        "t0": t0, "path": path,
    }


def true_errors(final: dict, path: Any, t0: float, since: float = 0.0,
                until: float = math.inf) -> np.ndarray:
    """Errors (m) of the sim-server's TRUE tool-point trace against ``path`` (its time is
    ``t - t0``, ``t0`` the loop's start, monotonic s) for the samples with ``since <= t - t0
    <= until`` (s)."""
    trace = final.get("trace", {})
    t = np.asarray(trace.get("t", []), float) - t0
    p = np.asarray(trace.get("p_e", []), float).reshape(-1, 3)
    keep = (t >= since) & (t <= until)
    ref = ToolReference()
    return np.array([np.linalg.norm(pk - path.sample(tk, ref).p)
                     for tk, pk in zip(t[keep], p[keep], strict=True)])


def true_summary(final: dict, result: dict, duration: float) -> dict[str, float]:
    """TRUE tool error of a :func:`realtime_loop` run of ``duration`` s from the sim-server's
    trace: RMS and the mean over the last second (m); ``nan`` without a trace."""
    t0, path = result["t0"], result["path"]
    err = true_errors(final, path, t0, 0.0, duration)
    last = true_errors(final, path, t0, duration - 1.0, duration)
    return {"ee_true_rms_error_m": float(np.sqrt(np.mean(err**2))) if err.size else math.nan,
            "ee_true_final_error_m": float(np.mean(last)) if last.size else math.nan}


def _percentile(x: list[float], q: float) -> float:
    return float(np.percentile(x, q)) if x else math.nan


def run(cfg: Any, duration: float = 8.0, scenario: str = "reach",
        config_path: str | os.PathLike[str] = HIL_CONFIG) -> dict[str, Any]:
    """The benchmark (figures in ms and fractions of the bitrate); ``config_path`` is the file
    the sim-server reads (the same plant as ``cfg``)."""
    from drivers.can import bus_loads

    sc = load_scenario(scenario, cfg)
    latencies: list[float] = []
    with HilRig(cfg, config_path, sim_args=("--scenario", scenario, "--rate", "ATTITUDE=50",
                               "--trace-hz", "50")) as rig:
        backend = rig.backend
        backend.activate()
        if not wait_for_state(backend, 10.0):
            raise ProcessError("HIL: no vehicle or joint state from the sim-server")
        seen = [backend.mavlink.attitude_time]

        def on_tick(i: int, t_after: float, be: Backend) -> None:
            newest = be.mavlink.attitude_time
            if newest != seen[0]:
                seen[0] = newest
                latencies.append(t_after - (rig.boot + newest))

        before = rig.hub_stats()
        result = realtime_loop(rig.cfg, backend, sc, duration, on_tick=on_tick)
        after = rig.hub_stats()
        backend.deactivate()
        stats = backend.stats()
        rig_cfg = rig.cfg
    span = after["monotonic"] - before["monotonic"]
    frames = after["frames_in"] - before["frames_in"]
    data_bytes = after["payload_bytes"] - before["payload_bytes"]
    bitrate = rig_cfg.backend.can.buses[0].bitrate
    computed = bus_loads(rig_cfg.backend.can, rig_cfg.loop.fast_rate_hz)[0]
    lat_ms = [1e3 * x for x in latencies]
    return {
        "scenario": scenario, "duration_s": duration,
        "fast_rate_hz": rig_cfg.loop.fast_rate_hz,
        "latency_samples": len(lat_ms),
        "latency_p50_ms": round(_percentile(lat_ms, 50), 3),
        "latency_p99_ms": round(_percentile(lat_ms, 99), 3),
        "latency_max_ms": round(max(lat_ms), 3) if lat_ms else math.nan,
        "can_frames_per_s": round(frames / span, 1),
        "can_load_measured": round((47 * frames + 8 * data_bytes) / span / bitrate, 4),
        "can_load_computed": round(computed.nominal, 4),
        "can_load_computed_worst": round(computed.worst, 4),
        "ee_rms_error_m": result["ee_rms_error_m"],
        **true_summary(rig.final, result, duration),
        "overruns": result["overruns"], "ticks": result["ticks"],
        "can_unanswered": stats["can"]["unanswered"],
    }


def add_arguments(parser: Any) -> None:
    parser.add_argument("--duration", type=float, default=8.0, help="closed-loop seconds")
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
