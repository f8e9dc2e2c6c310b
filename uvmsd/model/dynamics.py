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
from .spatial import _CRF_BILINEAR, _CRM_BILINEAR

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
    ``J_hydro`` is the stack of the CB-frame Jacobians; ``Jdot_hydro`` their time variation,
    filled only on demand by :func:`hydro_jacobian_time_variation`.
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
        self.J_hydro = np.zeros((6 * N, nv))  # local Jacobians of the N CB frames
        self._J3_hydro = self.J_hydro.reshape(N, 6, nv)
        self.Jdot_hydro = np.zeros((6 * N, nv))
        self.mu_c = np.zeros(nv)
        self._frames: list[tuple[int, int]] = []
        for k, frame in enumerate(model.hydro_frames):
            if frame < 0:
                self.J_hydro[6 * k : 6 * k + 6] = model.vehicle_cb_jacobian
            else:
                self._frames.append((k, frame))
        self._hydro_map = _hydro_map(model)
        self._Q = np.zeros((N, 1, 84))  # per body [P | v_r outer v_r | v_r | |v_r| o v_r]
        # cumulative column sums from the last vehicle column on: C[..., j] = sum_{l<=5+j} W[..., l]
        self._cumulative = np.triu(np.ones((nv, nv)))[:, 5:]
        self._joint_diag = (np.arange(6, nv), np.arange(6, nv))
        # Pinocchio fills only the upper triangle of M: flat indices to mirror it
        lower = np.tril_indices(nv, -1)
        self._lower = np.ravel_multi_index(lower, (nv, nv + 1))
        self._upper = np.ravel_multi_index((lower[1], lower[0]), (nv, nv + 1))
        self._factored = False


def evaluate(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray) -> ModelData:
    """Evaluate ``M``, ``h``, ``g``, the partition, the tool kinematics and ``M*``, ``h*``.

    Real-time: allocates only numpy temporaries. ``qpin`` is the Pinocchio configuration (see
    :func:`configuration`), ``mu = [nu; qdot]`` (body-fixed, rad/s). Eqs. 25, 36, 46-47, 53.
    """
    _assemble(model, data, qpin, mu)
    rigid, pd, tool = model.rigid, data.pin, model.tool_frame
    data.J_e[:] = pin.getFrameJacobian(rigid, pd, tool, _LWA)
    pin.computeJointJacobiansTimeVariation(rigid, pd, qpin, mu)
    data.Jdot_mu_e[:] = pin.getFrameJacobianTimeVariation(rigid, pd, tool, _LWA) @ mu
    oMe = pin.updateFramePlacement(rigid, pd, tool)
    data.p_e[:] = oMe.translation
    data.R_e[:] = oMe.rotation
    _partition(data)
    return data


def dynamics(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray) -> ModelData:
    """Only ``M``, ``h`` and ``g`` of Eq. 25 (what a simulator needs); see :func:`evaluate`.

    Leaves the joint Jacobians (WORLD) and placements of every body in ``data.pin`` and the
    CB-frame Jacobians in ``data.J_hydro``. Real-time.
    """
    _assemble(model, data, qpin, mu)
    return data


def _assemble(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray) -> None:
    """``M``, ``h``, ``g`` into ``data``."""
    rigid, pd = model.rigid, data.pin
    pin.computeJointJacobians(rigid, pd, qpin)  # forward kinematics, world joint Jacobians
    pin.crba(rigid, pd, qpin)  # (upper triangle of) M_RB
    nle = pin.nonLinearEffects(rigid, pd, qpin, mu)  # C_RB mu + g_RB
    g_rigid = pin.computeGeneralizedGravity(rigid, pd, qpin)
    g_buoyancy = pin.computeGeneralizedGravity(model.buoyancy, data.pin_buoyancy, qpin)
    J = data.J_hydro
    for k, frame in data._frames:
        J[6 * k : 6 * k + 6] = pin.getFrameJacobian(rigid, pd, frame, _LOCAL)
    V, P = _velocity_and_bias(data._J3_hydro, mu, data._cumulative)

    M = data.M
    np.add(pd.M, J.T @ (model.hydro_added_mass_blockdiag @ J), out=M)
    flat = data._Mh.reshape(-1)
    flat[data._lower] = flat[data._upper]  # mirror last: exactly symmetric
    data._factored = False

    np.add(g_rigid, g_buoyancy, out=data.g)
    np.add(nle, g_buoyancy, out=data.h)
    data.h += J.T @ _wrenches(model, data, V, P).ravel()


