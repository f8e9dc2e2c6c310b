"""`uvmsd bench tick`: the cost of one control tick and of one plant step, in a closed loop.

One tick is :class:`~uvmsd.control.step.ControlStep` (estimate the vehicle -> evaluate the model
once -> the slow task every k-th tick -> the fast task), the tick the daemon and `uvmsd sim`
run, on the config's controller settings with ``two_time_scale`` and the 6-D pose task. It
runs lock-step against the simulated ODIN on a scenario (default ``wave``: the vehicle shaken,
the arm holding the tool), so the state, the slow ticks and the saturations are those of a real
run; each tick is timed on its own, in wall time (the figures of the contract) and in the
thread's CPU time (``*_cpu_*``: what the tick costs when the machine is shared and the thread is
preempted mid-tick), and so is each backend read (``sim_read_*``: the simulated ODIN's plant
steps at 1 kHz with its thrusters, disturbance, sensors and encoders). The backend runs its
plant steps inside one compiled call per read, so ``plant_step_*`` times a probe plant, the same
model and friction stepped with the same joint torques and thruster wrench, by itself
(:meth:`sim.plant.Plant.step`), as many steps per tick as the simulated ODIN takes, in the loop.

``daemon_tick_*``: the tick the daemon runs, :class:`~uvmsd.daemon.tick.DaemonTick` (the
watchdogs, the modes, the reference of a mission, the estimate, the model, the controller and
the checks and clamps around them), lock-step on the in-process simulated ODIN flying the
``demo`` mission for the same ``seconds``: what the control thread spends per tick besides the
backend's read and write.

``paced_*``: the same closed loop again for ``paced_seconds``, each tick waiting first for its
real-time deadline on the daemon's clock (:class:`~uvmsd.control_loop.RealTime`, the config's
rate and ``loop.realtime.spin_us``), simulated time still ``i dt``: the same work as back to
back, so ``paced_over_back_to_back`` is what sleeping between ticks costs on this machine
(caches and branch predictors cold after the core idled, or after a virtual CPU was halted).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from ..backend import Command
from ..control.step import ControlStep
from ..control.types import ToolReference
from ..control_loop import RealTime
from ..model import ModelData, build_model, configuration, evaluate
from ..scenario import load_scenario, scenario_plant, scenario_settings, sim_options, trajectory
from ..timing import TimingStats
from .timing import stats

NAME = "tick"
HELP = "one control tick (estimate + evaluate + slow/fast control) and one plant step"


def run(cfg: Any, scenario_name: str = "wave", seconds: float = 10.0,
        paced_seconds: float = 5.0) -> dict[str, Any]:
    """Time every tick and plant step of ``seconds`` of ``scenario_name`` (lock-step), then
    ``paced_seconds`` of the same run paced in real time (0 = skip)."""
    scenario = load_scenario(scenario_name)
    model = build_model(scenario_plant(cfg, scenario))
    settings = dataclasses.replace(
        scenario_settings(cfg, scenario), controller="two_time_scale", task="pose"
    )
    dt = 1.0 / cfg.loop.fast_rate_hz
    ticks = int(round(seconds / dt))
    run_ = _Run(cfg, scenario, model, settings)
    tick_ns, tick_cpu_ns, read_ns, plant_ns = run_.timed(ticks, probe=True)
    warm = min(100, ticks // 10)  # the first ticks warm caches and reset the controller
    tick, plant_stats = stats(tick_ns[warm:] / 1e3), stats(plant_ns[warm:].ravel() / 1e3)
    tick_cpu, read = stats(tick_cpu_ns[warm:] / 1e3), stats(read_ns[warm:] / 1e3)
    daemon = stats(daemon_tick_ns(cfg, ticks)[5 * warm:] / 1e3)  # past the start-up modes
    out = {
        "tick_median_us": tick["median_us"],
        "tick_p99_us": tick["p99_us"],
        "tick_cpu_median_us": tick_cpu["median_us"],
        "tick_cpu_p99_us": tick_cpu["p99_us"],
        "plant_step_median_us": plant_stats["median_us"],
        "plant_step_p99_us": plant_stats["p99_us"],
        "sim_read_median_us": read["median_us"],
        "sim_read_p99_us": read["p99_us"],
        "daemon_tick_median_us": daemon["median_us"],
        "daemon_tick_p99_us": daemon["p99_us"],
        "ticks": ticks - warm,
        "plant_steps": plant_ns[warm:].size,
        "scenario": scenario.name,
        "controller": settings.controller,
        "task": settings.task,
        "fast_rate_hz": cfg.loop.fast_rate_hz,
        "faults": run_.step.law.fault_count,
    }
    paced_ticks = int(round(paced_seconds / dt))
    if paced_ticks > 0:
        clock = RealTime(cfg.loop.fast_rate_hz, cfg.loop.realtime.spin_us)
        paced = _Run(cfg, scenario, model, settings)
        p_tick, _, p_read, _ = paced.timed(paced_ticks, clock=clock)
        p_warm = min(100, paced_ticks // 10)
        p_tick, p_read = stats(p_tick[p_warm:] / 1e3), stats(p_read[p_warm:] / 1e3)
        out.update(
            paced_tick_median_us=p_tick["median_us"], paced_tick_p99_us=p_tick["p99_us"],
            paced_sim_read_median_us=p_read["median_us"], paced_sim_read_p99_us=p_read["p99_us"],
            paced_ticks=paced_ticks - p_warm, paced_spin_us=cfg.loop.realtime.spin_us,
            paced_over_back_to_back=round(p_tick["median_us"] / tick["median_us"], 2),
        )
    return out


class _Run:
    """The bench's closed loop: ``scenario`` lock-step on the simulated ODIN with the shared
    control step, each tick and backend read timed."""

    def __init__(self, cfg: Any, scenario: Any, model: Any, settings: Any):
        from sim.backend import SimBackend

        self.eta0, self.q0 = eta0, q0 = scenario.initial.state(model)
        self.backend = SimBackend(model, sim_options(scenario, 1000.0), eta0, q0)
        self.step = ControlStep(model, settings)
        data = evaluate(model, ModelData(model), configuration(eta0, q0), np.zeros(model.nv))
        self.path = trajectory(scenario.reference, data.p_e.copy(), data.R_e.copy())
        self.model, self.slow_every = model, cfg.loop.slow_every
        self.dt = 1.0 / cfg.loop.fast_rate_hz

    def timed(self, ticks: int, probe: bool = False, clock: RealTime | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Wall and thread-CPU ns of each tick, wall ns of each read and (with ``probe``) of
        each plant step of a probe plant stepped alongside; with ``clock`` each tick waits for
        its real-time deadline first (the simulated time still advances by ``dt`` a tick)."""
        from sim.plant import Plant

        backend, step, path, dt = self.backend, self.step, self.path, self.dt
        now, cpu = time.perf_counter_ns, time.thread_time_ns
        per_tick = max(1, int(round(dt / backend.dt)))
        tick_ns, tick_cpu_ns, read_ns = np.empty(ticks), np.empty(ticks), np.empty(ticks)
        plant_ns = np.empty((ticks, per_tick if probe else 0))
        plant = Plant(self.model, backend.dt, "verlet", backend.plant.friction)
        plant.reset(self.eta0, self.q0)
        wrench = backend.thrusters.wrench if backend.thrusters is not None else None
        ref = path.sample(0.0, ToolReference())
        lag = TimingStats(1)
        if clock is not None:
            clock.start()
        with backend:
            for i in range(ticks):
                if clock is not None:
                    clock.wait()
                t = i * dt
                t0 = now()
                meas = backend.read(t, dt)
                read_ns[i] = now() - t0
                for k in range(plant_ns.shape[1]):
                    t0 = now()
                    plant.step(backend.actuators.tau, wrench)
                    plant_ns[i, k] = now() - t0
                path.sample(t, ref)
                c0, t0 = cpu(), now()
                out = step(t, meas, ref, slow=i % self.slow_every == 0)
                tick_ns[i], tick_cpu_ns[i] = now() - t0, cpu() - c0
                backend.write(t, dt, Command(out.tau_m, out.tau_v))
                if clock is not None:
                    clock.advance(clock.now(), lag)
        return tick_ns, tick_cpu_ns, read_ns, plant_ns


