"""The whole-system dynamics ``M(q) mu_dot + h(eta, q, mu) = tau`` (Eqs. 25, 46-47), evaluated
in one call into preallocated working memory (the controller's hot path).

Per body i with a 6x6 added mass ``M_A`` and damping at its centre of buoyancy (CB), ``J_i`` the
local body Jacobian of the CB frame (``v_i = J_i mu``, body axes) and ``v_r`` the twist relative
to the water (DESIGN.md section 2):

    M  = M_RB(q) + sum_i J_i^T M_A,i J_i
    h  = C_RB mu + g_RB + g_buoyancy
         + sum_i J_i^T (M_A,i a_r,i + crf(v_r,i) M_A,i v_r,i + (D_lin + D_quad o |v_r,i|) o v_r,i)

with ``a_r,i = J_dot_i mu + crm(v_r,i) u_i`` the acceleration relative to the water at
``mu_dot = 0`` and ``u_i = [R_i^T v_c; 0]`` the twist of the uniform current seen by body i.
A uniform current is a translation of the whole fluid, so ``v_r,i = J_i (mu - mu_c)`` with
``mu_c = [R_B^T v_c; 0; 0]``: one Jacobian stack serves both. With no current ``h = C mu + D mu +
g`` exactly (Theorem 1's ``C``, see :mod:`uvmsd.model.terms`).
"""

from __future__ import annotations

import eigenpy
import numpy as np
import pinocchio as pin

from .build import UvmsModel
from .kinematics import quaternion_rpy, rpy_from_quaternion
from .spatial import crf_rows, crm_rows

