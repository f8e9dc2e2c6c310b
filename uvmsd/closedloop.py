"""`uvmsd sim`: one scenario in closed loop, lock-step with the simulated ODIN.

Simulated time advances with the control ticks (faster than real time): each fast tick reads the
backend (which integrates the plant up to the tick's time), estimates the vehicle state from the
simulated MAVLink-rate sensing, evaluates the model once at the estimate, runs the slow task
every k-th tick and the fast task every tick, and writes the torques (one
:class:`~uvmsd.control.step.ControlStep`, the step the daemon's tick runs too), through the
daemon's loop (:class:`~uvmsd.control_loop.ControlLoop`) on a lock-step clock. The metrics
compare the plant's TRUE tool pose with the reference, sampled every ``metrics_every`` ticks.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.backend import SimBackend

from .backend import Command
from .control.linalg import so3_log, wrap_angle
from .control.step import ControlStep
from .control.types import ToolReference
from .control_loop import ControlLoop, LockStep
from .model import ModelData, build_model, configuration, evaluate
from .scenario import Scenario, scenario_plant, scenario_settings, sim_options, trajectory
from .timing import TimingStats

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


class ScenarioTick:
    """The lock-step run's tick: the shared control step on the scenario's reference, every
    tick, no modes (the runs compare controllers, the baselines included, on one reference;
    the daemon would abort a move its error took past ``loop.motion.abort_error``).
    ``command_path`` (see :func:`run`) stands between the controller and the plant."""

    finished = False

    def __init__(self, step: ControlStep, path: Any, slow_every: int,
                 command_path: Callable[[float, Command], Command] | None = None):
        self.step, self.path, self.slow_every = step, path, slow_every
        self.command_path = command_path
        self.ref = path.sample(0.0, ToolReference())
        self.tau_m = np.zeros(step.model.n)
        self.max_tau = 0.0

    def tick(self, i: int, t: float, meas: Any) -> Command:
        """The scenario's reference at ``t``, then the control step."""
        self.path.sample(t, self.ref)
        out = self.step(t, meas, self.ref, slow=i % self.slow_every == 0)
        self.tau_m = out.tau_m
        self.max_tau = max(self.max_tau, float(np.max(np.abs(out.tau_m))))
        command = Command(out.tau_m, out.tau_v)
        return command if self.command_path is None else self.command_path(t, command)

    def safe_command(self) -> Command:
        """Zero torque, passive vehicle (after the last tick: the plant does not advance)."""
        return Command(np.zeros(self.step.model.n))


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
    eta0, q0 = scenario.initial.state(model)
    backend = SimBackend(model, sim_options(scenario, plant_rate_hz), eta0, q0)
    step = ControlStep(model, settings)

    data = ModelData(model)
    evaluate(model, data, configuration(eta0, q0), np.zeros(model.nv))
    path = trajectory(scenario.reference, data.p_e.copy(), data.R_e.copy())
    tick = ScenarioTick(step, path, cfg.loop.slow_every, command_path)

    total = scenario.duration if duration is None else duration
    rate = cfg.loop.fast_rate_hz
    clock = LockStep(rate, int(round(total / (1.0 / rate))))
    trace = Trace()
    wall0 = time.perf_counter()
    next_progress = [wall0 + 1.0]

    def record(i: int, wake_us: float, compute_us: float) -> None:
        if i % metrics_every == 0:
            _sample(trace, backend, path, eta0, tick.tau_m)
        if progress is not None and time.perf_counter() > next_progress[0]:
            progress(i * clock.dt, total)
            next_progress[0] += 1.0

    with backend:
        ControlLoop(backend, tick, clock, TimingStats(1), record).run()
    wall = time.perf_counter() - wall0
    summary = _summary(trace, step.law, clock.ticks, total, wall, tick.max_tau)
    summary.update(
        scenario=scenario.name, controller=settings.controller, fast_rate_hz=1.0 / clock.dt,
        plant_rate_hz=plant_rate_hz, vehicle_prediction=settings.vehicle_prediction,
    )
    return summary, trace


def _sample(trace: Trace, backend: SimBackend, path: Any, eta0: np.ndarray, tau_m) -> None:
    truth = backend.truth()
    ref = path.sample(truth.t, ToolReference())
    trace.t.append(truth.t)
    trace.ee_error.append(float(np.linalg.norm(truth.p_e - ref.p)))
    trace.ee_orientation_error.append(float(np.linalg.norm(so3_log(ref.R.T @ truth.R_e))))
    offset = truth.eta - eta0
    offset[3:] = wrap_angle(offset[3:])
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
