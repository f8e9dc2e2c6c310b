"""Controller settings (the YAML ``control:`` section): gains, task, damping, limits.

One frozen dataclass, :class:`ControlSettings`; every field has a default, a unit and the
equation it belongs to. Per-DOF gains are 6-tuples; a single number is broadcast to all six.
Construction checks the values and raises :class:`ValueError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

DOF_NAMES = ("u", "v", "w", "p", "q", "r")
"""Body-fixed vehicle DOF in the order of ``nu`` (surge, sway, heave, roll, pitch, yaw rate)."""

_GAINS_6 = ("K_P", "K_D", "K_I", "K_d", "K_v", "K_p", "K_vd")


def _six(name: str, value: object) -> tuple[float, ...]:
    values = (value,) if isinstance(value, (int, float)) else tuple(value)  # type: ignore[arg-type]
    if len(values) == 1:
        values = values * 6
    if len(values) != 6:
        raise ValueError(f"{name}: expected 1 or 6 numbers, found {len(values)}")
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) and v >= 0.0 for v in out):
        raise ValueError(f"{name}: expected finite numbers >= 0, found {out}")
    return out


def _check(name: str, value: float, strict: bool) -> None:
    ok = math.isfinite(value) and (value > 0.0 if strict else value >= 0.0)
    if not ok:
        bound = "> 0" if strict else ">= 0"
        raise ValueError(f"{name}: expected a finite number {bound}, found {value}")


def _dof_names(value: object) -> tuple[str, ...]:
    items = (value,) if isinstance(value, (int, str)) else tuple(value)  # type: ignore[arg-type]
    names = []
    for item in items:
        if isinstance(item, int) and not isinstance(item, bool) and 0 <= item < 6:
            names.append(DOF_NAMES[item])
        elif isinstance(item, str) and item in DOF_NAMES:
            names.append(item)
        else:
            raise ValueError(f"damp_dofs: expected 0..5 or one of u v w p q r, found {item!r}")
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"damp_dofs: expected distinct DOF, at least one, found {items}")
    return tuple(sorted(names, key=DOF_NAMES.index))


@dataclass(frozen=True, kw_only=True)
class ControlSettings:
    """Settings of the controllers of :mod:`uvmsd.control` (Eqs. 48, 53-66).

    Frames: tool gains act on the tool error in NED (inertial) axes, linear rows then angular
    rows; vehicle gains act on ``eta`` (NED position, Euler ZYX angles) or on body DOF
    ``u v w p q r``.
    """

    controller: Literal["two_time_scale", "no_damping", "fixed_base"] = "two_time_scale"
    """Which controller :func:`~uvmsd.control.make_controller` builds: the paper's composite
    law (Eq. 59), the same without ``u_slow`` (``u_slow = 0``), or the fixed-base baseline."""

    task: Literal["pose", "position"] = "pose"
    """Tool task of ``u_fast`` (Eqs. 61-62): the full 6-D pose, or the 3-D position with a
    joint posture task in the null space."""

    K_P: tuple[float, ...] = (100.0,) * 6
    """Eq. 62 proportional gain, 1/s^2, per task row [x y z; rotation x y z] (NED axes)."""

    K_D: tuple[float, ...] = (20.0,) * 6
    """Eq. 62 derivative gain, 1/s, per task row; ``2 sqrt(K_P)`` is critically damped."""

    K_I: tuple[float, ...] = (200.0,) * 6
    """Integral gain added to Eq. 62, 1/s^3, per task row. The shipped default 200 makes the
    tool law PID where the paper's Eq. 62 is PD; ``K_I: 0`` is the paper's law. It removes the
    steady tool error that unmodelled joint friction leaves (see ``laws.TaskIntegral``);
    ``K_I < K_P K_D`` keeps the error dynamics stable."""

    friction_coulomb: float = 0.2
    """Identified Coulomb friction of every joint (N m), compensated feed-forward (0 = off)."""

    friction_viscous: float = 0.2
    """Identified viscous friction of every joint (N m s/rad), compensated feed-forward."""

    friction_velocity: float = 0.01
    """Velocity (rad/s) over which the Coulomb feed-forward changes sign (tanh smoothing)."""

    friction_lookahead: float = 0.02
    """The feed-forward uses ``qdot + friction_lookahead u`` (s): the velocity the arm is about
    to have, so that a joint at rest gets the push it needs to start."""

    integral_limit: float = 5.0
    """Bound of the integral term per task row (m/s^2, rad/s^2): anti-windup."""

    K_d: tuple[float, ...] = (1.0,) * 6
    """Eq. 65 vehicle damping gain, 1/s, per ``eta`` row: the closed vehicle loop is
    ``eta_ddot = -K_d eta_dot`` on the damped DOF. The paper prints ``(eta_ddot)_ref = +K_d
    eta_dot`` and that damps too: its Eq. 64 enters Eq. 55 with ``-M12 u``; the code writes the
    same law as ``eta_ddot_ref = -K_d eta_dot``, ``u = -M12# (...)`` (see
    ``laws.vehicle_damping_reference``)."""

    K_v: tuple[float, ...] = (0.0,) * 6
    """Eq. 48 vehicle P gain on ``eta - eta_d``: N/m (x y z) and N m/rad (roll pitch yaw).
    All zero = passive vehicle (``tau_v = None``, nothing is sent to the thrusters)."""

    K_p: tuple[float, ...] = (0.0,) * 6
    """Eq. 66's vehicle gain, 1/s^2, per ``eta`` row: with any non-zero, Eq. 48 takes the
    paper's relation ``J_v^-1 K_v = M11(q) J_v^-1 K_p`` (``tau_v = -M11 J_v^-1 K_p (eta -
    eta_d)``, ``M11`` at the slow tick), so that the closed vehicle loop is Eq. 66's
    ``e_ddot + K_d e_dot + K_p e``. Exclusive with ``K_v``."""

    K_vd: tuple[float, ...] = (0.0,) * 6
    """Damping added to Eq. 48 on ``eta_dot``: N s/m (x y z) and N m s/rad (an extension: the
    paper's P law oscillates against thruster lag and MAVLink-rate sensing). 0 = pure Eq. 48;
    ignored when ``K_v`` and ``K_p`` are all zero."""

    reaction_feedforward: bool = False
    """Send the arm's reaction on the vehicle to the thrusters as part of ``tau_v``: ``M12 u +
    h1'`` (Eq. 46's vehicle rows with ``h1'`` of ``laws.h1_to_cancel``: ``h1`` without the
    hull's own drag and the static ``g1``), computed at the fast rate from the ``u`` of the
    tick, so the vehicle does not feel the arm (an extension: the paper's vehicle is passive
    or P-controlled)."""

    reaction_lead: float = 0.0
    """How far ahead (s) the reaction wrench is sent: ``w + reaction_lead w_dot`` (``w_dot``
    low-passed over ``reaction_filter``), so that the planned motion's reaction reaches the
    vehicle through the wrench path's lag (``wrench_lag``) on time."""

    reaction_delay: float = 0.5
    """The feed-forward starts this long (s) after the first vehicle estimate that rests on a
    message: the arm's start-up transient (the fast loop settling while the estimator
    converges) is left to the passive vehicle, whose momentum it returns; fed forward only in
    part it would leave the vehicle drifting."""

    reaction_filter: float = 0.05
    """Time constant (s) of the low-pass on the reaction wrench's rate ``w_dot``."""

    wrench_lag: float = 0.0
    """First-order lag (s) of the wrench path (MANUAL_CONTROL rate and the autopilot's own lag
    plus the thrusters' ``time_constant``): the fast law's Eqs. 51 and 53 use the wrench this
    model says has arrived, not the one sent. 0 = what is sent acts at once."""

    damp_dofs: tuple[str, ...] | None = None
    """Body DOF that ``u_slow`` damps (Eqs. 57, 64), names from ``u v w p q r`` (indices
    0..5 are accepted and normalized to names). ``None``: all six when the arm has n >= 6
    joints, else the translation ``u v w`` (strong inertial coupling needs n >= l, Eq. 57)."""

    u_slow_gate_on: float = 0.05
    """Eq. 57 as a gate: ``u_slow`` is switched on when the smallest singular value of the
    matrix that maps it to the vehicle's acceleration on ``damp_dofs`` (``(M11^-1 M12)[dofs]``,
    times the task null-space projector for a 3-D task; angular rows times the tool's lever,
    see ``laws.slow_authority``) reaches this, in (m/s^2)/(rad/s^2) = m/rad. The default
    follows the damping map (docs/damping.md): below it active damping buys less vehicle
    speed than it costs tool error; ODIN + Bravo sits at 0.002-0.003, so ``u_slow`` stays
    off there. 0 = always on (the paper's law)."""

    u_slow_gate_off: float = 0.04
    """``u_slow`` is switched off again when the margin falls below this (m/rad,
    ``<= u_slow_gate_on``): the hysteresis of the gate."""

    coupling_threshold: float = 0.01
    """Singular value of the authority matrix (m/rad) below which Eq. 58's inverse is damped;
    the largest damping is the same value (the inverse is damped on the matrix's own scale)."""

    u_slow_limit: float = 5.0
    """Euclidean norm limit of ``u_slow`` (rad/s^2); beyond it ``u_slow`` is scaled down and
    ``ControlOutput.u_slow_saturated`` is set."""

    u_slow_static: bool = False
    """Whether ``u_slow`` (Eq. 64) also cancels the static part ``g1`` of ``h1`` (weight and
    buoyancy moments of the arm on the vehicle). Off by default: ``g1`` is a constant wrench
    the arm can only answer with a constant acceleration, which drives it into its limits
    (docs/physics.md); the vehicle's own hydrostatics carry it instead."""

    u_slow_drag: bool = False
    """Whether ``u_slow`` (Eq. 64) also cancels the hull's own damping ``D_v(nu) nu`` (part of
    ``h1``). Off by default: that damping already works for us, and for ODIN's rotation
    (13.5 1/s) it is far stronger than ``K_d``, so cancelling it would weaken the damping."""

    u_fast_law: Literal["free_floating", "paper"] = "free_floating"
    """How ``u_fast`` (Eq. 61) gets the vehicle acceleration: ``free_floating`` substitutes
    Eq. 51 (``nu_dot`` predicted from ``q_ddot``, generalized Jacobian
    ``J* = J_e,m - J_e,v M11^-1 M12``); ``paper`` takes Eq. 61 literally with ``nu_dot`` from
    the estimate (``StateEstimate.nu_dot``) or, absent, Eq. 51 at the previous tick's ``u``."""

    posture_K: float = 25.0
    """Null-space posture task ``-posture_K (q - q_0) - posture_D qdot`` (1/s^2)."""

    posture_D: float = 10.0
    """Null-space posture damping (1/s)."""

    q_0: tuple[float, ...] | None = None
    """Posture ``q_0`` (rad, n values); ``None`` = the joint positions at ``reset``."""

    damping: float = 0.05
    """Largest damping ``lambda_max`` of the singularity-robust inverses (Eqs. 58, 61):
    ``lambda^2 = lambda_max^2 (1 - (sigma_min / threshold)^2)`` below the threshold, else 0."""

    singular_threshold: float = 0.02
    """Smallest singular value of the task Jacobian (m/rad, or 1 for angular rows) below which
    its inverse is damped."""

    eta_d_source: Literal["reset", "setpoint"] = "reset"
    """Where Eq. 48's ``eta_d`` comes from: the vehicle pose at ``reset`` or ``eta_d``."""

    eta_d: tuple[float, ...] = (0.0,) * 6
    """Vehicle setpoint (NED m, Euler ZYX rad) when ``eta_d_source`` is ``setpoint``."""

    joint_position_margin: float = 0.2
    """Soft joint limits (rad): within this distance of ``q_min``/``q_max`` the allowed
    velocity towards the limit falls linearly to zero."""

    joint_limit_time: float = 0.02
    """Time constant (s) in which the soft limits bring ``qdot`` back inside its allowed band:
    ``q_ddot`` is clamped to ``(qdot_allowed - qdot) / joint_limit_time``."""

    vehicle_prediction: Literal["hold", "constant_velocity", "model"] = "constant_velocity"
    """Vehicle state between vehicle messages (estimator): held, ``eta`` advanced with ``nu``
    held (Eq. 1), or ``nu`` advanced with ``nu_dot`` of Eq. 51."""

    prediction_blend: float = 1.0
    """Estimator correction gain in (0, 1] at each vehicle message: 1 = take the (forward
    predicted) measurement, smaller = complementary blend with the prediction."""

    max_prediction: float = 0.5
    """Longest extrapolation (s) past the newest vehicle message; beyond it the estimate holds."""

    def __post_init__(self) -> None:
        for name in _GAINS_6:
            object.__setattr__(self, name, _six(name, getattr(self, name)))
        if self.damp_dofs is not None:
            object.__setattr__(self, "damp_dofs", _dof_names(self.damp_dofs))
        eta_d = tuple(float(v) for v in self.eta_d)
        if len(eta_d) != 6 or not all(math.isfinite(v) for v in eta_d):
            raise ValueError(f"eta_d: expected 6 finite numbers, found {self.eta_d}")
        object.__setattr__(self, "eta_d", eta_d)
        if self.q_0 is not None:
            q_0 = tuple(float(v) for v in self.q_0)
            if not all(math.isfinite(v) for v in q_0):
                raise ValueError(f"q_0: expected finite numbers, found {self.q_0}")
            object.__setattr__(self, "q_0", q_0)
        for name in ("u_slow_limit", "singular_threshold", "coupling_threshold",
                     "friction_velocity", "joint_limit_time", "reaction_filter"):
            _check(name, getattr(self, name), strict=True)
        for name in ("u_slow_gate_on", "u_slow_gate_off", "reaction_lead", "reaction_delay",
                     "wrench_lag",
                     "integral_limit", "friction_coulomb", "friction_viscous",
                     "friction_lookahead", "posture_K", "posture_D", "damping",
                     "joint_position_margin", "max_prediction"):
            _check(name, getattr(self, name), strict=False)
        if self.u_slow_gate_off > self.u_slow_gate_on:
            raise ValueError(
                f"u_slow_gate_off: expected <= u_slow_gate_on ({self.u_slow_gate_on}), "
                f"found {self.u_slow_gate_off}"
            )
        if any(self.K_v) and any(self.K_p):
            raise ValueError("K_p: Eq. 66's gain replaces K_v; set one of them, found both")
        if not 0.0 < self.prediction_blend <= 1.0:
            raise ValueError(f"prediction_blend: expected (0, 1], found {self.prediction_blend}")
        choices = {
            "controller": ("two_time_scale", "no_damping", "fixed_base"),
            "task": ("pose", "position"),
            "u_fast_law": ("free_floating", "paper"),
            "eta_d_source": ("reset", "setpoint"),
            "vehicle_prediction": ("hold", "constant_velocity", "model"),
        }
        for name, allowed in choices.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"{name}: expected one of {allowed}, found {value!r}")

    def damp_indices(self, n: int) -> tuple[int, ...]:
        """Indices into ``nu`` of the damped DOF for an arm of ``n`` joints (see ``damp_dofs``)."""
        names = self.damp_dofs
        if names is None:
            names = DOF_NAMES if n >= 6 else DOF_NAMES[:3]
        return tuple(DOF_NAMES.index(name) for name in names)

    @property
    def vehicle_feedback(self) -> bool:
        """True when Eq. 48 is on (``K_v`` or Eq. 66's ``K_p`` not all zero)."""
        return any(self.K_v) or any(self.K_p)

    @property
    def passive(self) -> bool:
        """True when nothing is sent to the thrusters: Eq. 48 off and no reaction feed-forward."""
        return not (self.vehicle_feedback or self.reaction_feedforward)