def _hydro_map(model: UvmsModel) -> np.ndarray:
    """``G`` (N, 84, 6): body k's reaction wrench is ``Q_k @ G[k]`` with ``Q_k = [P_k.ravel(),
    (v_r outer v_r).ravel(), v_r, |v_r| o v_r]`` (see :func:`_wrenches`): the rows are
    ``M_A crm(e_a) e_b`` (bias), ``crf(e_a) M_A e_b`` (Kirchhoff), ``diag(D_lin)``,
    ``diag(D_quad)``."""
    M_A = np.asarray(model.hydro_added_mass, float).reshape(-1, 6, 6)
    N = M_A.shape[0]
    lin = np.asarray(model.hydro_linear_damping, float).reshape(N, 6)
    quad = np.asarray(model.hydro_quadratic_damping, float).reshape(N, 6)
    out = np.zeros((N, 84, 6))
    crf3 = _CRF_BILINEAR.reshape(6, 6, 6)  # [a, c, i] = crf(e_a)[i, c]
    for k in range(N):
        out[k, :36] = _CRM_BILINEAR @ M_A[k].T
        out[k, 36:72] = np.einsum("cb,aci->abi", M_A[k], crf3).reshape(36, 6)
        out[k, 72:78] = np.diag(lin[k])
        out[k, 78:] = np.diag(quad[k])
    return out


def _velocity_and_bias(J3: np.ndarray, mu: np.ndarray, cumulative: np.ndarray):
    """Twists ``V = J_k mu`` ``(B, 6)`` and ``P_k`` ``(B, 6, 6)`` with the bias accelerations
    ``J_dot_k mu = P_k.ravel() @ _CRM_BILINEAR`` (LOCAL) of the frames whose local Jacobians
    are stacked in ``J3`` ``(B, 6, nv)``, from the Jacobians alone: with ``W_k = J_k o mu``
    (columns scaled by ``mu``), ``J_dot_k mu = sum_j crm(sum_{l<j} W_k[:, l]) W_k[:, j]`` over
    the arm columns j (Featherstone's ``a = sum_j v_parent(j) x S_j qdot_j`` in frame k; the
    free-flyer's parent is the fixed world), so ``P_k = sum_j (sum_{l<j} W_k[:, l]) outer
    W_k[:, j]``. A column of a joint that does not support frame k is zero, so the sums run
    over its ancestors only."""
    n = cumulative.shape[1] - 1
    W = J3 * mu
    C = W @ cumulative  # (B, 6, n + 1), C[..., n] = V
    P = C[:, :, :n] @ W[:, :, 6:].transpose(0, 2, 1)
    return C[:, :, n], P


