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
  ``nu_dot``.
- ``u_slow`` (every slow tick, held, Eqs. 64-65): active damping of the chosen vehicle DOF.
  When the tool task uses every joint (6-D task, n = 6) it is added to ``u_fast`` and trades
  tool error against vehicle velocity; when the task leaves joint freedom (3-D task, or
  n > 6) it acts in the task's null space together with the posture task.
"""

from __future__ import annotations

import numpy as np

from uvmsd.model import ModelData, UvmsModel
from uvmsd.model.terms import CouplingMargin, h_star

from .base import Controller
from .laws import (
    controllability,
    free_floating_bias,
    generalized_jacobian,
    h1_to_cancel,
    nu_dot_eq51,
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
    After each slow tick ``coupling`` holds Eq. 57's check on ``damp_dofs`` and
    ``controllable`` its outcome with the numeric margin; when it fails ``u_slow`` still uses
    the damped inverse (least-squares damping of what the arm can reach).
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
        self._M11_inv_tau_v: np.ndarray | None = None
        self._u_prev = np.zeros(model.n)

    def _reset(self, estimate: StateEstimate, reference: ToolReference) -> None:
        self._u_prev[:] = 0.0
        self._M11_inv_tau_v = None
        self.coupling = None
        self.controllable = False

    def _slow(self, t: float, estimate: StateEstimate, data: ModelData) -> None:
        """Hold ``M11^-1 tau_v`` and compute ``u_slow`` (Eqs. 57, 64-65), norm-limited."""
        s = self.settings
        self._inverse.update(self._task_jacobian(data))
        self._M11_inv_tau_v = None if self.tau_v is None else np.linalg.solve(data.M11, self.tau_v)
        self.coupling, self.controllable = controllability(data, self.dofs, s.coupling_min_sigma)
        if not self.active_damping:
            return
        nu_dot_ref = vehicle_damping_reference(estimate.eta, estimate.nu, self.K_d)
        h1_part = h1_to_cancel(self.model, data, estimate.nu, s.u_slow_static, s.u_slow_drag)
        u_slow = slow_input(data, nu_dot_ref, h1_part, self.dofs, s.coupling_threshold, s.damping)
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
        if s.u_fast_law == "free_floating":
            bias = free_floating_bias(data, self._M11_inv_tau_v)
        else:
            nu_dot = estimate.nu_dot
            if nu_dot is None:
                nu_dot = nu_dot_eq51(data, self._u_prev, self._M11_inv_tau_v)
            bias = data.Jdot_mu_e + J[:, :6] @ nu_dot
        k = self.task_rows
        J_pinv = self._inverse.apply(J_task)
        u_null = self._posture(estimate)
        u_fast = J_pinv @ (a_ref[:k] - bias[:k] - J_task @ u_null) + u_null
        u_slow = self.u_slow
        if k < self.model.n:  # the task leaves joint freedom: u_slow in its null space
            u_slow = u_slow - J_pinv @ (J_task @ u_slow)
        b = data.h_star if self.tau_v is None else h_star(data, self.tau_v)  # Eq. 53
        out = self._finish(u_fast, u_slow, estimate, data.M_star, b)
        if out.u is not None:
            self._u_prev[:] = out.u
        return out
