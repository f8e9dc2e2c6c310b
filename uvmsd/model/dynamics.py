"""The whole-system dynamics ``M(q) mu_dot + h(eta, q, mu) = tau`` (Eqs. 25, 46-47), evaluated
in one call of the compiled core (``cpp/model.cpp``) into preallocated working memory (the
controller's hot path).

Per body i with a 6x6 added mass ``M_A`` and damping at its centre of buoyancy (CB), ``J_i`` the
local body Jacobian of the CB frame (``v_i = J_i mu``, body axes) and ``v_r`` the twist relative
to the water (docs/conventions.md):

    M  = M_RB(q) + sum_i J_i^T M_A,i J_i
    h  = C_RB mu + g_RB + g_buoyancy
         + sum_i J_i^T (M_A,i a_r,i + crf(v_r,i) M_A,i v_r,i + (D_lin + D_quad o |v_r,i|) o v_r,i)

with ``a_r,i = J_dot_i mu + crm(v_i) u_i`` the acceleration relative to the water at
``mu_dot = 0`` and ``u_i = [R_i^T v_c; 0]`` the twist of the uniform current seen by body i.
With no current ``h = C mu + D mu + g`` exactly (Theorem 1's ``C``, see
:mod:`uvmsd.model.terms`).

The arrays of :class:`ModelData` are numpy views of the core's memory: ``evaluate`` writes them in
place, allocates nothing and never raises; non-finite input (or results) sets ``data.ok`` to
False and every result to NaN, so a caller's finite check trips.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from . import _core
from .build import UvmsModel
from .kinematics import quaternion_rpy, rpy_from_quaternion

_LOCAL = pin.ReferenceFrame.LOCAL
_NO_K = np.zeros(0)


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
    ``p_e`` (NED, m) and ``R_e`` (NED <- tool), the vehicle pose ``p_B``, ``R_B`` (NED <- body),
    and the partially linearized arm ``M_star``, ``h_star`` (Eq. 53, passive vehicle) with
    ``M11_inv_M12``, ``M11_inv_h1``. ``J_hydro`` is the stack of the CB-frame Jacobians (on demand),
    ``mu_c`` the water's generalized velocity ``[R_B^T v_c; 0; 0]``; ``Jdot_hydro`` their time
    variation, filled only on demand by :func:`hydro_jacobian_time_variation`. ``ok`` is False
    after an evaluation of non-finite input (every result NaN then).
    """

    def __init__(self, model: UvmsModel):
        nv, n = model.nv, model.n
        core = self.core = _core.Data(model.core)
        self._model = model
        # [M | h] in one array so that Eq. 53 is one solve and one matmul on views of it
        self._Mh = core.Mh
        self.M, self.h = self._Mh[:, :nv], self._Mh[:, nv]
        self.g = core.g
        self.M11, self.M12, self.M22 = self.M[:6, :6], self.M[:6, 6:], self.M[6:, 6:]
        self.h1, self.h2 = self.h[:6], self.h[6:]
        self.J_e, self.Jdot_mu_e = core.J_e, core.Jdot_mu_e
        self.p_e, self.R_e = core.p_e, core.R_e
        self.p_B, self.R_B = core.p_B, core.R_B
        self._M11_inv = core.M11_inv  # M11^-1 [M12 | h1]
        self.M11_inv_M12, self.M11_inv_h1 = self._M11_inv[:, :n], self._M11_inv[:, n]
        self._star = core.star  # [M* | h*]
        self.M_star, self.h_star = self._star[:, :n], self._star[:, n]
        self.Jdot_hydro = np.zeros_like(core.J_hydro)
        self.mu_c = core.mu_c
        self._pin = model.rigid.createData()
        self._pin_fresh = self._hydro_fresh = False

    @property
    def ok(self) -> bool:
        """True when the last evaluation had finite inputs and results."""
        return self.core.ok

    @property
    def J_hydro(self) -> np.ndarray:
        """The CB frames' LOCAL Jacobians stacked ((6 N) x nv, a view) at the last evaluation
        (NaN after a failed one), for the named terms; computed on first access after an
        evaluation (the hot path needs none of them)."""
        if not self._hydro_fresh:
            _core.hydro_jacobians(self._model.core, self.core)
            self._hydro_fresh = True
        return self.core.J_hydro

    @property
    def pin(self) -> pin.Data:
        """Pinocchio data with the forward kinematics (``oMi``) at the last evaluated
        configuration, for the non-real-time named terms (:mod:`uvmsd.model.terms`); the hot
        path reads ``R_B``, ``p_B`` instead. Updated on first access after an evaluation."""
        if not self._pin_fresh:
            pin.forwardKinematics(self._model.rigid, self._pin, self.core.q)
            self._pin_fresh = True
        return self._pin


