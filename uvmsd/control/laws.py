"""The control laws' Python faces: the compiled core's Eq. 48, Eq. 62 with its integral and the
end of every law (soft joint limits, friction feed-forward, torque clamp), for the controllers
whose orchestration is Python (``fixed_base``, the joint hold). The math is in
``cpp/laws.cpp``; the two-time-scale law is compiled whole (``cpp/control.cpp``).

Frames: ``eta`` NED position and Euler ZYX angles, ``nu`` body-fixed, tool quantities in NED
axes, joint quantities in rad. Real-time: no exceptions for finite inputs.
"""

from __future__ import annotations

import numpy as np

from uvmsd.model import UvmsModel, _core

from .settings import ControlSettings

TaskIntegral = _core.TaskIntegral  # K_I int e dt added to Eq. 62, bounded per row (anti-windup)
_NONE = np.zeros(0)


def limits(model: UvmsModel, settings: ControlSettings) -> _core.Limits:
    """The joint limits, the soft-limit shaping and the friction feed-forward of ``settings``
    (the ``control:`` section) for ``model``, as the compiled core takes them."""
    s, lim = settings, _core.Limits()
    lim.q_min, lim.q_max = model.q_min, model.q_max
    lim.qdot_max, lim.tau_max = model.qdot_max, model.tau_max
    lim.margin, lim.time = s.joint_position_margin, s.joint_limit_time
    lim.friction_viscous, lim.friction_coulomb = s.friction_viscous, s.friction_coulomb
    lim.friction_velocity, lim.friction_lookahead = s.friction_velocity, s.friction_lookahead
    return lim


def vehicle_wrench(
    eta: np.ndarray,
    eta_d: np.ndarray,
    nu: np.ndarray,
    K_v: np.ndarray,
    K_vd: np.ndarray,
    K_p: np.ndarray,
    M11: np.ndarray | None = None,
) -> np.ndarray:
    """Vehicle P controller ``tau_v = -J_v^-1(eta) K_v (eta - eta_d)`` (Eq. 48, angle errors
    wrapped) with the damping ``-J_v^-1 K_vd J_v nu``; with Eq. 66's ``K_p`` (not all zero) the
    gain is ``M11 J_v^-1 K_p`` (zero without ``M11``). Body wrench [N; N m] at the body origin."""
    out = np.zeros(6)
    _core.vehicle_wrench(eta, eta_d, nu, K_v, K_vd, K_p, _NONE if M11 is None else M11, out)
    return out


def tool_acceleration_ref(
    p_d: np.ndarray,
    R_d: np.ndarray,
    v_d: np.ndarray,
    w_d: np.ndarray,
    a_d: np.ndarray,
    alpha_d: np.ndarray,
    p: np.ndarray,
    R: np.ndarray,
    twist: np.ndarray,
    K_P: np.ndarray,
    K_D: np.ndarray,
    integral: TaskIntegral | None = None,
    dt: float = 0.0,
) -> np.ndarray:
    """Reference tool acceleration ``[p_ddot_ref; w_dot_ref]`` (Eq. 62, 6), m/s^2 and rad/s^2:
    ``a_d + K_D (v_d - v) + K_P (p_d - p)`` and, on SO(3), ``alpha_d + K_D (w_d - w) + K_P
    log(R_d R^T)``; ``twist = [v; w]``. With ``integral`` its bounded term is added (advanced
    by ``dt``, s)."""
    out = np.zeros(6)
    _core.tool_acceleration_ref(p_d, R_d, v_d, w_d, a_d, alpha_d, p, R, twist, K_P, K_D,
                                integral, dt, out)
    return out