def _wrenches(model: UvmsModel, data: ModelData, V: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Hydrodynamic wrenches ``(N, 6)`` from the absolute twists ``V`` and the bias outer
    products ``P`` of the CB frames, as one batched matmul with :func:`_hydro_map`. With a
    current ``a_r = J_dot mu + crm(v_r) u = J_dot mu + crm(v) u``: ``P += v outer u``."""
    Q = data._Q[:, 0]
    if model.has_current:
        data.mu_c[:3] = data.pin.oMi[1].rotation.T @ model.current
        U = data._J3_hydro @ data.mu_c
        P = P + V[:, :, None] * U[:, None, :]
        V = V - U
    Q[:, :36] = P.reshape(-1, 36)
    Q[:, 36:72] = (V[:, :, None] * V[:, None, :]).reshape(-1, 36)
    Q[:, 72:78] = V
    np.multiply(np.abs(V), V, out=Q[:, 78:])
    return (data._Q @ data._hydro_map).reshape(-1, 6)


def hydrodynamic_wrenches(
    model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray
) -> np.ndarray:
    """Per-body hydrodynamic reaction wrenches ``(N, 6)`` at the CBs (body axes) at
    ``mu_dot = 0``: added-mass Kirchhoff terms with the current, and damping (see module doc).

    Needs the Jacobian stacks of the last :func:`evaluate` / :func:`dynamics` for ``qpin``.
    Real-time.
    """
    V, P = _velocity_and_bias(data._J3_hydro, mu, data._cumulative)
    return _wrenches(model, data, V, P)


def hydro_jacobian_time_variation(
    model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray
) -> np.ndarray:
    """``data.Jdot_hydro``: the LOCAL Jacobian time variations of the CB frames (zero for the
    vehicle's, whose local Jacobian is constant). Not on the hot path; calls
    ``computeJointJacobiansTimeVariation`` on ``data.pin``."""
    rigid, pd = model.rigid, data.pin
    pin.computeJointJacobiansTimeVariation(rigid, pd, qpin, mu)
    Jd = data.Jdot_hydro
    for k, frame in data._frames:
        Jd[6 * k : 6 * k + 6] = pin.getFrameJacobianTimeVariation(rigid, pd, frame, _LOCAL)
    return Jd


def _partition(data: ModelData) -> None:
    """``M* = M22 - M12^T M11^-1 M12`` and ``h* = h2 - M12^T M11^-1 h1`` (Eq. 53, ``K_v = 0``)."""
    Mh_top = data._Mh[:6, 6:]  # [M12 | h1]
    data._M11_inv[:] = eigenpy.LLT(data.M11).solve(Mh_top)  # M11 is SPD
    np.subtract(data._Mh[6:, 6:], data.M12.T @ data._M11_inv, out=data._star)


def factorize(model: UvmsModel, data: ModelData, K: np.ndarray | None = None) -> None:
    """Factor ``M + diag(0, K)`` of the last :func:`dynamics` / :func:`evaluate` in place
    (Pinocchio's tree-sparse Cholesky in ``data.pin``), for :func:`solve_M`. ``K`` (size n,
    on the joint rows) is an optional diagonal, e.g. a linearly implicit joint damping
    ``dt * d(friction)/d(qdot)``; ``data.M`` itself is left without it. Real-time."""
    pd = data.pin
    pd.M[:] = data.M
    if K is not None:
        pd.M[data._joint_diag] += K
    pin.cholesky.decompose(model.rigid, pd)
    data._factored = True


def solve_M(model: UvmsModel, data: ModelData, rhs: np.ndarray) -> np.ndarray:
    """``(M + diag(0, K))^-1 rhs`` with the factorization of the last :func:`factorize` or
    :func:`forward_dynamics` (a new array). Real-time."""
    if not data._factored:
        raise RuntimeError("solve_M needs factorize() or forward_dynamics() after dynamics()")
    return pin.cholesky.solve(model.rigid, data.pin, np.array(rhs, float))


def forward_dynamics(
    model: UvmsModel,
    data: ModelData,
    qpin: np.ndarray,
    mu: np.ndarray,
    tau: np.ndarray,
    K: np.ndarray | None = None,
) -> np.ndarray:
    """``mu_dot = (M + diag(0, K))^-1 (tau - h)`` (Eq. 25 solved for the accelerations; ``K``
    an optional diagonal on the joint rows, see :func:`factorize`). Leaves the factorization
    for :func:`solve_M`. Real-time."""
    dynamics(model, data, qpin, mu)
    factorize(model, data, K)
    return pin.cholesky.solve(model.rigid, data.pin, tau - data.h)
