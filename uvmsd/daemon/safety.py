"""The last line before the actuators: torque limits and the safe actions (real-time, pure).

Whatever reaches :func:`clamp_torque` (a controller bug, NaN, inf, 1e300), what leaves it is
finite and within ``[-tau_max, tau_max]`` per joint. The safe actions are zero torque or joint
damping only, ``tau = clip(-K qdot)``, on joints whose state is fresh and finite (a stale
velocity would become a constant push).
"""

from __future__ import annotations

import numpy as np


def clamp_torque(tau: np.ndarray, tau_max: np.ndarray, out: np.ndarray) -> bool:
    """``out = clip(tau, -tau_max, tau_max)`` with every non-finite entry set to 0 (N m).

    Returns True when ``tau`` was entirely finite (real-time: no allocation beyond numpy's
    scalar temporaries)."""
    np.copyto(out, tau)
    finite = bool(np.isfinite(out).all())
    if not finite:
        out[~np.isfinite(out)] = 0.0
    np.clip(out, -tau_max, tau_max, out=out)
    return finite


def safe_torque(kind: str, qdot: np.ndarray, fresh: np.ndarray, K: float,
                tau_max: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The safe action into ``out`` (N m): ``zero``, or ``damping``: ``-K qdot`` on joints that
    are ``fresh`` with a finite ``qdot`` (rad/s), zero elsewhere, clipped to ``tau_max``."""
    if kind != "damping" or K == 0.0:
        out[:] = 0.0
        return out
    with np.errstate(over="ignore", invalid="ignore"):
        np.multiply(qdot, -K, out=out)
    bad = ~(np.isfinite(out) & fresh)
    if bad.any():
        out[bad] = 0.0
    np.clip(out, -tau_max, tau_max, out=out)
    return out
