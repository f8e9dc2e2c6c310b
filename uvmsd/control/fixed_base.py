"""Baseline: operational-space computed torque for an arm on a fixed base.

What a user without the paper runs: the arm's own model ``M_m q_ddot + C_m qdot + D_m qdot +
g_m = tau_m`` (Eq. 32, ``M_m = M22``) and its base-frame kinematics ``p_dot = J_m' qdot``
(Eq. 2), with the tool reference expressed in the vehicle frame captured at ``reset``. The
vehicle's motion (``nu``, ``nu_dot``) is unknown to it; ``g_m`` uses the vehicle's attitude
(an arm controller normally knows where down is).
"""

from __future__ import annotations

import numpy as np

from uvmsd.model import ModelData, UvmsModel, configuration, evaluate
from uvmsd.model.kinematics import rotation_rpy

from .base import Controller
from .laws import tool_acceleration_ref
from .linalg import TaskInverse
from .settings import ControlSettings
from .types import ControlOutput, StateEstimate, ToolReference


class FixedBaseController(Controller):
    """Fixed-base computed torque ``tau_m = M22 u + C_m qdot + D_m qdot + g_m`` with
    ``u = J_m'# (a_ref - J_m'_dot qdot)`` (Eq. 62 in the vehicle frame at reset).

    ``M22`` and ``g_m = g2`` come from the tick's ``data`` (neither depends on ``nu``); the
    motion terms ``C_m qdot + D_m qdot`` and ``J_m'_dot qdot`` need the model at ``nu = 0``,
    which is evaluated into a private ``ModelData`` on each slow tick and held (one extra
    ``evaluate`` at the slow rate, never on a plain fast tick).
    """

    name = "fixed_base"

    def __init__(self, model: UvmsModel, settings: ControlSettings):
        super().__init__(model, settings)
        self._data0 = ModelData(model)
        self._qpin0 = np.zeros(model.nq)
        self._mu0 = np.zeros(model.nv)
        self._R0 = np.eye(3)
        self._x0 = np.zeros(3)
        self._h2_motion = np.zeros(model.n)
        self._jdot_qdot = np.zeros(6)
        self._J_B = np.zeros((6, model.n))
        self._inverse = TaskInverse(self.task_rows, model.n, settings.singular_threshold,
                                    settings.damping)

    def _reset(self, estimate: StateEstimate) -> None:
        eta = estimate.eta
        self._R0 = rotation_rpy(eta[3], eta[4], eta[5])
        self._x0 = np.array(eta[:3])  # a copy
        self._h2_motion[:] = 0.0
        self._jdot_qdot[:] = 0.0

    def _slow(self, estimate: StateEstimate, data: ModelData) -> None:
        """Hold the arm's motion terms at ``nu = 0``: ``C_m qdot + D_m qdot`` (N m) and
        ``J_m'_dot qdot`` (vehicle axes; with the vehicle still, body axes = NED rotated)."""
        configuration(estimate.eta, estimate.q, out=self._qpin0)
        self._mu0[6:] = estimate.qdot
        d0 = evaluate(self.model, self._data0, self._qpin0, self._mu0)
        np.subtract(d0.h2, d0.g[6:], out=self._h2_motion)
        Rt = d0.pin.oMi[1].rotation.T
        self._jdot_qdot[:3] = Rt @ d0.Jdot_mu_e[:3]
        self._jdot_qdot[3:] = Rt @ d0.Jdot_mu_e[3:]
        self._inverse.update(self._arm_jacobian(data)[: self.task_rows])

    def _arm_jacobian(self, data: ModelData) -> np.ndarray:
        """``J_m'`` of Eq. 2: the tool twist from ``qdot`` in vehicle axes (6 x n)."""
        Rt = data.pin.oMi[1].rotation.T
        J_B = self._J_B
        J_B[:3] = Rt @ data.J_e[:3, 6:]
        J_B[3:] = Rt @ data.J_e[3:, 6:]
        return J_B

    def _fast(
        self, estimate: StateEstimate, reference: ToolReference, data: ModelData
    ) -> ControlOutput:
        oMb = data.pin.oMi[1]
        Rt = oMb.rotation.T
        J_B = self._arm_jacobian(data)
        R0t, x0 = self._R0.T, self._x0
        a_ref = tool_acceleration_ref(
            R0t @ (reference.p - x0), R0t @ reference.R, R0t @ reference.v, R0t @ reference.w,
            R0t @ reference.a, R0t @ reference.alpha,
            Rt @ (data.p_e - oMb.translation), Rt @ data.R_e, J_B @ estimate.qdot,
            self.K_P, self.K_D, self.integral, self.dt,
        )
        k = self.task_rows
        J_task = J_B[:k]
        J_pinv = self._inverse.apply(J_task)
        u_null = self._posture(estimate)
        u_fast = J_pinv @ (a_ref[:k] - self._jdot_qdot[:k] - J_task @ u_null) + u_null
        b = self._h2_motion + data.g[6:]
        return self._finish(u_fast, estimate, data.M22, b)
