"""The last line before the actuators: torque limits and the safe actions (real-time, pure; the
safe-action gains are computed once per model).

Whatever reaches :func:`clamp_torque` (a controller bug, NaN, inf, 1e300), what leaves it is
finite and within ``[-tau_max, tau_max]`` per joint. The safe actions are zero torque or joint
damping only, ``tau = clip(-K qdot)``, on joints whose state is fresh and finite (a stale
velocity would become a constant push), with ``K`` per joint from :func:`safe_gains`.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np

from uvmsd.model import ModelData, UvmsModel, _core, configuration, evaluate


def clamp_torque(tau: np.ndarray, tau_max: np.ndarray, out: np.ndarray) -> bool:
    """``out = clip(tau, -tau_max, tau_max)`` with every non-finite entry set to 0 (N m); a
    ``tau`` of the wrong size gives all zeros. Returns True when ``tau`` was entirely finite
    (real-time: one compiled call, no allocation)."""
    return _core.clamp_torque(tau, tau_max, out)


#: ``K dt / I`` of the damping safe action at most. The damper acts on a velocity measured a
#: tick before: ``qdot_{k+1} = qdot_k - a qdot_{k-1}``, ``a = K dt / I``, has a double root at
#: 0.5 for ``a = 0.25`` (no overshoot) and stays stable to ``a`` = 0.45 with three ticks of delay.
SAFE_STEP = 0.25
_SAMPLES = 256  # random postures (fixed seed: the same gains at every start), then refined
_STARTS = 3  # the coordinate search runs from the 3 least samples (one finds a local minimum)
_STEPS = (0.8, 0.4, 0.2, 0.1, 0.05, 0.02)  # rad, the coordinate search's steps


@functools.lru_cache(maxsize=8)
def least_inertia(model: UvmsModel) -> np.ndarray:
    """Each joint's least ``M*_jj`` (Eq. 53, kg m^2) within the joint limits: the least of
    sampled postures, refined by a coordinate search from there (~0.2 s once per model)."""
    data, mu, n = ModelData(model), np.zeros(model.nv), model.n

    def diag(q: np.ndarray) -> np.ndarray:
        evaluate(model, data, configuration(np.zeros(6), q), mu)
        return np.diag(data.M_star).copy()

    qs = np.random.default_rng(0).uniform(model.q_min, model.q_max, (_SAMPLES, n))
    I = np.array([diag(q) for q in qs])
    def search(j: int, q: np.ndarray, best: float) -> float:
        for step in _STEPS:
            better = True
            while better:
                better = False
                for k, s in itertools.product(range(n), (step, -step)):
                    trial = q.copy()
                    trial[k] = np.clip(q[k] + s, model.q_min[k], model.q_max[k])
                    value = diag(trial)[j]
                    if value < best:
                        q, best, better = trial, value, True
        return best

    least = np.array([min(search(j, qs[i], I[i, j]) for i in np.argsort(I[:, j])[:_STARTS])
                      for j in range(n)])
    least.flags.writeable = False
    return least


def safe_gains(model: UvmsModel, K: float, dt: float) -> np.ndarray:
    """Per-joint damping of the safe action (N m s/rad): ``K``, but at most
    ``SAFE_STEP I_j / dt`` with ``I_j`` the joint's :func:`least_inertia`.

    One gain for every joint made the light wrist roll (``I`` = 1.4e-3 kg m^2, ``K dt / I``
    = 5.8 at 250 Hz) chatter between +-tau_max and spin up to 31 rad/s under the safe action."""
    return np.minimum(K, SAFE_STEP * least_inertia(model) / dt)


def safe_torque(kind: str, qdot: np.ndarray, fresh: np.ndarray, K: np.ndarray | float,
                tau_max: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The safe action into ``out`` (N m): ``zero``, or ``damping``: ``-K qdot`` (``K`` per
    joint or one for all) on joints that are ``fresh`` with a finite ``qdot`` (rad/s), zero
    elsewhere, clipped to ``tau_max``."""
    if kind != "damping":
        out[:] = 0.0
        return out
    with np.errstate(over="ignore", invalid="ignore"):
        np.multiply(qdot, -K, out=out)
    bad = ~(np.isfinite(out) & fresh)
    if bad.any():
        out[bad] = 0.0
    np.clip(out, -tau_max, tau_max, out=out)
    return out
