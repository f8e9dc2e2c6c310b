"""Joint-space hold and joint moves: PD on the joints through the partially linearized arm.

``u = qddot_d + K_q (q_d - q) + D_q (qdot_d - qdot)`` (rad/s^2), shaped by the soft joint
position and velocity limits, then the torque of Eqs. 52-53 with the vehicle passive
(``tau_v = 0``), clamped (the compiled ``Finish`` of ``cpp/laws.cpp`` does both):
``tau_m = M* u + h* + friction``, ``M* = M22 - M21 M11^-1 M12``, ``h* = h2 - M21 M11^-1 h1``.
``h*`` holds the links' gravity and buoyancy (``g`` of Eq. 25) and the vehicle's motion fed
forward (the arm's reaction through ``M11^-1``), so the PD only has to correct what the model
misses. Used where a tool hold is unsafe (near a joint limit or a singularity, after a fault
reset or an aborted move) and to move the arm to a posture. Real-time: never raises; a
non-finite torque gives zero torque with ``fault`` set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uvmsd.model import ModelData, UvmsModel, _core

from .laws import limits
from .settings import ControlSettings
from .types import StateEstimate


@dataclass
class JointOutput:
    """Joint torques ``tau_m`` (N m, within ``tau_max``), the commanded ``q_ddot`` (rad/s^2)
    the model predicts for them, and flags."""

    tau_m: np.ndarray
    u: np.ndarray
    saturated: bool = False
    fault: bool = False


class JointHoldLaw:
    """The joint PD of the module doc for ``model`` with gains ``stiffness`` ``K_q`` (1/s^2)
    and ``damping`` ``D_q`` (1/s); the soft limits and the friction feed-forward are those of
    ``settings`` (the ``control:`` section)."""

    def __init__(self, model: UvmsModel, settings: ControlSettings, stiffness: float,
                 damping: float):
        self.model, self.settings = model, settings
        self.K_q, self.D_q = float(stiffness), float(damping)
        self.saturation_count = 0
        self._limits = limits(model, settings)
        self._finisher = _core.Finish(model.n)

    def update(self, est: StateEstimate, data: ModelData, q_d: np.ndarray, qdot_d: np.ndarray,
               qddot_d: np.ndarray) -> JointOutput:
        """Torques tracking ``(q_d, qdot_d, qddot_d)`` (rad, rad/s, rad/s^2) at the estimate
        ``est`` with ``data`` evaluated there (real-time)."""
        m = self.model
        q, qdot = est.q, est.qdot
        u = qddot_d + self.K_q * (q_d - q) + self.D_q * (qdot_d - qdot)
        # a joint found beyond its limit (the sim has no stops; a limp arm spins) is taken
        # as at the limit: it may not go further out, and the reference brings it back
        # (the soft limits would otherwise demand the full joint speed back at once)
        q_in = np.minimum(np.maximum(q, m.q_min), m.q_max)
        f = self._finisher
        if not f(self._limits, u, q_in, qdot, data.M_star, data.h_star):
            return JointOutput(np.zeros(m.n), np.zeros(m.n), fault=True)
        if f.torque_saturated:
            self.saturation_count += 1
        return JointOutput(f.tau_m.copy(), f.u.copy(), f.torque_saturated)


def arm_clear(model: UvmsModel, data: ModelData, q: np.ndarray, margin: float,
              min_sigma: float) -> str:
    """Why a tool-space hold is unsafe at ``q`` (rad), or ``""`` when the arm is clear: a joint
    within ``margin`` (rad) of a limit, or the smallest singular value of the tool Jacobian's
    arm columns ``J_e,m`` (Eq. 8, ``data`` evaluated at ``q``) below ``min_sigma`` (every slow
    tick: one compiled 6 x 6 eigenvalue problem, ~4 us; numpy's SVD took 20-130 us)."""
    near = (q - model.q_min < margin) | (model.q_max - q < margin)
    if near.any():
        return f"joints {np.flatnonzero(near).tolist()} within {margin:g} rad of their limits"
    sigma = _core.sigma_min(data.J_e[:, 6:])
    if not sigma >= min_sigma:
        return f"near a singularity (sigma_min {sigma:.3g} < {min_sigma:g})"
    return ""
