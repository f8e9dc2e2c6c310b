"""The control laws in numpy (Eqs. 48, 51, 57, 61-66, the soft joint limits, Eq. 58's inverse):
the independent reference the compiled controller (cpp/control.cpp, cpp/laws.cpp) is checked
against. These were the product's Python laws before the port; they stay here as the judge,
with ``tests/reference_model.py`` for the model. Not used by ``uvmsd``.
"""

from __future__ import annotations

import math

import numpy as np

from tests.reference_model import so3_log
from uvmsd.model import ModelData, UvmsModel
from uvmsd.model.kinematics import J_v, J_v_dot, J_v_inv
from uvmsd.model.spatial import motion_transform
from uvmsd.model.terms import CouplingMargin, coupling_margin

_TWO_PI = 2.0 * math.pi


def wrap_angle(a):
    """Angle(s) wrapped to ``[-pi, pi)`` (rad)."""
    return (np.asarray(a) + math.pi) % _TWO_PI - math.pi


def orientation_error(R_d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``log(R_d R^T)``: the rotation vector of the relative rotation (Eq. 62 on SO(3))."""
    return so3_log(R_d @ R.T)


def sr_pinv(A: np.ndarray, threshold: float, damping: float) -> tuple[np.ndarray, float]:
    """Singularity-robust (damped least-squares) inverse of ``A`` and its smallest singular value.

    ``A# = V diag(s / (s^2 + lambda^2)) U^T`` with the damping growing as the smallest singular
    value ``s_min`` falls below ``threshold``: ``lambda^2 = damping^2 (1 - (s_min/threshold)^2)``,
    else ``lambda = 0`` (then ``A#`` is the Moore-Penrose inverse, Eq. 58). Zero singular values
    with no damping are dropped. Real-time: one SVD, no exceptions for finite ``A``.
    """
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    s_min = float(s[-1])
    lam2 = 0.0
    if s_min < threshold:
        ratio = s_min / threshold
        lam2 = damping * damping * (1.0 - ratio * ratio)
    denom = s * s + lam2
    gain = np.divide(s, denom, out=np.zeros_like(s), where=denom > 1e-300)
    return (Vt.T * gain) @ U.T, s_min





def vehicle_error(eta: np.ndarray, eta_d: np.ndarray) -> np.ndarray:
    """``eta - eta_d`` (m, rad) with the three angle differences wrapped to ``[-pi, pi)``."""
    e = eta - eta_d
    e[3:] = wrap_angle(e[3:])
    return e


def vehicle_wrench(
    eta: np.ndarray,
    eta_d: np.ndarray,
    K_v: np.ndarray,
    nu: np.ndarray | None = None,
    K_vd: np.ndarray | None = None,
) -> np.ndarray:
    """Vehicle P controller ``tau_v = -J_v^-1(eta) K_v (eta - eta_d)`` (Eq. 48).

    ``tau_v`` is the body wrench [N; N m] at the body origin, body axes; ``K_v`` (6) in N/m and
    N m/rad acts on the NED position error and the wrapped Euler angle error. With ``K_vd``
    (N s/m, N m s/rad) and ``nu``, the damping ``-J_v^-1 K_vd J_v nu`` (``eta_dot`` of Eq. 1) is
    added: an extension for station keeping, where thruster lag and MAVLink-rate sensing make
    the pure P law oscillate.
    """
    e = K_v * vehicle_error(eta, eta_d)
    if K_vd is not None and nu is not None:
        e = e + K_vd * (J_v(eta) @ nu)
    return -J_v_inv(eta) @ e


def vehicle_wrench_eq66(
    eta: np.ndarray, eta_d: np.ndarray, K_p: np.ndarray, M11: np.ndarray
) -> np.ndarray:
    """Eq. 48 with Eq. 66's gain relation ``J_v^-1 K_v = M11(q) J_v^-1 K_p``: ``tau_v =
    -M11 J_v^-1 K_p (eta - eta_d)`` (body wrench, N and N m; ``K_p`` in 1/s^2 per ``eta`` row),
    so that with ``u_slow`` the vehicle obeys ``e_ddot + K_d e_dot + K_p e = -J_v M11^-1 M12
    u_fast`` (Eq. 66)."""
    return -M11 @ (J_v_inv(eta) @ (K_p * vehicle_error(eta, eta_d)))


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
    """Reference tool acceleration ``[p_ddot_ref; w_dot_ref]`` (Eq. 62, 6), m/s^2 and rad/s^2.

    ``p_ddot_ref = a_d + K_D (v_d - v) + K_P (p_d - p)`` and, on SO(3),
    ``w_dot_ref = alpha_d + K_D (w_d - w) + K_P log(R_d R^T)``; ``twist = [v; w]`` is the tool's
    current velocity. All vectors in one frame (NED for the paper's law); ``K_P``, ``K_D`` (6)
    per row. With ``integral`` the bounded integral term of :class:`TaskIntegral` is added
    (advanced by ``dt``, s).
    """
    e = np.empty(6)
    e[:3] = p_d - p
    e[3:] = orientation_error(R_d, R)
    ff = np.concatenate((a_d, alpha_d))
    twist_d = np.concatenate((v_d, w_d))
    a_ref = ff + K_D * (twist_d - twist) + K_P * e
    if integral is not None:
        a_ref += integral.update(e, dt)
    return a_ref


class TaskIntegral:
    """Integral action ``K_I int e dt`` added to Eq. 62 (an extension of the paper's law).

    Computed torque cancels the model, not what the model lacks: joint friction of 0.2 N m on a
    wrist link of ~0.005 kg m^2 is ~40 rad/s^2 of unmodelled acceleration, which a pure PD
    (K_P = 100 1/s^2) leaves as a steady tool error of centimetres. The integral removes it; its
    output is bounded by ``limit`` (m/s^2, rad/s^2) per row (anti-windup). Real-time.
    """

    def __init__(self, K_I: np.ndarray, limit: float):
        self.K_I = np.asarray(K_I, float)
        self.limit = float(limit)
        self.e_int = np.zeros(6)
        self._active = self.K_I > 0.0

    def reset(self) -> None:
        """Forget the accumulated error."""
        self.e_int[:] = 0.0

    def update(self, e: np.ndarray, dt: float) -> np.ndarray:
        """Accumulate ``e`` over ``dt`` (s) and return ``K_I e_int`` within the limit."""
        self.e_int += e * dt
        out = self.K_I * self.e_int
        np.minimum(out, self.limit, out=out)  # np.clip costs 4x more at this size
        np.maximum(out, -self.limit, out=out)
        np.divide(out, self.K_I, out=self.e_int, where=self._active)  # clamp state with output
        return out


def generalized_jacobian(data: ModelData) -> np.ndarray:
    """Free-floating tool Jacobian ``J* = J_e,m - J_e,v M11^-1 M12`` (6 x n).

    With ``nu_dot`` from Eq. 51, the tool acceleration is ``J* q_ddot + b`` (see
    :func:`free_floating_bias`): Eq. 61 with the vehicle's reaction to the arm predicted.
    """
    J = data.J_e
    return J[:, 6:] - J[:, :6] @ data.M11_inv_M12


def free_floating_bias(data: ModelData, M11_inv_tau_v: np.ndarray | None) -> np.ndarray:
    """Tool acceleration at ``q_ddot = 0`` under Eq. 51 (6, NED, m/s^2 and rad/s^2):
    ``b = J_e_dot mu - J_e,v M11^-1 (h1 - tau_v)``; ``M11_inv_tau_v = M11^-1 tau_v`` or ``None``
    for a passive vehicle."""
    r = data.M11_inv_h1 if M11_inv_tau_v is None else data.M11_inv_h1 - M11_inv_tau_v
    return data.Jdot_mu_e - data.J_e[:, :6] @ r


def nu_dot_eq51(
    data: ModelData, q_ddot: np.ndarray, M11_inv_tau_v: np.ndarray | None
) -> np.ndarray:
    """Vehicle acceleration ``nu_dot = -M11^-1 (M12 q_ddot + h1 - tau_v)`` (Eq. 51), body axes."""
    nu_dot = -(data.M11_inv_M12 @ q_ddot) - data.M11_inv_h1
    if M11_inv_tau_v is not None:
        nu_dot += M11_inv_tau_v
    return nu_dot


def vehicle_damping_reference(eta: np.ndarray, nu: np.ndarray, K_d: np.ndarray) -> np.ndarray:
    """Body acceleration that damps the vehicle: ``nu_dot_ref = J_v^-1 (eta_ddot_ref -
    J_v_dot nu)`` with ``eta_ddot_ref = -K_d eta_dot`` (Eqs. 64-65; body axes, m/s^2, rad/s^2).

    The paper prints ``(eta_ddot)_ref = K_d eta_dot`` and ``u = +M12# {M11 J_v^-1 (eta_ddot_ref
    + J_v_dot nu) - h1}``; with Eq. 55's ``-M12 u`` on the right that gives ``eta_ddot =
    -K_d eta_dot``: the printed law damps. Here the minus sign sits in ``eta_ddot_ref`` (and
    ``-J_v_dot nu``, ``u = -M12# (M11 nu_dot_ref + h1)``): the same law with three signs
    flipped that cancel (``tests/test_control_paper.py`` checks both).
    """
    eta_dot = J_v(eta) @ nu
    return J_v_inv(eta) @ (-K_d * eta_dot - J_v_dot(eta, nu) @ nu)


def vehicle_drag(model: UvmsModel, data: ModelData, nu: np.ndarray) -> np.ndarray:
    """The vehicle hull's own hydrodynamic damping ``D_v(nu) nu`` (Eq. 38; body wrench at the
    body origin, N and N m): ``(D_lin + D_quad |v|) v`` at the centre of buoyancy, ``v`` the
    twist there relative to the water. Zero when the vehicle has no damping."""
    out = np.zeros(6)
    for k, frame in enumerate(model.hydro_frames):
        if frame < 0:
            X = motion_transform(np.eye(3), model.plant.vehicle.center_of_buoyancy)
            v = X @ (nu - data.mu_c[:6])  # mu_c: zero without a current
            d_lin = np.reshape(model.hydro_linear_damping, (-1, 6))[k]
            d_quad = np.reshape(model.hydro_quadratic_damping, (-1, 6))[k]
            d = d_lin + d_quad * np.abs(v)
            out = X.T @ (d * v)
    return out


def h1_to_cancel(
    model: UvmsModel, data: ModelData, nu: np.ndarray, static: bool, drag: bool
) -> np.ndarray:
    """The part of ``h1`` that ``u_slow`` cancels (Eq. 64 cancels all of it), body wrench.

    ``static=False`` leaves out ``g1``: the arm's weight/buoyancy wrench on the vehicle is
    constant, and answering it would need a constant arm acceleration. ``drag=False`` leaves
    out the hull's own damping ``D_v(nu) nu``: it already damps the vehicle, and cancelling it
    replaces (for ODIN's rotation, 130 N m s/rad / 9.6 kg m^2 = 13.5 1/s) a strong natural
    damping by the much weaker ``K_d`` while spending the arm's small authority on it.
    """
    part = data.h1.copy()
    if not static:
        part -= data.g[:6]
    if not drag:
        part -= vehicle_drag(model, data, nu)
    return part


def slow_authority(
    data: ModelData, dofs: tuple[int, ...], length: float, N: np.ndarray | None = None
) -> np.ndarray:
    """The matrix ``A = S (M11^-1 M12)[dofs] N`` through which ``u_slow`` reaches the vehicle
    (Eq. 57's matrix, made exact): by Eqs. 55-56 ``nu_dot = -M11^-1 (M12 u + h1 - tau_v)``, so
    ``-A`` maps ``u_slow`` (rad/s^2) to the vehicle acceleration on the damped DOF.

    ``N`` (n x n) is the task null-space projector that ``u_slow`` passes through when the tool
    task leaves joint freedom (3-D task or n > 6), ``None`` when it is added directly. ``S``
    makes the rows one unit: linear rows in m/s^2, angular rows times ``length`` (m, the lever
    from the body origin to the tool) so that they too are an acceleration at the tool, m/s^2.
    ``A`` is then in (m/s^2)/(rad/s^2) = m/rad throughout.
    """
    A = data.M11_inv_M12[list(dofs)]
    if N is not None:
        A = A @ N
    scale = np.array([1.0 if i < 3 else length for i in dofs])
    return scale[:, None] * A


def slow_input(
    data: ModelData,
    A: np.ndarray,
    nu_dot_ref: np.ndarray,
    h1_part: np.ndarray,
    dofs: tuple[int, ...],
    length: float,
    threshold: float,
) -> np.ndarray:
    """Active-damping input ``u_slow`` (Eq. 64 solved as accelerations, rad/s^2), before its
    norm limit.

    From Eq. 55, ``nu_dot = -M11^-1 (M12 u + h1 - tau_v)``; asking ``nu_dot = nu_dot_ref`` on
    the rows ``dofs`` (``h1_part`` the part of ``h1`` to cancel, :func:`h1_to_cancel`) gives
    ``A u_slow = -S (nu_dot_ref + M11^-1 h1_part)[dofs]`` with ``A`` of :func:`slow_authority`,
    solved with Eq. 58's inverse damped on ``A``'s own scale (``threshold`` and the largest
    damping both in m/rad). For all six DOF this is the paper's Eq. 64, ``M12# (M11
    nu_dot_ref + h1)``; on a subset the force rows ``(M11 nu_dot)[dofs]`` are not the
    accelerations ``nu_dot[dofs]`` (``M11`` couples surge and pitch through the CG offset and
    the arm). ``tau_v`` stays uncancelled, as in Eq. 66, where the vehicle P controller is
    the spring of the closed vehicle loop.
    """
    rows = list(dofs)
    b = nu_dot_ref + np.linalg.solve(data.M11, h1_part)
    scale = np.array([1.0 if i < 3 else length for i in dofs])
    A_pinv, _ = sr_pinv(A, threshold, threshold)
    return -(A_pinv @ (scale * b[rows]))


class AuthorityGate:
    """``u_slow`` on or off by its authority (Eq. 57's margin), with hysteresis.

    On when the margin (smallest singular value of :func:`slow_authority`, m/rad) reaches
    ``on``; off again when it falls below ``off`` (``off <= on``). ``events`` counts the
    switches since :meth:`reset`; :meth:`update` returns True on a switch. Real-time.
    """

    def __init__(self, on: float, off: float):
        self.on = float(on)
        self.off = float(off)
        self.active = False
        self.events = 0

    def reset(self) -> None:
        """Off, no switches."""
        self.active = False
        self.events = 0

    def update(self, margin: float) -> bool:
        """Advance with the slow tick's ``margin``; True when the state changed."""
        active = margin >= self.off if self.active else margin >= self.on
        changed = active != self.active
        if changed:
            self.active = active
            self.events += 1
        return changed


def controllability(A: np.ndarray, min_sigma: float) -> tuple[CouplingMargin, bool]:
    """Strong inertial coupling (Eq. 57) on the matrix ``A`` of :func:`slow_authority`: full row
    rank and ``sigma_min >= min_sigma`` (m/rad: vehicle acceleration at the tool per joint
    acceleration)."""
    margin = coupling_margin(A, tuple(range(A.shape[0])))
    return margin, margin.holds and margin.sigma_min >= min_sigma


def posture_acceleration(
    q: np.ndarray, qdot: np.ndarray, q_0: np.ndarray, K: float, D: float
) -> np.ndarray:
    """Joint posture task ``-K (q - q_0) - D qdot`` (rad/s^2), used in the task's null space."""
    return -K * (q - q_0) - D * qdot


def joint_acceleration_bounds(
    q: np.ndarray,
    qdot: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    qdot_max: np.ndarray,
    margin: float,
    time_constant: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Soft joint limits as bounds ``lo <= q_ddot <= hi`` (rad/s^2).

    The allowed velocity band is ``[-qdot_max, qdot_max]``, narrowed within ``margin`` (rad)
    of a position limit to ``qdot_max * distance / margin`` towards it (zero at the limit,
    pushing back beyond it); ``q_ddot`` may move ``qdot`` into the band within
    ``time_constant`` (s): ``hi = (qdot_hi - qdot) / time_constant``, likewise ``lo``.
    """
    k = qdot_max / max(margin, 1e-9)
    v_hi = np.maximum(np.minimum(qdot_max, k * (q_max - q)), -qdot_max)
    v_lo = np.minimum(np.maximum(-qdot_max, k * (q_min - q)), v_hi)
    inv_t = 1.0 / time_constant
    return (v_lo - qdot) * inv_t, (v_hi - qdot) * inv_t
