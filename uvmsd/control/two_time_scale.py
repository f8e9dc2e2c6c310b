"""The paper's two-time-scale controller (Eqs. 52-66) and its ``no_damping`` variant.

Partial feedback linearization (Eqs. 52-56): ``tau_m = M* u + h*`` with ``h*`` including the
vehicle P controller (Eq. 53), so that ``q_ddot = u`` and the vehicle obeys
``M11 nu_dot + h1 - tau_v = -M12 u`` (Eq. 55). The input has two parts (Eq. 59):

- ``u_fast`` (every fast tick, Eqs. 61-62): operational-space tracking of the tool pose (or
  position) in NED with feed-forward. By default the vehicle's reaction to the arm is
  predicted with Eq. 51, which turns Eq. 61 into ``u_fast = J*# (a_ref - b)`` with the
  generalized Jacobian ``J* = J_e,m - J_e,v M11^-1 M12`` and ``b = J_e_dot mu -
  J_e,v M11^-1 (h1 - tau_v)`` (``u_fast_law: free_floating``); ``paper`` uses
  ``u_fast = J_e,m# (a_ref - J_e_dot mu - J_e,v nu_dot)`` with a measured or predicted
  ``nu_dot``. The shipped ``K_I = 200`` adds an integral to Eq. 62 (PID); ``K_I: 0`` is the
  paper's PD law.
- ``u_slow`` (every slow tick, held, Eqs. 64-65): active damping of the chosen vehicle DOF,
  solved as accelerations on those DOF through the matrix ``A = (M11^-1 M12)[dofs] N`` that
  actually carries it to the vehicle (``N`` the task null-space projector when the task leaves
  joint freedom, else the identity). Eq. 57 on ``A`` is a gate: ``u_slow`` is on only while
  ``A``'s smallest singular value (m/rad, unit-consistent) is above ``u_slow_gate_on`` /
  ``_off`` (hysteresis). With a 6-D task on a 6-joint arm, ``u_slow`` is added to ``u_fast``
  and trades tool error against vehicle velocity.

With ``reaction_feedforward`` the arm's reaction ``M12 u + h1'`` (Eq. 46, vehicle rows) is
added to ``tau_v`` at the fast rate, ``reaction_lead`` seconds ahead, and the fast law models
the wrench that has arrived through the path's lag (``wrench_lag``); it starts
``reaction_delay`` after the first vehicle estimate that rests on a message (``vehicle_age <=
max_prediction``) and pauses while the estimate is stale.

The law is compiled whole (``cpp/control.cpp``, one call per tick); this class is its Python
face: the settings copied in, the held terms and counters as views, the :class:`ControlOutput`
of each tick. Only the static part of the reaction feed-forward's ``h1'`` (the arm's weight
change, a Newton-Euler pass at the slow rate) is computed here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from uvmsd.model import ModelData, UvmsModel, _core, configuration, evaluate
from uvmsd.model.terms import CouplingMargin, sigma_m

from .base import as6, safe_output
from .laws import limits
from .settings import ControlSettings
from .types import ControlOutput, StateEstimate, ToolReference

FAULTS = ("", "non-finite state estimate", "non-finite torque", "non-finite slow terms")
_NONE = np.zeros(0)


class Gate(NamedTuple):
    """The authority gate of Eq. 57's margin (``u_slow`` on at ``on``, off below ``off``, m/rad):
    ``active`` now, ``events`` switches since reset."""

    on: float
    off: float
    active: bool
    events: int


def law_settings(model: UvmsModel, settings: ControlSettings, damping: bool) -> _core.LawSettings:
    """The compiled law's settings from the ``control:`` section (not real-time)."""
    s, c = settings, _core.LawSettings()
    c.K_P, c.K_D, c.K_I = as6(s.K_P), as6(s.K_D), as6(s.K_I)
    c.K_d, c.K_v, c.K_p, c.K_vd = as6(s.K_d), as6(s.K_v), as6(s.K_p), as6(s.K_vd)
    c.integral_limit = s.integral_limit
    c.task_rows = 6 if s.task == "pose" else 3
    c.free_floating = s.u_fast_law == "free_floating"
    c.damping = damping
    c.passive, c.vehicle_feedback = s.passive, s.vehicle_feedback
    c.eta_d_from_reset = s.eta_d_source == "reset"
    c.dofs = np.asarray(s.damp_indices(model.n))  # nanobind converts to the core's types
    c.gate_on, c.gate_off = s.u_slow_gate_on, s.u_slow_gate_off
    c.coupling_threshold, c.u_slow_limit = s.coupling_threshold, s.u_slow_limit
    c.u_slow_static, c.u_slow_drag = s.u_slow_static, s.u_slow_drag
    c.posture_K, c.posture_D = s.posture_K, s.posture_D
    c.inverse_damping, c.singular_threshold = s.damping, s.singular_threshold
    c.reaction_feedforward, c.reaction_lead = s.reaction_feedforward, s.reaction_lead
    c.reaction_delay, c.reaction_filter = s.reaction_delay, s.reaction_filter
    c.wrench_lag, c.max_prediction = s.wrench_lag, s.max_prediction
    c.has_q_0 = s.q_0 is not None
    c.q_0 = np.asarray(s.q_0 if s.q_0 is not None else np.zeros(model.n))
    c.eta_d = np.asarray(s.eta_d)
    c.limits = limits(model, s)
    return c


