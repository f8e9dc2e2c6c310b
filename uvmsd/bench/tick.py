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
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from ..backend import Command
from ..control.step import ControlStep
from ..control.types import ToolReference
from ..model import ModelData, build_model, configuration, evaluate
from ..scenario import load_scenario, scenario_plant, scenario_settings, sim_options, trajectory
from .timing import stats

NAME = "tick"
HELP = "one control tick (estimate + evaluate + slow/fast control) and one plant step"


def run(cfg: Any, scenario_name: str = "wave", seconds: float = 10.0) -> dict[str, Any]:
    """Time every tick and plant step of ``seconds`` of ``scenario_name`` (lock-step)."""
    from sim.backend import SimBackend, passive_equilibrium
    from sim.plant import Plant

    scenario = load_scenario(scenario_name)
    model = build_model(scenario_plant(cfg, scenario))
    settings = dataclasses.replace(
        scenario_settings(cfg, scenario), controller="two_time_scale", task="pose"
    )
    q0 = np.array(scenario.initial.q, float) if scenario.initial.q else np.zeros(model.n)
    eta0 = np.array(scenario.initial.eta, float)
    if scenario.initial.equilibrium:
        eta0 = passive_equilibrium(model, q0, eta0)
    backend = SimBackend(model, sim_options(scenario, 1000.0), eta0, q0)
    step = ControlStep(model, settings)
    data = evaluate(model, ModelData(model), configuration(eta0, q0), np.zeros(model.nv))
    path = trajectory(scenario.reference, data.p_e.copy(), data.R_e.copy())
    ref = path.sample(0.0, ToolReference())

    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    probe = Plant(model, backend.dt, "verlet", backend.plant.friction)
    probe.reset(eta0, q0)
    dt = 1.0 / cfg.loop.fast_rate_hz
    slow_every = cfg.loop.slow_every
    ticks = int(round(seconds / dt))
    per_tick = max(1, int(round(dt / backend.dt)))
    tick_ns, tick_cpu_ns, read_ns = np.empty(ticks), np.empty(ticks), np.empty(ticks)
    plant_ns = np.empty((ticks, per_tick))
    wrench = backend.thrusters.wrench if backend.thrusters is not None else None
    with backend:
        for i in range(ticks):
            t = i * dt
            t0 = clock()
            meas = backend.read(t, dt)
            read_ns[i] = clock() - t0
            for k in range(per_tick):
                t0 = clock()
                probe.step(backend.actuators.tau, wrench)
                plant_ns[i, k] = clock() - t0
            path.sample(t, ref)
            c0, t0 = cpu(), clock()
            out = step(t, meas, ref, slow=i % slow_every == 0)
            tick_ns[i], tick_cpu_ns[i] = clock() - t0, cpu() - c0
            backend.write(t, dt, Command(out.tau_m, out.tau_v))
    warm = min(100, ticks // 10)  # the first ticks warm caches and reset the controller
    tick, plant_stats = stats(tick_ns[warm:] / 1e3), stats(plant_ns[warm:].ravel() / 1e3)
    tick_cpu, read = stats(tick_cpu_ns[warm:] / 1e3), stats(read_ns[warm:] / 1e3)
    daemon = stats(daemon_tick_ns(cfg, ticks)[5 * warm:] / 1e3)  # past the start-up modes
    return {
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
        "faults": step.law.fault_count,
    }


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


def main(args: Any, cfg: Any) -> int:
    """Print the figures (a line, or one JSON object)."""
    import json

    result = run(cfg, args.scenario, args.seconds)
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
    return 0