def daemon_tick_ns(cfg: Any, ticks: int) -> np.ndarray:
    """Wall time (ns) of each of ``ticks`` DaemonTick ticks on the ``demo`` mission, lock-step
    on the config's plant (the backend's read and write not timed)."""
    from ..daemon import DaemonTick, make_backend
    from ..daemon.daemon import plan_of
    from ..daemon.mission import load_mission

    model = build_model(cfg.plant)
    mission = load_mission("demo")
    backend = make_backend(cfg, model, None, mission)
    tick = DaemonTick(model, cfg.control, cfg.loop, plan_of(cfg, None, mission))
    dt, clock, t = tick.dt, time.perf_counter_ns, 1000.0
    out = np.empty(ticks)
    with backend:
        for i in range(ticks):
            meas = backend.read(t, dt)
            t0 = clock()
            cmd = tick.tick(i, t, meas)
            out[i] = clock() - t0
            backend.write(t, dt, cmd)
            t += dt
    return out


def add_arguments(parser: Any) -> None:
    parser.add_argument("--scenario", default="wave", help="scenario to run (default wave)")
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds")
    parser.add_argument("--paced-seconds", type=float, default=5.0,
                        help="then the same run paced in real time (default 5, 0 = skip)")


def main(args: Any, cfg: Any) -> int:
    """Print the figures (a line, or one JSON object)."""
    import json

    result = run(cfg, args.scenario, args.seconds, args.paced_seconds)
    if args.json:
        print(json.dumps(result))
        return 0
    r = result
    print(
        f"tick ({r['controller']}, {r['task']}, {r['scenario']}): median {r['tick_median_us']} "
        f"µs, p99 {r['tick_p99_us']} µs over {r['ticks']} ticks (CPU time median "
        f"{r['tick_cpu_median_us']} µs, p99 {r['tick_cpu_p99_us']} µs); plant step median "
        f"{r['plant_step_median_us']} µs, p99 {r['plant_step_p99_us']} µs; a sim read median "
        f"{r['sim_read_median_us']} µs, p99 {r['sim_read_p99_us']} µs; the daemon's tick "
        f"(demo mission) median {r['daemon_tick_median_us']} µs, p99 {r['daemon_tick_p99_us']} µs"
    )
    if "paced_tick_median_us" in r:
        print(f"paced at {r['fast_rate_hz']:g} Hz (spin {r['paced_spin_us']:g} µs): tick median "
              f"{r['paced_tick_median_us']} µs, p99 {r['paced_tick_p99_us']} µs "
              f"({r['paced_over_back_to_back']}x back to back); a sim read median "
              f"{r['paced_sim_read_median_us']} µs, p99 {r['paced_sim_read_p99_us']} µs")
    return 0