def evaluate(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray) -> ModelData:
    """Evaluate ``M``, ``h``, ``g``, the partition, the tool kinematics and ``M*``, ``h*``.

    Real-time (no allocation, never raises). ``qpin`` is the Pinocchio configuration (see
    :func:`configuration`), ``mu = [nu; qdot]`` (body-fixed, rad/s). Eqs. 25, 36, 46-47, 53.
    """
    _core.evaluate(model.core, data.core, qpin, mu)
    data._pin_fresh = data._hydro_fresh = False
    return data


def dynamics(model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray) -> ModelData:
    """Only ``M``, ``h`` and ``g`` of Eq. 25 and the per-body wrenches (what a simulator needs;
    not the tool terms, Eq. 53 or ``data.J_hydro``); see :func:`evaluate`. Real-time."""
    _core.dynamics(model.core, data.core, qpin, mu)
    data._pin_fresh = data._hydro_fresh = False
    return data


def hydrodynamic_wrenches(data: ModelData) -> np.ndarray:
    """Per-body hydrodynamic reaction wrenches ``(N, 6)`` at the CBs (body axes) at
    ``mu_dot = 0``: added-mass Kirchhoff terms with the current, and damping (see module doc),
    a copy: those of the last :func:`evaluate` / :func:`dynamics` of ``data``."""
    return np.array(data.core.W_hydro)


def hydro_jacobian_time_variation(
    model: UvmsModel, data: ModelData, qpin: np.ndarray, mu: np.ndarray
) -> np.ndarray:
    """``data.Jdot_hydro``: the LOCAL Jacobian time variations of the CB frames (zero for the
    vehicle's, whose local Jacobian is constant). Not on the hot path (Pinocchio's Python
    ``computeJointJacobiansTimeVariation`` on ``data.pin``)."""
    rigid, pd = model.rigid, data.pin
    pin.computeJointJacobiansTimeVariation(rigid, pd, qpin, mu)
    Jd = data.Jdot_hydro
    for k, frame in enumerate(model.hydro_frames):
        if frame >= 0:
            Jd[6 * k : 6 * k + 6] = pin.getFrameJacobianTimeVariation(rigid, pd, frame, _LOCAL)
    return Jd


def factorize(model: UvmsModel, data: ModelData, K: np.ndarray | None = None) -> None:
    """Factor ``M + diag(0, K)`` of the last :func:`dynamics` / :func:`evaluate` in place
    (Pinocchio's tree-sparse Cholesky, in the core), for :func:`solve_M`. ``K`` (size n, on the
    joint rows) is an optional diagonal, e.g. a linearly implicit joint damping
    ``dt * d(friction)/d(qdot)``; ``data.M`` itself is left without it. Real-time."""
    _core.factorize(model.core, data.core, _NO_K if K is None else K)


def solve_M(model: UvmsModel, data: ModelData, rhs: np.ndarray) -> np.ndarray:
    """``(M + diag(0, K))^-1 rhs`` with the factorization of the last :func:`factorize` or
    :func:`forward_dynamics` (a new array; NaN for a non-finite ``rhs``). Real-time."""
    if not data.core.factored:
        raise RuntimeError("solve_M needs factorize() or forward_dynamics() after dynamics()")
    out = np.empty(model.nv)
    _core.solve(model.core, data.core, rhs, out)
    return out


def forward_dynamics(
    model: UvmsModel,
    data: ModelData,
    qpin: np.ndarray,
    mu: np.ndarray,
    tau: np.ndarray,
    K: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """``mu_dot = (M + diag(0, K))^-1 (tau - h)`` (Eq. 25 solved for the accelerations; ``K``
    an optional diagonal on the joint rows, see :func:`factorize`), into ``out`` (a new array
    when None; NaN for non-finite input). Leaves the factorization for :func:`solve_M`.
    Real-time."""
    if out is None:
        out = np.empty(model.nv)
    _core.forward_dynamics(model.core, data.core, qpin, mu, tau, _NO_K if K is None else K, out)
    data._pin_fresh = data._hydro_fresh = False
    return out
