"""Is a tool target reachable? A damped least-squares inverse kinematics of the arm (Eq. 8's
arm columns ``J_e,m``) from the present posture, with the vehicle where it is now and every joint
kept inside its limits by ``margin``: a target inside the workspace radius is not always a pose
the arm can take.

Not real-time: a few hundred microseconds (Pinocchio forward kinematics and one frame Jacobian
per iteration); run it where a command enters, never on the control thread. One
:class:`Reach` per thread (it owns its Pinocchio data).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from uvmsd.model import UvmsModel, configuration

from .linalg import orientation_error

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Reach:
    """Damped least-squares IK on ``model`` (position within ``tol_m``, orientation within
    ``tol_rad``; damping ``lam``; steps limited to ``max_step`` rad per joint)."""

    def __init__(self, model: UvmsModel, tol_m: float = 2e-3, tol_rad: float = 0.01,
                 lam: float = 0.05, max_step: float = 0.2, iterations: int = 60):
        self.model = model
        self.data = model.rigid.createData()
        self.tol_m, self.tol_rad, self.lam = tol_m, tol_rad, lam
        self.max_step, self.iterations = max_step, iterations

    def tool_pose(self, eta: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tool pose ``(p, R)`` (NED) at the vehicle pose ``eta`` and joints ``q``."""
        m, d = self.model, self.data
        pin.framesForwardKinematics(m.rigid, d, configuration(eta, q))
        oMf = d.oMf[m.tool_frame]
        return oMf.translation.copy(), oMf.rotation.copy()

    def solve(self, eta: np.ndarray, q0: np.ndarray, p: np.ndarray, R: np.ndarray,
              margin: float) -> tuple[np.ndarray | None, str]:
        """Joint angles (rad) that put the tool at ``(p, R)`` (NED) with the vehicle at ``eta``,
        starting from ``q0``, each joint within ``[q_min + margin, q_max - margin]``; or
        ``(None, why)``."""
        m, d = self.model, self.data
        lo, hi = m.q_min + margin, m.q_max - margin
        q = np.clip(q0, lo, hi)  # a new array, float (the limits are)
        e = np.zeros(6)
        best, since = math.inf, 0
        for _ in range(self.iterations):
            qpin = configuration(eta, q)
            pin.framesForwardKinematics(m.rigid, d, qpin)
            oMf = d.oMf[m.tool_frame]
            e[:3] = p - oMf.translation
            e[3:] = orientation_error(R, oMf.rotation)
            if math.sqrt(e[:3] @ e[:3]) < self.tol_m and math.sqrt(e[3:] @ e[3:]) < self.tol_rad:
                return q, ""
            norm = math.sqrt(e @ e)
            best, since = (norm, 0) if norm < 0.99 * best else (best, since + 1)
            if since >= 5:  # stalled against a limit: no closer from here
                break
            J = pin.computeFrameJacobian(m.rigid, d, qpin, m.tool_frame, _LWA)[:, 6:]
            dq = J.T @ np.linalg.solve(J @ J.T + self.lam**2 * np.eye(6), e)
            q = np.clip(q + np.clip(dq, -self.max_step, self.max_step), lo, hi)
        return None, (f"not reachable within the joint limits (margin {margin:g} rad): "
                      f"{1e3 * math.sqrt(e[:3] @ e[:3]):.0f} mm / "
                      f"{math.sqrt(e[3:] @ e[3:]):.2f} rad short from the present posture")
