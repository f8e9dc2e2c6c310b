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
"""

from __future__ import annotations

import math

import numpy as np

from uvmsd.model import ModelData, UvmsModel, configuration
from uvmsd.model.terms import CouplingMargin, h_star, sigma_m

from .base import Controller
from .laws import (
    AuthorityGate,
    controllability,
    free_floating_bias,
    generalized_jacobian,
    h1_to_cancel,
    nu_dot_eq51,
    slow_authority,
    slow_input,
    tool_acceleration_ref,
    vehicle_damping_reference,
)
from .linalg import TaskInverse
from .settings import ControlSettings
from .types import ControlOutput, StateEstimate, ToolReference


class TwoTimeScaleController(Controller):
    """Composite controller ``u = u_slow + u_fast`` (Eq. 59) on the partially linearized UVMS.

    ``damping=False`` gives the ``no_damping`` baseline (``u_slow = 0``, Eqs. 54, 61 only).
    After each slow tick ``coupling`` holds Eq. 57's check on the authority matrix of
    ``damp_dofs`` (``laws.slow_authority``), ``controllable`` whether its margin is above the
    gate's off threshold, and ``gate`` (``laws.AuthorityGate``) whether ``u_slow`` is on
    (``u_slow_active``; ``gate.events`` counts the switches, ``gate_changed`` is True on the
    slow tick that switched).
    ``task_sigma_min`` is the last slow tick's smallest singular value of the task Jacobian.
    Call ``update_slow`` before the first ``update_fast`` (it computes the held terms).
    """

    name = "two_time_scale"

    def __init__(self, model: UvmsModel, settings: ControlSettings, damping: bool = True):
        super().__init__(model, settings)
        self.active_damping = damping
        if not damping:
            self.name = "no_damping"
        self.dofs = settings.damp_indices(model.n)
        self.coupling: CouplingMargin | None = None
        self.controllable = False
        self._inverse = TaskInverse(settings.singular_threshold, settings.damping)
        self.gate = AuthorityGate(settings.u_slow_gate_on, settings.u_slow_gate_off)
        self.gate_changed = False
        self._M11_inv_tau_v: np.ndarray | None = None
        self._u_prev = np.zeros(model.n)
        self._fast_wrench = settings.reaction_feedforward or settings.wrench_lag > 0.0
        self._reaction = np.zeros(6)  # w = M12 u + h1' of the last tick (N, N m)
        self._reaction_rate = np.zeros(6)  # planned w_dot, low-passed (N/s, N m/s)
        self._plan_prev = np.full(6, np.nan)  # M12 u_plan of the last tick
        self._h1_part = np.zeros(6)
        self._static_0 = np.full(6, np.nan)  # sigma_m at rest at the first fresh slow tick
        self._eta_0 = np.zeros(6)  # the vehicle pose then
        self._vehicle_fresh = False  # the vehicle estimate rests on a message (slow tick)
        self._fresh_since = math.nan  # s: the first slow tick with a fresh estimate
        self._tau_v_arrived = np.zeros(6)  # the wrench path's output, as modelled

    def _reset(self, estimate: StateEstimate, reference: ToolReference) -> None:
        self._u_prev[:] = 0.0
        self._M11_inv_tau_v = None
        self.coupling = None
        self.controllable = False
        self.gate.reset()
        self.gate_changed = False
        self.u_slow_active = False
        self._reaction[:] = 0.0
        self._reaction_rate[:] = 0.0
        self._plan_prev[:] = np.nan
        self._h1_part[:] = 0.0
        self._static_0[:] = np.nan
        self._vehicle_fresh = False
        self._fresh_since = math.nan
        self._tau_v_arrived[:] = 0.0 if self.tau_v is None else self.tau_v

    def _slow(self, t: float, estimate: StateEstimate, data: ModelData) -> None:
        """Hold ``M11^-1 tau_v``, gate ``u_slow`` by Eq. 57's margin on its authority matrix and
        compute it (Eqs. 64-65), norm-limited."""
        s = self.settings
        J_task = self._task_jacobian(data)
        self._inverse.update(J_task)
        self._M11_inv_tau_v = None if self.tau_v is None else np.linalg.solve(data.M11, self.tau_v)
        self._vehicle_fresh = estimate.vehicle_age <= s.max_prediction
        if self._vehicle_fresh and math.isnan(self._fresh_since):
            self._fresh_since = t
        if s.reaction_feedforward and self._vehicle_fresh:
            self._h1_part[:] = h1_to_cancel(self.model, data, estimate.nu, False, False)
            self._h1_part += self._static_change(estimate, data)
        N = None
        if self.task_rows < self.model.n:  # u_slow reaches the plant through the null space
            N = np.eye(self.model.n) - self._inverse.apply(J_task) @ J_task
        lever = max(float(np.linalg.norm(data.p_e - estimate.eta[:3])), 0.1)
        A = slow_authority(data, self.dofs, lever, N)
        self.coupling, self.controllable = controllability(A, s.u_slow_gate_off)
        if not self.active_damping:
            return
        self.gate_changed = self.gate.update(self.coupling.sigma_min)
        self.u_slow_active = self.gate.active
        if not self.gate.active:
            self.u_slow[:] = 0.0
            self.u_slow_saturated = False
            return
        nu_dot_ref = vehicle_damping_reference(estimate.eta, estimate.nu, self.K_d)
        h1_part = h1_to_cancel(self.model, data, estimate.nu, s.u_slow_static, s.u_slow_drag)
        u_slow = slow_input(data, A, nu_dot_ref, h1_part, self.dofs, lever, s.coupling_threshold)
        norm = float(np.sqrt(u_slow @ u_slow))
        self.u_slow_saturated = norm > s.u_slow_limit
        if self.u_slow_saturated:
            u_slow *= s.u_slow_limit / norm
            self.u_slow_saturation_count += 1
        self.u_slow[:] = u_slow

    @property
    def task_sigma_min(self) -> float:
        """Smallest singular value of the task Jacobian at the last slow tick."""
        return self._inverse.s_min

    def _task_jacobian(self, data: ModelData) -> np.ndarray:
        """The rows of the task: the generalized Jacobian ``J*`` (free-floating law, Eq. 61
        with Eq. 51) or the arm columns of ``J_e`` (the paper's literal Eq. 61)."""
        if self.settings.u_fast_law == "free_floating":
            return generalized_jacobian(data)[: self.task_rows]
        return data.J_e[: self.task_rows, 6:]

    def _fast(
        self, t: float, estimate: StateEstimate, reference: ToolReference, data: ModelData
    ) -> ControlOutput:
        s = self.settings
        mu = self._mu_of(estimate)
        J = data.J_e
        a_ref = tool_acceleration_ref(
            reference.p, reference.R, reference.v, reference.w, reference.a, reference.alpha,
            data.p_e, data.R_e, J @ mu, self.K_P, self.K_D, self.integral, self.dt,
        )
        J_task = self._task_jacobian(data)
        tau_v, M11_inv_tau_v = self.tau_v, self._M11_inv_tau_v
        if self._fast_wrench and tau_v is not None:
            tau_v = self._arrived_wrench()
            M11_inv_tau_v = np.linalg.solve(data.M11, tau_v)
        if s.u_fast_law == "free_floating":
            bias = free_floating_bias(data, M11_inv_tau_v)
        else:
            nu_dot = estimate.nu_dot
            if nu_dot is None:
                nu_dot = nu_dot_eq51(data, self._u_prev, M11_inv_tau_v)
            bias = data.Jdot_mu_e + J[:, :6] @ nu_dot
        k = self.task_rows
        J_pinv = self._inverse.apply(J_task)
        u_null = self._posture(estimate)
        u_fast = J_pinv @ (a_ref[:k] - bias[:k] - J_task @ u_null) + u_null
        u_slow = self.u_slow
        if k < self.model.n:  # the task leaves joint freedom: u_slow in its null space
            u_slow = u_slow - J_pinv @ (J_task @ u_slow)
        b = data.h_star if tau_v is None else h_star(data, tau_v)  # Eq. 53
        out = self._finish(u_fast, u_slow, estimate, data.M_star, b)
        if out.u is not None:
            self._u_prev[:] = out.u
            if (s.reaction_feedforward and out.tau_v is not None and self._vehicle_fresh
                    and t - self._fresh_since >= s.reaction_delay):
                a_d = np.concatenate((reference.a, reference.alpha))
                plan = J_pinv @ (a_d[:k] - bias[:k] - J_task @ u_null) + u_null
                out.tau_v += self._reaction_ahead(data, reference, out.u, plan)
        return out

    def _reaction_ahead(
        self, data: ModelData, reference: ToolReference, u: np.ndarray, plan: np.ndarray
    ) -> np.ndarray:
        """The arm's reaction on the vehicle ``w = M12 u + h1'`` (Eq. 46, vehicle rows; N, N m,
        body axes) sent ``reaction_lead`` ahead: ``w + lead w_dot_plan``, the rate of the
        planned motion's reaction ``M12 u_plan`` (``u_plan = J# (a_d - b)``: the reference's
        own acceleration, no feedback terms) differenced over the tick and low-passed over
        ``reaction_filter``. The plan carries no sensing noise, so the lead does not amplify
        it. Real-time."""
        s = self.settings
        w = data.M12 @ u + self._h1_part
        self._reaction[:] = w
        if s.reaction_lead <= 0.0:
            return w
        w_plan = data.M12 @ plan
        if self.dt > 0.0 and np.isfinite(self._plan_prev).all():
            k = self.dt / (s.reaction_filter + self.dt)
            rate = (w_plan - self._plan_prev) / self.dt
            self._reaction_rate += k * (rate - self._reaction_rate)
        self._plan_prev[:] = w_plan
        return w + s.reaction_lead * self._reaction_rate

    def _static_change(self, estimate: StateEstimate, data: ModelData) -> np.ndarray:
        """How much the arm's weight and buoyancy wrench on the vehicle (``sigma_m`` of
        Eqs. 41-42 at rest, at the attitude of the start) has changed with the posture since
        the first slow tick (N, N m, body axes): the hull's hydrostatics carry the trim the run
        started at, the thrusters the change the arm's motion makes. The attitude stays that of
        the start: the arm's weight is part of the vehicle's righting moment, kept."""
        if not np.isfinite(self._static_0).all():
            self._eta_0[:] = estimate.eta
        zero = np.zeros(self.model.nv)
        qpin = configuration(self._eta_0, estimate.q)
        static = sigma_m(self.model, data, qpin, zero, zero)
        if not np.isfinite(self._static_0).all():
            self._static_0[:] = static
        return static - self._static_0

    def _arrived_wrench(self) -> np.ndarray:
        """The wrench the vehicle feels now, as the first-order model of the wrench path says
        (``wrench_lag``): the held Eq. 48 wrench plus the last tick's reaction feed-forward,
        lagged. Real-time."""
        s = self.settings
        sent = self.tau_v
        if s.reaction_feedforward:
            sent = sent + self._reaction + s.reaction_lead * self._reaction_rate
        if s.wrench_lag <= 0.0:
            self._tau_v_arrived[:] = sent
        else:
            self._tau_v_arrived += (1.0 - math.exp(-self.dt / s.wrench_lag)) * (
                sent - self._tau_v_arrived)
        return self._tau_v_arrived
