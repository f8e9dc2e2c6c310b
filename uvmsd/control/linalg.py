"""Singularity-robust inverses (Eqs. 58, 61) and SO(3) errors for the tool task (Eq. 62)."""

from __future__ import annotations

import math

import eigenpy
import numpy as np

_TWO_PI = 2.0 * math.pi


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


class TaskInverse:
    """The damped inverse of :func:`sr_pinv` split across the two time scales: the damping
    ``lambda^2`` (one singular-value decomposition) is chosen at the slow rate by
    :meth:`update`, and the fast tick applies it with one Cholesky solve,
    ``A# = A^T (A A^T + lambda^2 I)^-1`` (:meth:`apply`). The singular values of the task
    Jacobian change with the arm's posture, slowly against 50 Hz."""

    def __init__(self, threshold: float, damping: float, floor: float = 1e-12):
        self.threshold = threshold
        self.damping = damping
        self.floor = floor  # keeps A A^T + lambda^2 I positive definite at a singularity
        self.lam2 = damping * damping
        self.s_min = 0.0

    def update(self, A: np.ndarray) -> float:
        """Choose ``lambda^2`` from the smallest singular value of ``A`` (returned)."""
        s = np.linalg.svd(A, compute_uv=False)
        self.s_min = float(s[-1])
        ratio = min(self.s_min / self.threshold, 1.0)
        self.lam2 = max(self.damping * self.damping * (1.0 - ratio * ratio), self.floor)
        return self.s_min

    def apply(self, A: np.ndarray) -> np.ndarray:
        """``A^T (A A^T + lambda^2 I)^-1`` with the last :meth:`update`'s damping (real-time)."""
        G = A @ A.T
        G.flat[:: G.shape[0] + 1] += self.lam2
        return eigenpy.LLT(G).solve(A).T


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to ``[-pi, pi)`` (rad)."""
    return (np.asarray(a) + math.pi) % _TWO_PI - math.pi


def vee(S: np.ndarray) -> np.ndarray:
    """The vector ``w`` of the skew part of a 3x3 matrix: ``[w]x = (S - S^T) / 2``."""
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) * 0.5


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``theta * axis`` of a rotation matrix (the SO(3) log map, ``theta`` in
    ``[0, pi]``); exact near the identity and at ``theta = pi``."""
    cos_theta = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    cos_theta = min(1.0, max(-1.0, cos_theta))
    theta = math.acos(cos_theta)
    w = vee(R)  # sin(theta) * axis
    sin_theta = math.sin(theta)
    if theta < 1e-6:
        return w  # theta/sin(theta) = 1 + O(theta^2)
    if math.pi - theta > 1e-4:
        return w * (theta / sin_theta)
    # near pi: axis from the symmetric part (R + R^T) / 2 = cos I + (1 - cos) a a^T
    B = 0.5 * (R + R.T) - cos_theta * np.eye(3)
    column = B[:, int(np.argmax(np.diag(B)))]
    axis = column / math.sqrt(float(column @ column))
    if float(axis @ w) < 0.0:  # sign from the (small) skew part, when there is one
        axis = -axis
    return axis * theta


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector ``phi`` (rad): the SO(3) exp map (Rodrigues)."""
    angle = float(np.linalg.norm(phi))
    if angle < 1e-12:
        return np.eye(3)
    k = np.asarray(phi, dtype=float) / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def orientation_error(R_d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Tool orientation error on SO(3), inertial (NED) axes, rad: ``e_R = log(R_d R^T)``.

    ``R_d = exp([e_R]x) R``: rotating the current tool frame ``R`` (NED <- tool) about ``e_R``
    by ``|e_R|`` gives the desired one. The PD law ``alpha_ref = alpha_d + K_D (w_d - w) +
    K_P e_R`` (Eq. 62 on SO(3)) drives ``e_R`` to zero; Euler-angle differences are never used.
    """
    return so3_log(R_d @ R.T)
