"""Spatial-vector algebra in the ``[linear; angular]`` order that Pinocchio uses.

A twist is ``v = [v_lin; omega]`` and a wrench ``f = [force; moment]``. The operators follow
Featherstone's ``crm``/``crf`` re-ordered for that convention; ``skew`` is the paper's ``S(a)``
(Eq. 5). The hot path does this algebra in the compiled core (``cpp/model.cpp``); these serve
the named terms of :mod:`uvmsd.model.terms` and the tests.
"""

from __future__ import annotations

import numpy as np

# skew(a).ravel() == a @ _SKEW_BASIS: a linear map from a 3-vector to its 3x3 cross matrix.
_SKEW_BASIS = np.zeros((3, 9))
_SKEW_BASIS[0, 2 * 3 + 1], _SKEW_BASIS[0, 1 * 3 + 2] = 1.0, -1.0
_SKEW_BASIS[1, 0 * 3 + 2], _SKEW_BASIS[1, 2 * 3 + 0] = 1.0, -1.0
_SKEW_BASIS[2, 1 * 3 + 0], _SKEW_BASIS[2, 0 * 3 + 1] = 1.0, -1.0

# crm(v).ravel() == v @ _CRM_BASIS, crm(v) = [[S(w), S(v_lin)], [0, S(w)]]
_CRM_BASIS = np.zeros((6, 36))


def _place(basis: np.ndarray, comp: slice, row: int, col: int) -> None:
    for k in range(3):
        block = _SKEW_BASIS[k].reshape(3, 3)
        target = basis[comp.start + k].reshape(6, 6)
        target[row : row + 3, col : col + 3] += block


_place(_CRM_BASIS, slice(3, 6), 0, 0)
_place(_CRM_BASIS, slice(0, 3), 0, 3)
_place(_CRM_BASIS, slice(3, 6), 3, 3)


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``S(a)`` with ``S(a) b = a x b`` (Eq. 5)."""
    return (np.asarray(a, dtype=float) @ _SKEW_BASIS).reshape(3, 3)


def crm(v: np.ndarray) -> np.ndarray:
    """Motion cross-product operator: ``crm(v) m = v x m`` for twists, ``[lin; ang]`` order."""
    return (np.asarray(v) @ _CRM_BASIS).reshape(6, 6)


def crf(v: np.ndarray) -> np.ndarray:
    """Force cross-product operator ``crf(v) = -crm(v)^T``: ``crf(v) f = v x* f``.

    ``crf(v) M v`` is the Kirchhoff / Newton-Euler velocity term ``[w x p1; v x p1 + w x p2]``
    with ``p = M v`` (docs/conventions.md).
    """
    return -crm(v).T


def crf_bar(f: np.ndarray) -> np.ndarray:
    """The operator with ``crf_bar(f) v = crf(v) f`` (the paper's ``A'`` of Eq. 15)."""
    f = np.asarray(f)
    out = np.zeros((6, 6))
    s1, s2 = skew(f[:3]), skew(f[3:])
    out[:3, 3:] = -s1
    out[3:, :3] = -s1
    out[3:, 3:] = -s2
    return out


def motion_transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Twist transform ``X`` with ``v_b = X v_a`` for frame b at ``p`` (in a), axes ``R = aRb``.

    ``v_b = [R^T (v_a + w_a x p); R^T w_a]``, i.e. the rigid-body velocity field moved to the
    point p and re-expressed in b's axes.
    """
    Rt = np.asarray(R, dtype=float).T
    X = np.zeros((6, 6))
    X[:3, :3] = Rt
    X[:3, 3:] = -Rt @ skew(p)
    X[3:, 3:] = Rt
    return X


def spatial_inertia(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> np.ndarray:
    """6x6 rigid-body inertia at the frame origin, ``[lin; ang]`` order, from the CG quantities.

    ``M = [[m I, -m S(c)], [m S(c), I_c - m S(c) S(c)]]`` (Fossen's ``M_RB`` about an origin
    ``c`` away from the CG).
    """
    S = skew(com)
    M = np.zeros((6, 6))
    M[:3, :3] = mass * np.eye(3)
    M[:3, 3:] = -mass * S
    M[3:, :3] = mass * S
    M[3:, 3:] = inertia_com - mass * S @ S
    return M
