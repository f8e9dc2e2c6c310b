"""The simulated ODIN as a :class:`uvmsd.backend.Backend`: plant, actuators, thrusters, sensors.

``read(t, dt)`` advances the plant in fixed steps (``1 / plant_rate_hz``) up to the backend time
``t`` and returns the measurements that have arrived by then, so the same object serves a
lock-step run (``t`` from a simulated clock, faster than real time) and a real-time run (``t``
from the wall clock). The first ``read`` after ``configure`` sets the plant's clock to ``t``.
``write`` holds the command: ``tau_m`` goes to the joint drives (saturated at ``tau_max``),
``tau_v`` (when not ``None``) to the thruster allocation; without a fresh ``tau_v`` for
``thruster_timeout_s`` the thrusters go to zero, as ArduSub's pilot-input failsafe does.
Randomness (sensor noise, random disturbance) comes from ``SimOptions.seed``: the same seed and
the same calls give identical trajectories. The plant steps of one read run in the compiled core
(``_core.advance``: the thruster lags, the disturbance rotated into body axes, the Verlet step),
back in Python only when a vehicle message is due (10-20 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uvmsd.backend import Backend, Command, JointMeasurement, Lifecycle, Measurements
from uvmsd.model import ModelData, UvmsModel, _core, build_model, configuration, evaluate
from uvmsd.model.kinematics import rotation_rpy

from .actuators import JointActuators, JointFriction
from .disturbance import Disturbance, RandomSpec, WaveSpec
from .plant import Plant, TrueState
from .sensors import SensorSpec, VehicleSensors
from .thrusters import Thrusters


@dataclass(frozen=True)
class SimOptions:
    """Simulator options (SI units). Defaults: 1 kHz plant, ArduSub-like sensing (20 Hz
    attitude, 10 Hz position, 30 ms latency), 16-bit encoders, mild joint friction, no
    disturbance."""

    plant_rate_hz: float = 1000.0
    sensors: SensorSpec = field(default_factory=SensorSpec)
    seed: int = 0
    encoder_counts_per_rev: int = 2**16
    velocity_cutoff_hz: float = 100.0
    joint_viscous: float = 0.2  # N m s/rad, every joint
    joint_coulomb: float = 0.2  # N m, every joint
    friction_smoothing: float = 0.01  # rad/s
    wave: WaveSpec | None = None
    random: RandomSpec | None = None
    allocation_damping: float = 1e-3
    thruster_timeout_s: float = 3.0
    max_catchup_s: float = 0.1  # a read never simulates more than this; the rest is skipped


def passive_equilibrium(
    model: UvmsModel, q: np.ndarray, eta: np.ndarray | None = None, iterations: int = 20
) -> np.ndarray:
    """``eta`` with roll and pitch such that gravity and buoyancy exert no moment on the vehicle
    with the arm held at ``q`` (rad): ``(R g_1[3:6])_{x,y} = 0`` (Eq. 39). Position and yaw
    are kept from ``eta`` (default zero). Newton with a finite-difference Jacobian."""
    eta = np.zeros(6) if eta is None else np.array(eta, float)
    q = np.asarray(q, float)
    data = ModelData(model)
    zero = np.zeros(model.nv)

    def residual(e: np.ndarray) -> np.ndarray:
        g1 = evaluate(model, data, configuration(e, q), zero).g[3:6]
        return (rotation_rpy(e[3], e[4], e[5]) @ g1)[:2]

    h = 1e-6
    for _ in range(iterations):
        r = residual(eta)
        if float(np.max(np.abs(r))) < 1e-12:
            break
        Jr = np.zeros((2, 2))
        for j in range(2):
            e = eta.copy()
            e[3 + j] += h
            Jr[:, j] = (residual(e) - r) / h
        eta[3:5] -= np.linalg.solve(Jr, r)
    return eta


class SimBackend(Backend):
    """The in-process simulated plant (ODIN + arm) behind the Backend interface.

    ``eta0`` (NED, Euler ZYX) and ``q0`` (rad) are the initial state (default: origin, zero
    joints, level); ``configure`` (and so ``activate``) resets to it.
    """

    def __init__(
        self,
        model: UvmsModel,
        options: SimOptions | None = None,
        eta0: np.ndarray | None = None,
        q0: np.ndarray | None = None,
    ):
        super().__init__()
        self.model = model
        self.options = opts = SimOptions() if options is None else options
        n = model.n
        self.eta0 = np.zeros(6) if eta0 is None else np.array(eta0, float).reshape(6)
        self.q0 = np.zeros(n) if q0 is None else np.array(q0, float).reshape(n)
        self.dt = 1.0 / opts.plant_rate_hz
        friction = None
        if opts.joint_viscous > 0 or opts.joint_coulomb > 0:
            friction = JointFriction(
                np.full(n, opts.joint_viscous),
                np.full(n, opts.joint_coulomb),
                opts.friction_smoothing,
            )
        self.plant = Plant(model, self.dt, "verlet", friction)
        self.actuators = JointActuators(
            model.tau_max, opts.encoder_counts_per_rev, opts.velocity_cutoff_hz
        )
        thrusters = tuple(model.plant.vehicle.thrusters)
        self.thrusters = (
            Thrusters(thrusters, self.dt, opts.allocation_damping) if thrusters else None
        )
        self.skipped_time = 0.0
        self._stamp = np.full(n, math.nan)
        self._joints = JointMeasurement(np.zeros(n), np.zeros(n), np.zeros(n), self._stamp)
        self._reset_state()

    @classmethod
    def from_config(
        cls,
        config: Any,
        options: SimOptions | None = None,
        eta0: np.ndarray | None = None,
        q0: np.ndarray | None = None,
    ) -> SimBackend:
        """Build from a :class:`uvmsd.config.Config` (its plant)."""
        return cls(build_model(config.plant), options, eta0, q0)

    # ------------------------------------------------------------------ lifecycle hooks

    def _reset_state(self) -> None:
        opts = self.options
        seeds = np.random.SeedSequence(opts.seed).spawn(2)
        self.sensors = VehicleSensors(opts.sensors, np.random.default_rng(seeds[0]))
        self.disturbance = Disturbance(
            opts.wave, opts.random, self._wave_mass(), np.random.default_rng(seeds[1])
        )
        self.plant.reset(self.eta0, self.q0)
        self.actuators.safe()
        self.actuators.reset(self.q0)
        if self.thrusters is not None:
            self.thrusters.safe()
            self.thrusters.thrust[:] = 0.0
        self._clock_set = False
        self._last_tau_v = -math.inf
        self._stamp[:] = math.nan
        self.skipped_time = 0.0

    def _wave_mass(self) -> float:
        """Effective mass (kg) along the wave direction at the initial state, arm locked:
        ``1 / (d_b^T [M11^-1]_lin d_b)`` with rigid and added mass (Eq. 36)."""
        if self.options.wave is None:
            return 0.0
        d = np.asarray(self.options.wave.direction, float)
        d_b = rotation_rpy(*self.eta0[3:]).T @ (d / np.linalg.norm(d))
        qpin = configuration(self.eta0, self.q0)
        data = evaluate(self.model, ModelData(self.model), qpin, np.zeros(self.model.nv))
        return 1.0 / float(d_b @ np.linalg.inv(data.M11)[:3, :3] @ d_b)

    def _on_configure(self) -> None:
        self._reset_state()

    def _on_deactivate(self) -> None:
        self.actuators.safe()
        if self.thrusters is not None:
            self.thrusters.safe()

    # ------------------------------------------------------------------ real-time path

    def prepare(self, t: float) -> None:
        """Advance the plant to ``t`` (s) ahead of the tick's read (real-time): in the time the
        loop would sleep, so the tick's compute is the daemon's alone."""
        if self.state is not Lifecycle.FINALIZED:
            self._advance(float(t))

    def read(self, t: float, dt: float) -> Measurements:
        """Advance the plant to ``t`` (s), if :meth:`prepare` has not, and return the
        measurements (real-time)."""
        if self.state is not Lifecycle.FINALIZED:
            self._advance(float(t))
            self.actuators.sample(self.plant.qpin[7:], self.plant.t)
            self._stamp[:] = self.plant.t
        self._joints.q[:] = self.actuators.q
        self._joints.qdot[:] = self.actuators.qdot
        self._joints.tau[:] = self.actuators.tau
        return Measurements(float(t), self.sensors.deliver(t), self._joints)

    def _advance(self, t: float) -> None:
        plant, dt = self.plant, self.dt
        if self._clock_set and plant.t + 0.5 * dt > t:
            return  # there already (the read after prepare)
        if not self._clock_set:
            plant.t = t
            self.sensors.reset(t)
            self._sample(t)
            self._clock_set = True
            return
        behind = t - plant.t
        if behind > self.options.max_catchup_s:
            skip = behind - self.options.max_catchup_s
            plant.t += skip
            self.skipped_time += skip
        thr = self.thrusters
        stale = t - self._last_tau_v > self.options.thruster_timeout_s
        if thr is not None and stale and thr.command_thrust.any():
            thr.safe()
        lags = None if thr is None else thr.core
        core, dist, tau = plant.core, self.disturbance.core, self.actuators.tau
        while plant.t + 0.5 * dt <= t:
            plant.t = _core.advance(core, lags, dist, plant.t, t, self.sensors.next_due, tau)
            self._sample(plant.t)

    def _sample(self, t: float) -> None:
        if self.sensors.due(t):
            self.sensors.sample(t, self.plant.eta, self.plant.mu[:6])

    def _write(self, t: float, dt: float, command: Command) -> bool:
        tau_m = np.asarray(command.tau_m, float)
        if tau_m.shape != (self.model.n,):
            return False
        self.actuators.command(tau_m)
        if command.tau_v is not None and self.thrusters is not None:
            self.thrusters.command(command.tau_v)
            self._last_tau_v = float(t)
        return True

    # ------------------------------------------------------------------ metrics

    def truth(self) -> TrueState:
        """The plant's true state (not real-time)."""
        return self.plant.truth()
