"""`uvmsd sim`: one scenario in closed loop, lock-step with the simulated ODIN.

Simulated time advances with the control ticks (faster than real time): each fast tick reads the
backend (which integrates the plant up to the tick's time), estimates the vehicle state from the
simulated MAVLink-rate sensing, evaluates the model once at the estimate, runs the slow task
every k-th tick and the fast task every tick, and writes the torques (one
:class:`~uvmsd.daemon.step.ControlStep`, the tick the daemon runs too). The metrics compare the
plant's TRUE tool pose with the reference, sampled every ``metrics_every`` ticks.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.backend import SimBackend, SimOptions, passive_equilibrium
from sim.disturbance import RandomSpec, WaveSpec

from .backend import Command
from .control.linalg import so3_log
from .control.step import ControlStep
from .control.types import ToolReference
from .model import ModelData, build_model, configuration, evaluate
from .scenario import Scenario, trajectory

Progress = Callable[[float, float], None]  # (simulated time, duration), s


@dataclass
class Trace:
    """Time series of a run, one row per metrics sample (SI units, NED)."""

    t: list[float] = field(default_factory=list)
    ee_error: list[float] = field(default_factory=list)
    ee_orientation_error: list[float] = field(default_factory=list)
    vehicle_offset: list[np.ndarray] = field(default_factory=list)
    vehicle_velocity: list[float] = field(default_factory=list)
    tau_m: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace as numpy arrays."""
        return {k: np.asarray(v) for k, v in dataclasses.asdict(self).items()}


def scenario_settings(cfg: Any, scenario: Scenario, controller: str | None = None) -> Any:
    """The config's controller settings with the scenario's vehicle gains and ``controller``."""
    changes: dict[str, Any] = {}
    if controller is not None:
        changes["controller"] = controller
    if scenario.vehicle_gain is not None:
        changes["K_v"] = tuple(float(k) for k in scenario.vehicle_gain)
    if scenario.vehicle_damping is not None:
        changes["K_vd"] = tuple(float(k) for k in scenario.vehicle_damping)
    return dataclasses.replace(cfg.control, **changes) if changes else cfg.control


def sim_options(scenario: Scenario, plant_rate_hz: float) -> SimOptions:
    """The simulator options of ``scenario`` (seed, wave, random disturbance)."""
    d = scenario.disturbance
    wave = None
    if d.wave_amplitude > 0:
        direction = tuple(float(x) for x in np.asarray(d.wave_direction) / np.linalg.norm(
            d.wave_direction))
        wave = WaveSpec(d.wave_amplitude, d.wave_period, direction)
    random = None
    if np.any(d.random_force):
        random = RandomSpec(rms_force_n=tuple(float(x) for x in d.random_force))
    return SimOptions(plant_rate_hz=plant_rate_hz, seed=scenario.seed, wave=wave, random=random)


def scenario_plant(cfg: Any, scenario: Scenario) -> Any:
    """The config's plant with the scenario's ocean current (when it sets one)."""
    plant = cfg.plant
    if scenario.current is not None:
        env = dataclasses.replace(plant.environment, current=scenario.current)
        plant = dataclasses.replace(plant, environment=env)
    return plant