class TwoTimeScaleController:
    """Composite controller ``u = u_slow + u_fast`` (Eq. 59) on the partially linearized UVMS.

    ``damping=False`` gives the ``no_damping`` baseline (``u_slow = 0``, Eqs. 54, 61 only).
    After each slow tick ``coupling`` holds Eq. 57's check on the authority matrix of
    ``dofs`` (``None`` before the first), ``controllable`` whether its margin is above the
    gate's off threshold, and ``gate`` whether ``u_slow`` is on (``u_slow_active``;
    ``gate.events`` counts the switches, ``gate_changed`` is True on the slow tick that
    switched). ``task_sigma_min`` is the last slow tick's smallest singular value of the task
    Jacobian. Counters and ``last_fault`` as :class:`~uvmsd.control.base.Controller`'s. Call
    ``update_slow`` before the first ``update_fast`` (it computes the held terms).
    """

    name = "two_time_scale"

    def __init__(self, model: UvmsModel, settings: ControlSettings, damping: bool = True):
        n = model.n
        if settings.q_0 is not None and len(settings.q_0) != n:
            raise ValueError(f"q_0: expected {n} values (one per joint), found {len(settings.q_0)}")
        self.model, self.settings = model, settings
        if not damping:
            self.name = "no_damping"
        self.dofs = settings.damp_indices(model.n)
        self.K_P, self.K_D, self.K_d = as6(settings.K_P), as6(settings.K_D), as6(settings.K_d)
        law = self.core = _core.TwoTimeScale(model.core, law_settings(model, settings, damping))
        self.q_0, self.eta_d, self.u_slow = law.q_0, law.eta_d, law.u_slow
        self._tau_v = None if settings.passive else law.tau_v
        self._out = (law.out_tau_m, law.out_tau_v, law.out_u_fast, law.out_u_slow, law.out_u)
        self._python_fault = ""  # why the last update raised before the core ran
        self._python_faults = 0  # with _core_faults_then, the core's count then (set by _fault)
        self._static_0 = np.full(6, np.nan)  # sigma_m at rest at the first fresh slow tick
        self._eta_0 = np.zeros(6)  # the vehicle pose then
        self._rest, self._zero = ModelData(model), np.zeros(model.nv)  # sigma_m's evaluation

    # ------------------------------------------------------------------ held terms, counters

    @property
    def tau_v(self) -> np.ndarray | None:
        """The held vehicle wrench (Eq. 48, a writable view), None when passive."""
        return self._tau_v

    ticks = property(lambda self: self.core.ticks)
    dt = property(lambda self: self.core.dt)
    saturation_count = property(lambda self: self.core.saturation_count)
    joint_limit_count = property(lambda self: self.core.joint_limit_count)
    u_slow_saturation_count = property(lambda self: self.core.u_slow_saturation_count)
    u_slow_saturated = property(lambda self: self.core.u_slow_saturated)
    u_slow_active = property(lambda self: self.core.u_slow_active)
    controllable = property(lambda self: self.core.controllable)
    gate_changed = property(lambda self: self.core.gate_changed)
    task_sigma_min = property(lambda self: self.core.task_sigma_min)

    @property
    def fault_count(self) -> int:
        return self.core.fault_count + self._python_faults

    @property
    def last_fault(self) -> str:
        if self._python_fault and self.core.fault_count == self._core_faults_then:
            return self._python_fault
        return FAULTS[self.core.last_fault]

    @property
    def gate(self) -> Gate:
        s = self.settings
        return Gate(s.u_slow_gate_on, s.u_slow_gate_off, self.core.gate_active,
                    self.core.gate_events)

    @property
    def coupling(self) -> CouplingMargin | None:
        """Eq. 57 on the authority matrix at the last slow tick."""
        done, rank, required, smin, smax = self.core.coupling
        return CouplingMargin(rank, required, smin, smax) if done else None

    # ------------------------------------------------------------------ interface

    def reset(self, estimate: StateEstimate, reference: ToolReference) -> None:
        """Start a run at ``estimate`` (not real-time critical): ``q_0`` (unless configured),
        ``eta_d`` (when ``eta_d_source`` is ``reset``), the held terms and the counters."""
        self.core.reset(estimate.eta, estimate.nu, estimate.q, estimate.qdot)
        self._python_fault, self._python_faults = "", 0
        self._static_0[:] = np.nan

    def update_slow(self, t: float, estimate: StateEstimate, data: ModelData) -> None:
        """Slow tick (real-time): hold ``tau_v`` (Eq. 48/66), gate ``u_slow`` by Eq. 57's
        margin and compute it (Eqs. 64-65), norm-limited; non-finite: zero, counted."""
        s = self.settings
        try:
            if s.reaction_feedforward and estimate.vehicle_age <= s.max_prediction:
                self.core.static_change[:] = self._static_change(estimate)
            self.core.slow(t, estimate.eta, estimate.nu, estimate.q, estimate.qdot,
                           estimate.vehicle_age, data.core)
        except Exception as e:  # real-time path: a status, never a raise
            self.u_slow[:] = 0.0
            if self._tau_v is not None:
                self._tau_v[:] = 0.0
            self._fault(f"update_slow: {type(e).__name__}: {e}")

    def update_fast(
        self, t: float, estimate: StateEstimate, reference: ToolReference, data: ModelData
    ) -> ControlOutput:
        """Fast tick (real-time): the joint torques; never raises."""
        nu_dot = estimate.nu_dot
        r = reference
        try:
            self.core.fast(t, estimate.eta, estimate.nu, estimate.q, estimate.qdot,
                           _NONE if nu_dot is None else nu_dot, r.p, r.R, r.v, r.w, r.a,
                           r.alpha, data.core)
        except Exception as e:  # real-time path: a status, never a raise
            self._fault(f"update_fast: {type(e).__name__}: {e}")
            return safe_output(self.model.n, self.settings.passive)
        return self.output()

    def _fault(self, why: str) -> None:
        self._python_faults += 1
        self._python_fault = why
        self._core_faults_then = self.core.fault_count

    def output(self) -> ControlOutput:
        """The last fast tick's :class:`ControlOutput` (copies of the compiled output)."""
        sat, u_slow_sat, torque_sat, limited, fault, active = self.core.out_flags
        if fault:
            return safe_output(self.model.n, self.settings.passive)
        tau_m, tau_v, u_fast, u_slow, u = self._out
        return ControlOutput(
            tau_m=tau_m.copy(), tau_v=None if self._tau_v is None else tau_v.copy(),
            u_fast=u_fast.copy(), u_slow=u_slow.copy(), saturated=sat,
            u_slow_saturated=u_slow_sat, u=u.copy(), torque_saturated=torque_sat,
            joint_limited=limited, u_slow_active=active,
        )

    def _static_change(self, estimate: StateEstimate) -> np.ndarray:
        """How much the arm's weight and buoyancy wrench on the vehicle (``sigma_m`` of
        Eqs. 41-42 at rest, at the attitude of the start) has changed with the posture since
        the first fresh slow tick (N, N m, body axes): the hull's hydrostatics carry the trim
        the run started at, the thrusters the change the arm's motion makes. The attitude stays
        that of the start: the arm's weight is part of the vehicle's righting moment, kept."""
        if not np.isfinite(self._static_0).all():
            self._eta_0[:] = estimate.eta
        zero = self._zero
        qpin = configuration(self._eta_0, estimate.q)
        # at rest: the model evaluated at (qpin, 0), not the tick's (its water forces on the
        # moving arm, fed forward as if static, made the vehicle drift twice as much)
        rest = evaluate(self.model, self._rest, qpin, zero)
        static = sigma_m(self.model, rest, qpin, zero, zero)
        if not np.isfinite(self._static_0).all():
            self._static_0[:] = static
        return static - self._static_0
