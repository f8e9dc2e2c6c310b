"""Scripted scenarios (`config/scenarios/*.yaml`): initial state, tool reference, disturbance.

A scenario file is strict like the config (the same engine: unknown keys are errors with
file:line). The tool reference is given relative to the tool pose at the start, in the inertial
frame, and turned into a :mod:`uvmsd.trajectory` by :func:`trajectory`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .config.engine import Issue, Section, array, load_named, param, section, shipped_names
from .config.joints import joint_angle_issues
from .control.linalg import so3_exp
from .trajectory import Hold, Periodic, ToolLimits, ToolMove, Trajectory, at_rest

if TYPE_CHECKING:
    from sim.backend import SimOptions

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "config" / "scenarios"
_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


@section
class Initial(Section):
    """Where the run starts."""

    q: tuple[float, ...] = param((), doc="joint posture, rad (default: all zero)")
    eta: np.ndarray = array(6, default=0.0, doc="vehicle pose [x y z roll pitch yaw], m, rad")
    equilibrium: bool = param(
        True, doc="start the passive vehicle at the attitude where the arm's static moment and "
        "the vehicle's righting moment balance (roll and pitch of eta are then ignored)"
    )

    def fits(self, against: Any) -> Iterator[Issue]:
        """``q`` against the plant of the config ``against`` (count and joint limits)."""
        if self.q:
            yield from joint_angle_issues(self.q, against.manipulator, ("q",))

    def state(self, model: Any, q_default: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(eta0, q0)`` on ``model``: ``q`` (else ``q_default``, else zero) and ``eta``, its
        roll and pitch those of the passive vehicle at rest with ``equilibrium``."""
        from sim.backend import passive_equilibrium

        if self.q:
            q0 = np.array(self.q, float)
        else:
            q0 = np.zeros(model.n) if q_default is None else np.array(q_default, float)
        eta0 = np.array(self.eta, float)
        if self.equilibrium:
            eta0 = passive_equilibrium(model, q0, eta0)
        return eta0, q0


@section
class Reference(Section):
    """The tool reference, relative to the initial tool pose, inertial frame."""

    kind: Literal["hold", "move", "circle", "swing"] = param("hold")
    start: float = param(1.0, ge=0, unit="s", doc="when the motion starts")
    offset: np.ndarray = array(3, default=0.0, unit="m", doc="move: target - initial tool point")
    rotation: np.ndarray = array(3, default=0.0, unit="rad", doc="move: rotation vector")
    duration: float = param(2.0, gt=0, unit="s", doc="move: duration (jerk-limited, ruckig)")
    radius: float = param(0.1, gt=0, unit="m", doc="circle radius")
    plane: Literal["xy", "xz", "yz"] = param("xy", doc="circle plane (inertial axes)")
    amplitude: np.ndarray = array(3, default=0.0, unit="m", doc="swing amplitude per axis")
    frequency_hz: float = param(0.2, gt=0, unit="Hz", doc="circle/swing frequency")
    ramp: float = param(1.0, ge=0, unit="s", doc="circle/swing: smooth ramp-in time")


@section
class Disturbance(Section):
    """External wrenches on the vehicle (the current is ``Scenario.current``), NED axes."""

    wave_amplitude: float = param(
        0.0, ge=0, unit="m", doc="wave: displacement amplitude of the passive vehicle (0 = off)"
    )
    wave_direction: np.ndarray = array(3, default=0.0, doc="wave force direction, NED")
    wave_period: float = param(6.0, gt=0, unit="s", doc="wave period")
    random_force: np.ndarray = array(3, default=0.0, ge=0, unit="N", doc="RMS per axis")

    def validate(self) -> Iterator[Issue]:
        if self.wave_amplitude > 0 and not np.any(self.wave_direction):
            yield Issue(("wave_direction",), "a non-zero direction", "zeros")


@section
class Scenario(Section):
    """One scripted run."""

    purpose: str = param(doc="what the scenario shows")
    duration: float = param(20.0, gt=0, unit="s")
    seed: int = param(1, ge=0, doc="noise and disturbance seed")
    current: np.ndarray | None = param(None, shape=(3,), unit="m/s", doc="overrides the config")
    vehicle_gain: np.ndarray | None = param(
        None, shape=(6,), ge=0, doc="K_v of Eq. 48 (station keeping); default: the config's"
    )
    vehicle_damping: np.ndarray | None = param(
        None, shape=(6,), ge=0, doc="K_vd added to Eq. 48 (station keeping); default: config's"
    )
    posture: str = param(
        "", doc="start posture (a name of the config's postures:); the daemon homes the arm "
        "there in joint space first when it is elsewhere ('' = start where the tool is)"
    )
    initial: Initial = param(factory=Initial)
    reference: Reference = param(factory=Reference)
    disturbance: Disturbance = param(factory=Disturbance)
    name: str = param("", yaml=False)

    def validate(self) -> Iterator[Issue]:
        if self.reference.kind == "swing" and not np.any(self.reference.amplitude):
            yield Issue(("reference", "amplitude"), "a non-zero swing amplitude", "zeros")


def scenario_names() -> list[str]:
    """The scenarios shipped in ``config/scenarios``."""
    return shipped_names(SCENARIO_DIR)


def load_scenario(name_or_path: str, cfg: Any = None) -> Scenario:
    """A shipped scenario by name, or a scenario file by path; with ``cfg`` (the Config it
    will run with) also checked against its plant (ConfigError with file:line)."""
    return load_named(Scenario, SCENARIO_DIR, name_or_path, "scenario", cfg)


def trajectory(ref: Reference, p0: np.ndarray, R0: np.ndarray) -> Trajectory:
    """The reference trajectory starting from the initial tool pose ``(p0, R0)`` (NED)."""
    if ref.kind == "hold":
        return Hold(p0.copy(), R0.copy())
    if ref.kind == "move":
        R1 = so3_exp(np.asarray(ref.rotation)) @ R0
        limits = ToolLimits.lasting(float(np.linalg.norm(ref.offset)),
                                    float(np.linalg.norm(ref.rotation)), ref.duration)
        return ToolMove(ref.start, at_rest(p0, R0), p0 + ref.offset, R1, limits, ref.duration)
    axes = np.eye(3)
    i, j = _PLANES[ref.plane]
    return Periodic(
        ref.kind,
        p0.copy(),
        R0.copy(),
        ref.start,
        ref.frequency_hz,
        ref.ramp,
        radius=ref.radius,
        e1=axes[i],
        e2=axes[j],
        amplitude=np.asarray(ref.amplitude, float),
    )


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


def scenario_plant(cfg: Any, scenario: Scenario) -> Any:
    """The config's plant with the scenario's ocean current (when it sets one)."""
    plant = cfg.plant
    if scenario.current is not None:
        env = dataclasses.replace(plant.environment, current=scenario.current)
        plant = dataclasses.replace(plant, environment=env)
    return plant


def sim_options(scenario: Scenario, plant_rate_hz: float) -> SimOptions:
    """The simulator options of ``scenario`` (seed, wave, random disturbance)."""
    from sim.backend import SimOptions
    from sim.disturbance import RandomSpec, WaveSpec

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