def run(
    cfg: Any,
    scenario: Scenario,
    controller: str | None = None,
    duration: float | None = None,
    progress: Progress | None = None,
    metrics_every: int = 5,
    plant_rate_hz: float = 1000.0,
    settings_changes: dict[str, Any] | None = None,
    command_path: Callable[[float, Command], Command] | None = None,
) -> tuple[dict[str, Any], Trace]:
    """Run ``scenario`` with ``controller`` (default: the config's) and return the summary
    (the `uvmsd sim --json` object) and the trace. ``command_path(t, command)``, when given,
    stands between the controller and the plant (a model of a link, e.g. MANUAL_CONTROL)."""
    model = build_model(scenario_plant(cfg, scenario))
    settings = scenario_settings(cfg, scenario, controller)
    if settings_changes:
        settings = dataclasses.replace(settings, **settings_changes)
    q0 = np.zeros(model.n) if not scenario.initial.q else np.array(scenario.initial.q, float)
    eta0 = np.array(scenario.initial.eta, float)
    if scenario.initial.equilibrium:
        eta0 = passive_equilibrium(model, q0, eta0)
    backend = SimBackend(model, sim_options(scenario, plant_rate_hz), eta0, q0)
    step = ControlStep(model, settings)

    data = ModelData(model)
    evaluate(model, data, configuration(eta0, q0), np.zeros(model.nv))
    path = trajectory(scenario.reference, data.p_e.copy(), data.R_e.copy())
    ref = path.sample(0.0, ToolReference())

    dt = 1.0 / cfg.loop.fast_rate_hz
    slow_every = cfg.loop.slow_every
    total = scenario.duration if duration is None else duration
    ticks = int(round(total / dt))
    trace = Trace()
    max_tau = 0.0
    wall0 = time.perf_counter()
    next_progress = wall0 + 1.0
    with backend:
        for i in range(ticks):
            t = i * dt
            meas = backend.read(t, dt)
            path.sample(t, ref)
            out = step(t, meas, ref, slow=i % slow_every == 0)
            command = Command(out.tau_m, out.tau_v)
            if command_path is not None:
                command = command_path(t, command)
            backend.write(t, dt, command)
            max_tau = max(max_tau, float(np.max(np.abs(out.tau_m))))
            if i % metrics_every == 0:
                _sample(trace, backend, t + dt, path, eta0, out.tau_m)
            if progress is not None and time.perf_counter() > next_progress:
                progress(t, total)
                next_progress += 1.0
    wall = time.perf_counter() - wall0
    summary = _summary(trace, step.law, ticks, total, wall, max_tau)
    summary.update(
        scenario=scenario.name, controller=settings.controller, fast_rate_hz=1.0 / dt,
        plant_rate_hz=plant_rate_hz, vehicle_prediction=settings.vehicle_prediction,
    )
    return summary, trace


def _sample(trace: Trace, backend: SimBackend, t: float, path, eta0: np.ndarray, tau_m) -> None:
    truth = backend.truth()
    ref = path.sample(truth.t, ToolReference())
    trace.t.append(truth.t)
    trace.ee_error.append(float(np.linalg.norm(truth.p_e - ref.p)))
    trace.ee_orientation_error.append(float(np.linalg.norm(so3_log(ref.R.T @ truth.R_e))))
    offset = truth.eta - eta0
    offset[3:] = (offset[3:] + math.pi) % (2 * math.pi) - math.pi
    trace.vehicle_offset.append(offset)
    trace.vehicle_velocity.append(float(np.linalg.norm(truth.nu[:3])))
    trace.tau_m.append(np.array(tau_m, float))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0


def _summary(trace: Trace, law, ticks: int, total: float, wall: float, max_tau: float) -> dict:
    a = trace.arrays()
    offset = a["vehicle_offset"].reshape(-1, 6)
    last_second = a["t"] >= a["t"][-1] - 1.0 if len(a["t"]) else np.array([], bool)
    return {
        "ee_rms_error_m": _rms(a["ee_error"]),
        "ee_max_error_m": float(np.max(a["ee_error"])) if len(a["ee_error"]) else 0.0,
        "ee_final_error_m": float(np.mean(a["ee_error"][last_second])) if last_second.any()
        else 0.0,
        "ee_rms_orientation_error_rad": _rms(a["ee_orientation_error"]),
        "vehicle_drift_rms_m": _rms(np.linalg.norm(offset[:, :3], axis=1)),
        "vehicle_velocity_rms": _rms(a["vehicle_velocity"]),
        "vehicle_attitude_rms_rad": _rms(np.linalg.norm(offset[:, 3:], axis=1)),
        "max_joint_torque_nm": max_tau,
        "saturation_fraction": law.saturation_count / max(ticks, 1),
        "u_slow_saturation_fraction": law.u_slow_saturation_count / max(ticks, 1),
        "joint_limit_fraction": law.joint_limit_count / max(ticks, 1),
        "faults": law.fault_count,
        "ticks": ticks,
        "duration_s": total,
        "wall_s": wall,
        "real_time_factor": total / wall if wall > 0 else math.inf,
    }