_LOCAL = pin.ReferenceFrame.LOCAL
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def configuration(eta: np.ndarray, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Pinocchio configuration ``[x y z qx qy qz qw q]`` from ``eta`` (NED, Euler ZYX) and ``q``."""
    n = len(q)
    qpin = np.empty(7 + n) if out is None else out
    qpin[:3] = eta[:3]
    qpin[3:7] = quaternion_rpy(eta[3], eta[4], eta[5])
    qpin[7:] = q
    return qpin


def eta_of(qpin: np.ndarray) -> np.ndarray:
    """``eta = [x, y, z, roll, pitch, yaw]`` of a Pinocchio configuration."""
    return np.concatenate([qpin[:3], rpy_from_quaternion(*qpin[3:7])])


class ModelData:
    """Working memory of one thread for :func:`evaluate`; its arrays are the results.

    After ``evaluate``: ``M`` ((6+n)^2, symmetric), ``h``, ``g`` (6+n), the partition views
    ``M11``, ``M12``, ``M22``, ``h1``, ``h2`` (Eq. 46), the tool quantities ``J_e`` (6 x (6+n),
    ``mu`` -> [inertial linear velocity of the tool point; inertial angular velocity]),
    ``Jdot_mu_e`` (``J_e_dot mu``, the tool's classical acceleration at ``mu_dot = 0``, Eq. 60),
    ``p_e`` (NED, m) and ``R_e`` (NED <- tool), and the partially linearized arm
    ``M_star``, ``h_star`` (Eq. 53, passive vehicle) with ``M11_inv_M12``, ``M11_inv_h1``.
    """

    def __init__(self, model: UvmsModel):
        nv, n, N = model.nv, model.n, len(model.hydro_frames)
        self.pin = model.rigid.createData()
        self.pin_buoyancy = model.buoyancy.createData()
        # [M | h] in one array so that Eq. 53 is one solve and one matmul on views of it
        self._Mh = np.zeros((nv, nv + 1))
        self.M, self.h = self._Mh[:, :nv], self._Mh[:, nv]
        self.g = np.zeros(nv)
        self.M11, self.M12, self.M22 = self.M[:6, :6], self.M[:6, 6:], self.M[6:, 6:]
        self.h1, self.h2 = self.h[:6], self.h[6:]
        self.J_e = np.zeros((6, nv))
        self.Jdot_mu_e = np.zeros(6)
        self.p_e = np.zeros(3)
        self.R_e = np.eye(3)
        self._M11_inv = np.zeros((6, n + 1))  # M11^-1 [M12 | h1]
        self.M11_inv_M12, self.M11_inv_h1 = self._M11_inv[:, :n], self._M11_inv[:, n]
        self._star = np.zeros((n, n + 1))  # [M* | h*]
        self.M_star, self.h_star = self._star[:, :n], self._star[:, n]
        self.J_hydro = np.zeros((6 * N, nv))
        self.Jdot_hydro = np.zeros((6 * N, nv))
        self.mu_c = np.zeros(nv)
        for k, frame in enumerate(model.hydro_frames):
            if frame < 0:
                self.J_hydro[6 * k : 6 * k + 6] = model.vehicle_cb_jacobian
        # Pinocchio fills only the upper triangle of M: flat indices to mirror it
        lower = np.tril_indices(nv, -1)
        self._lower = np.ravel_multi_index(lower, (nv, nv + 1))
        self._upper = np.ravel_multi_index((lower[1], lower[0]), (nv, nv + 1))


def evaluate(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray) -> ModelData:
    """Evaluate ``M``, ``h``, ``g``, the partition, the tool kinematics and ``M*``, ``h*``.

    Real-time: allocates only numpy temporaries. ``qpin`` is the Pinocchio configuration (see
    :func:`configuration`), ``mu = [nu; qdot]`` (body-fixed, rad/s). Eqs. 25, 36, 46-47, 53.
    """
    dynamics(model, data, qpin, mu)
    rigid, pd, tool = model.rigid, data.pin, model.tool_frame
    data.J_e[:] = pin.getFrameJacobian(rigid, pd, tool, _LWA)
    data.Jdot_mu_e[:] = pin.getFrameJacobianTimeVariation(rigid, pd, tool, _LWA) @ mu
    oMe = pin.updateFramePlacement(rigid, pd, tool)
    data.p_e[:] = oMe.translation
    data.R_e[:] = oMe.rotation
    _partition(data)
    return data


def dynamics(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray) -> ModelData:
    """Only ``M``, ``h`` and ``g`` of Eq. 25 (what a simulator needs); see :func:`evaluate`.

    Leaves the Jacobians of every body in ``data.pin`` for the tool terms. Real-time.
    """
    rigid, pd = model.rigid, data.pin
    pin.computeAllTerms(rigid, pd, qpin, mu)
    pin.computeJointJacobiansTimeVariation(rigid, pd, qpin, mu)
    J, Jd = data.J_hydro, data.Jdot_hydro
    for k, frame in enumerate(model.hydro_frames):
        if frame >= 0:
            J[6 * k : 6 * k + 6] = pin.getFrameJacobian(rigid, pd, frame, _LOCAL)
            Jd[6 * k : 6 * k + 6] = pin.getFrameJacobianTimeVariation(rigid, pd, frame, _LOCAL)

    M = data.M
    np.add(pd.M, J.T @ (model.hydro_added_mass_blockdiag @ J), out=M)
    flat = data._Mh.reshape(-1)
    flat[data._lower] = flat[data._upper]  # mirror last: exactly symmetric

    g_buoyancy = pin.computeGeneralizedGravity(model.buoyancy, data.pin_buoyancy, qpin)
    np.add(pd.g, g_buoyancy, out=data.g)
    np.add(pd.nle, g_buoyancy, out=data.h)
    data.h += J.T @ hydrodynamic_wrenches(model, data, qpin, mu).ravel()
    return data


def hydrodynamic_wrenches(
    model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray
) -> np.ndarray:
    """Per-body hydrodynamic reaction wrenches ``(N, 6)`` at the CBs (body axes) at
    ``mu_dot = 0``: added-mass Kirchhoff terms with the current, and damping (see module doc).

    Needs the Jacobian stacks of the last :func:`evaluate` for ``qpin``. Real-time.
    """
    J = data.J_hydro
    A = data.Jdot_hydro @ mu
    if model.has_current:
        data.mu_c[:3] = data.pin.oMi[1].rotation.T @ model.current
        V = J @ (mu - data.mu_c)
        A += crm_rows(V.reshape(-1, 6), (J @ data.mu_c).reshape(-1, 6)).ravel()
    else:
        V = J @ mu
    M_A = model.hydro_added_mass_blockdiag
    kirchhoff = crf_rows(V.reshape(-1, 6), (M_A @ V).reshape(-1, 6)).ravel()
    damping = (model.hydro_linear_damping + model.hydro_quadratic_damping * np.abs(V)) * V
    return (M_A @ A + kirchhoff + damping).reshape(-1, 6)


def _partition(data: ModelData) -> None:
    """``M* = M22 - M12^T M11^-1 M12`` and ``h* = h2 - M12^T M11^-1 h1`` (Eq. 53, ``K_v = 0``)."""
    Mh_top = data._Mh[:6, 6:]  # [M12 | h1]
    data._M11_inv[:] = eigenpy.LLT(data.M11).solve(Mh_top)  # M11 is SPD
    np.subtract(data._Mh[6:, 6:], data.M12.T @ data._M11_inv, out=data._star)


def forward_dynamics(
    model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray, tau: np.ndarray
) -> np.ndarray:
    """``mu_dot = M^-1 (tau - h)`` (Eq. 25 solved for the accelerations)."""
    dynamics(model, data, qpin, mu)
    return np.linalg.solve(data.M, tau - data.h)
