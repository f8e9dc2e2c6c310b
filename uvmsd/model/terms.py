"""The paper's named model terms (Eqs. 2-10, 15, 20, 36-45, 53, 57), built on :func:`evaluate`.

These are the terms a user or a test asks for by name; the controller's hot path reads the
arrays of :class:`~uvmsd.model.dynamics.ModelData` directly. Every function here expects
``data`` to hold the results of ``evaluate(model, data, qpin, mu)`` for the same state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from . import _core
from .build import UvmsModel
from .dynamics import ModelData, hydro_jacobian_time_variation, hydrodynamic_wrenches
from .kinematics import J_v
from .spatial import crf, crf_bar, crm, motion_transform, skew, spatial_inertia


def damped_pinv(A: np.ndarray, damping: float = 1e-3) -> np.ndarray:
    """Singularity-robust pseudo-inverse ``A^T (A A^T + lambda^2 I)^-1`` (Eqs. 10, 58), the
    compiled core's damped inverse with a fixed ``lambda = damping`` (a new array).

    With ``damping = 0`` this is the Moore-Penrose inverse of a full-row-rank ``A`` (Eq. 58).
    """
    rows, cols = A.shape
    inverse = _core.DampedInverse(rows, cols, 1.0, 0.0)
    inverse.fix(damping**2)
    out = np.empty((cols, rows))
    inverse.apply(A, out)  # nanobind converts the dtype and order where needed
    return out


def tool_offset(data: ModelData) -> np.ndarray:
    """``p_1``: the tool point relative to the body origin, in body axes, m (Eq. 2)."""
    return data.R_B.T @ (data.p_e - data.p_B)


def J_1(p_1: np.ndarray) -> np.ndarray:
    """Eq. 6 with body angular velocity: ``[[I, -S(p_1)], [0, I]]`` maps ``nu`` to the tool
    twist induced by the vehicle, in body axes."""
    J = np.eye(6)
    J[:3, 3:] = -skew(p_1)
    return J


def J_m_prime(data: ModelData) -> np.ndarray:
    """``J_m' = [B_R_0 J_m1; B_R_0 J_m2]`` (Eq. 2): tool twist relative to the vehicle due to
    ``qdot``, in body axes (6 x n)."""
    Rt = data.R_B.T
    out = np.empty((6, data.J_e.shape[1] - 6))
    out[:3] = Rt @ data.J_e[:3, 6:]
    out[3:] = Rt @ data.J_e[3:, 6:]
    return out


def J_e_composed(data: ModelData) -> np.ndarray:
    """Eq. 8 with angular velocity: ``J_e = blockdiag(R, R) [J_1 | J_m']`` (6 x (6+n))."""
    R = data.R_B
    J = np.hstack([J_1(tool_offset(data)), J_m_prime(data)])
    J[:3] = R @ J[:3]
    J[3:] = R @ J[3:]
    return J


def J_uvms(eta: np.ndarray, data: ModelData) -> np.ndarray:
    """``J(eta, q)`` of Eq. 9: ``[eta_dot; [v_e; w_e]] = J mu`` (12 x (6+n))."""
    nv = data.J_e.shape[1]
    J = np.zeros((12, nv))
    J[:6, :6] = J_v(eta)
    J[6:] = data.J_e
    return J


def J_pinv(eta: np.ndarray, data: ModelData, damping: float = 1e-3) -> np.ndarray:
    """``J#(eta, q)`` of Eq. 10 with a damped ``J_m'#`` ((6+n) x 12).

    ``[[I, 0], [-J_m'# J_1, J_m'#]] blockdiag(J_v^-1, blockdiag(R^T, R^T))``: the vehicle part
    inverts Eq. 1, the arm part removes the vehicle-induced tool twist and inverts ``J_m'``.
    """
    n = data.J_e.shape[1] - 6
    R = data.R_B
    Jm_pinv = damped_pinv(J_m_prime(data), damping)
    left = np.zeros((6 + n, 12))
    left[:6, :6] = np.eye(6)
    left[6:, :6] = -Jm_pinv @ J_1(tool_offset(data))
    left[6:, 6:] = Jm_pinv
    right = np.zeros((12, 12))
    right[:6, :6] = np.linalg.inv(J_v(eta))
    right[6:9, 6:9] = R.T
    right[9:, 9:] = R.T
    return left @ right


def M_v(model: UvmsModel) -> np.ndarray:
    """Vehicle inertia ``M_v`` (Eq. 36): rigid body at the body origin plus its added mass."""
    v = model.plant.vehicle
    X = motion_transform(np.eye(3), v.center_of_buoyancy)
    return spatial_inertia(v.mass, v.center_of_gravity, v.inertia) + X.T @ v.added_mass @ X


@dataclass(frozen=True)
class MassBlocks:
    """The partition of Eq. 36: ``M = [[M_v + M_s, M12], [M12^T, M_m]]``."""

    M_v: np.ndarray
    M_s: np.ndarray
    M12: np.ndarray
    M_m: np.ndarray


def mass_blocks(model: UvmsModel, data: ModelData) -> MassBlocks:
    """``M_v``, ``M_s(q)`` (the arm's share of the vehicle block), ``M12(q)``, ``M_m(q)``."""
    Mv = M_v(model)
    return MassBlocks(Mv, data.M11 - Mv, data.M12.copy(), data.M22.copy())


def _hydro_velocities(data: ModelData, mu: np.ndarray) -> np.ndarray:
    return (data.J_hydro @ mu).reshape(-1, 6)


def coriolis_matrix(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray):
    """``C(q, mu)`` with ``M_dot = C + C^T`` (Theorem 1, Eqs. 20-21), rigid plus added mass.

    Per body (docs/conventions.md): ``J^T (M_A J_dot + 1/2 (crf(v) M_A + M_A crm(v)
    + crf_bar(M_A v))) J``; the ``crf_bar`` term is the paper's ``A'`` (Eq. 15). Velocities are
    absolute: with a current, ``h`` also holds the relative-flow terms (see dynamics module).
    """
    C = pin.computeCoriolisMatrix(model.rigid, data.pin, qpin, mu).copy()
    V = _hydro_velocities(data, mu)
    J = data.J_hydro
    Jd = hydro_jacobian_time_variation(model, data, qpin, mu)
    for k, M_A in enumerate(model.hydro_added_mass):
        rows = slice(6 * k, 6 * k + 6)
        v = V[k]
        inner = M_A @ Jd[rows] + 0.5 * (crf(v) @ M_A + M_A @ crm(v) + crf_bar(M_A @ v)) @ J[rows]
        C += J[rows].T @ inner
    return C


def damping_matrix(model: UvmsModel, data: ModelData, mu: np.ndarray) -> np.ndarray:
    """``D(q, mu) = sum_i J_i^T diag(D_lin + D_quad o |v_r,i|) J_i`` (Eq. 38); positive
    semi-definite, so damping only dissipates. ``D mu`` is the damping force without current."""
    V = _hydro_velocities(data, mu - data.mu_c)  # mu_c: zero without a current
    d = model.hydro_linear_damping + model.hydro_quadratic_damping * np.abs(V.ravel())
    return data.J_hydro.T @ (d[:, None] * data.J_hydro)


def sigma_m(
    model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray, mu_dot: np.ndarray
) -> np.ndarray:
    """Interaction wrench ``sigma_m = [sigma_f; sigma_n]`` of Eqs. 41-42, body axes at the
    body origin: the wrench the vehicle must apply to the arm to move it as ``mu_dot`` says
    (the base force of a fixed-base Newton-Euler pass of the arm driven by the vehicle motion),
    weight, buoyancy and the arm's water forces included. ``data`` must hold the evaluation
    at ``qpin``, ``mu`` (its water velocities and CB Jacobians: NaN when there is none);
    ValueError when it was evaluated at another configuration."""
    if not np.array_equal(data.core.q, qpin):
        raise ValueError("sigma_m: data holds the evaluation at another configuration than qpin")
    rigid = model.rigid
    work = rigid.createData()
    pin.rnea(rigid, work, qpin, mu, mu_dot)
    first = 2  # joint 1 of the arm; joint 1 of the tree is the free-flyer
    sigma = work.liMi[first].act(work.f[first]).vector
    buoy = model.buoyancy.createData()
    zero = np.zeros(model.nv)
    pin.rnea(model.buoyancy, buoy, qpin, zero, zero)
    sigma = sigma + buoy.liMi[first].act(buoy.f[first]).vector
    wrenches = hydrodynamic_wrenches(data)
    accel = (data.J_hydro @ mu_dot).reshape(-1, 6)
    wrenches = wrenches + (model.hydro_added_mass @ accel[..., None])[..., 0]
    for k, frame in enumerate(model.hydro_frames):
        if frame >= 0:
            sigma = sigma + data.J_hydro[6 * k : 6 * k + 6, :6].T @ wrenches[k]
    return sigma


def Lambda(M: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Operational-space inertia ``Lambda = (J M^-1 J^T)^-1`` (Eq. 45)."""
    return np.linalg.inv(J @ np.linalg.solve(M, J.T))


def h_star(data: ModelData, tau_v: np.ndarray) -> np.ndarray:
    """``h*`` of Eq. 53 with the vehicle controller ``tau_v = -J_v^-1 K_v eta`` (Eq. 48):
    ``h2 - M12^T M11^-1 (h1 - tau_v)``."""
    return data.h_star + data.M11_inv_M12.T @ tau_v


@dataclass(frozen=True)
class CouplingMargin:
    """Strong inertial coupling (Eq. 57) on the damped vehicle DOF: ``rank(M12[dofs]) == l``."""

    rank: int
    required: int
    sigma_min: float
    sigma_max: float

    @property
    def holds(self) -> bool:
        """True when M12 restricted to the chosen DOF has full row rank."""
        return self.rank == self.required


def coupling_margin(
    M12: np.ndarray, dofs: tuple[int, ...] = (0, 1, 2, 3, 4, 5), rtol: float = 1e-6
) -> CouplingMargin:
    """Rank and singular values of ``M12`` restricted to vehicle DOF ``dofs`` (Eq. 57; at
    least one DOF: ``damp_dofs`` admits no empty set)."""
    s = np.linalg.svd(M12[list(dofs)], compute_uv=False)
    smax = float(s[0])
    rank = int(np.sum(s > rtol * max(smax, 1e-300)))
    smin = float(s[len(dofs) - 1]) if len(s) >= len(dofs) else 0.0
    return CouplingMargin(rank, len(dofs), smin, smax)
