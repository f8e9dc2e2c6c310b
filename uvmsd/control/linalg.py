"""Singularity-robust inverses (Eqs. 10, 58, 61), SO(3) errors for the tool task (Eq. 62) and
the finite check of the real-time path.

The damped inverse and the SO(3) log are the compiled core's (``cpp/laws.cpp``); what is here
are their Python faces for the callers that are not per-tick (or per-tick in a Python
controller: ``fixed_base``).
"""

from __future__ import annotations

import math

import numpy as np

from uvmsd.model import _core

_TWO_PI = 2.0 * math.pi
_finite = _core.finite


def finite(*arrays: np.ndarray) -> bool:
    """True when every entry is finite (real-time: one compiled sum per array, ~0.4 us; a sum
    that overflows, |x| ~ 1e308, also counts as non-finite, silently)."""
    return all(map(_finite, arrays))


class TaskInverse:
    """The damped inverse ``A# = A^T (A A^T + lambda^2 I)^-1`` (Eq. 58 made singularity-robust)
    split across the two time scales: :meth:`update` chooses ``lambda^2 = damping^2 (1 -
    (s_min/threshold)^2)`` from the smallest singular value (one SVD, slow rate; a floor keeps
    the factor positive definite), :meth:`apply` applies it with one Cholesky solve (fast
    rate). For a ``rows x cols`` matrix; the compiled ``DampedInverse``."""

    def __init__(self, rows: int, cols: int, threshold: float, damping: float):
        self.core = _core.DampedInverse(rows, cols, threshold, damping)  # the floor: 1e-12
        self._out = np.zeros((cols, rows))

    @property
    def s_min(self) -> float:
        """The smallest singular value of the last :meth:`update` (0 before)."""
        return self.core.s_min

    @property
    def lam2(self) -> float:
        """The damping ``lambda^2`` in use."""
        return self.core.lam2

    def update(self, A: np.ndarray) -> float:
        """Choose ``lambda^2`` from the smallest singular value of ``A`` (returned)."""
        return self.core.update(A)

    def apply(self, A: np.ndarray) -> np.ndarray:
        """``A#`` with the last :meth:`update`'s damping (real-time; a reused array)."""
        self.core.apply(A, self._out)
        return self._out


def sr_pinv(A: np.ndarray, threshold: float, damping: float) -> tuple[np.ndarray, float]:
    """Singularity-robust (damped least-squares) inverse of ``A`` and its smallest singular
    value ``s_min``: ``A# = V diag(s / (s^2 + lambda^2)) U^T`` with ``lambda^2 = damping^2 (1 -
    (s_min/threshold)^2)`` below the threshold, else 0 (the Moore-Penrose inverse, Eq. 58;
    zero singular values dropped). The compiled damped inverse in its SVD form (a new array;
    ``u_slow``'s inverse)."""
    rows, cols = A.shape
    inverse = _core.DampedInverse(rows, cols, threshold, damping, 0.0, True)
    s_min = inverse.update(A)  # nanobind converts the dtype and order where needed
    out = np.empty((cols, rows))
    inverse.apply_svd(out)
    return out, s_min


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to ``[-pi, pi)`` (rad)."""
    return (np.asarray(a) + math.pi) % _TWO_PI - math.pi


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``theta * axis`` of a rotation matrix (the SO(3) log map, ``theta`` in
    ``[0, pi]``); exact near the identity and at ``theta = pi``."""
    return np.array(_core.so3_log(np.asarray(R)))  # nanobind converts the dtype and order


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector ``phi`` (rad): the SO(3) exp map (Rodrigues; the
    compiled ``cpp/motion.cpp``)."""
    R = np.empty((3, 3))
    _core.so3_exp(np.asarray(phi).tolist(), R)
    return R


def orientation_error(R_d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Tool orientation error on SO(3), inertial (NED) axes, rad: ``e_R = log(R_d R^T)``.

    ``R_d = exp([e_R]x) R``: rotating the current tool frame ``R`` (NED <- tool) about ``e_R``
    by ``|e_R|`` gives the desired one. The PD law ``alpha_ref = alpha_d + K_D (w_d - w) +
    K_P e_R`` (Eq. 62 on SO(3)) drives ``e_R`` to zero; Euler-angle differences are never used.
    """
    return so3_log(R_d @ R.T)
