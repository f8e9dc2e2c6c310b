"""Tool reference trajectories in the inertial frame (the ``(p_e)_d`` of Eq. 62) and its
derivatives: hold, minimum-jerk moves, and periodic motions (circle, swing) ramped in smoothly.

All are pure functions of time: ``sample(t, out)`` fills a :class:`ToolReference`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .control.linalg import so3_exp, so3_log
from .control.types import ToolReference


def min_jerk(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk profile ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` on [0, 1] and its first and
    second derivatives with respect to ``tau`` (clamped outside)."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (
        t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2),
        30.0 * t2 * (1.0 - 2.0 * tau + t2),
        60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2),
    )


@dataclass(frozen=True)
class Move:
    """Minimum-jerk move from pose ``(p0, R0)`` to ``(p1, R1)`` starting at ``t0`` lasting
    ``duration`` s; the orientation follows the geodesic ``R0 exp(s phi)``."""

    p0: np.ndarray
    R0: np.ndarray
    p1: np.ndarray
    R1: np.ndarray
    t0: float
    duration: float

    @staticmethod
    def limited(p0, R0, p1, R1, t0: float, v_max: float, a_max: float, w_max: float) -> Move:
        """The shortest move that stays within the linear/angular speed and acceleration limits
        (peak speed of a min-jerk profile = 1.875 d/T, peak acceleration = 5.77 d/T^2)."""
        d = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
        angle = float(np.linalg.norm(so3_log(np.asarray(R0).T @ np.asarray(R1))))
        duration = max(
            1.875 * d / v_max, math.sqrt(5.7735 * d / a_max), 1.875 * angle / w_max, 1e-3
        )
        return Move(np.asarray(p0), np.asarray(R0), np.asarray(p1), np.asarray(R1), t0, duration)

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        s, ds, dds = min_jerk((t - self.t0) / self.duration)
        ds, dds = ds / self.duration, dds / self.duration**2
        dp = self.p1 - self.p0
        out.p[:] = self.p0 + s * dp
        out.v[:] = ds * dp
        out.a[:] = dds * dp
        phi = so3_log(self.R0.T @ self.R1)
        out.R[:] = self.R0 @ so3_exp(s * phi)
        axis_world = self.R0 @ phi
        out.w[:] = ds * axis_world
        out.alpha[:] = dds * axis_world
        return out


@dataclass(frozen=True)
class Periodic:
    """``p = p0 + s(t) f(t)`` with ``f`` a circle or per-axis sinusoid, ``s`` a min-jerk ramp
    from 0 to 1 over ``ramp`` s after ``t0`` (no velocity jump at the start); ``R = R0``.

    ``kind = "circle"``: ``f = radius ((cos wt - 1) e1 + sin(wt) e2)``, a circle through ``p0``
    in the plane of the unit vectors ``e1, e2``; ``kind = "swing"``: ``f = amplitude o sin(wt)``.
    """

    kind: str
    p0: np.ndarray
    R0: np.ndarray
    t0: float
    frequency_hz: float
    ramp: float
    radius: float = 0.0
    e1: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    e2: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def _f(self, tl: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = 2.0 * math.pi * self.frequency_hz
        c, s = math.cos(w * tl), math.sin(w * tl)
        if self.kind == "circle":
            r = self.radius
            f = r * ((c - 1.0) * self.e1 + s * self.e2)
            df = r * w * (-s * self.e1 + c * self.e2)
            ddf = -r * w * w * (c * self.e1 + s * self.e2)
            return f, df, ddf
        return self.amplitude * s, self.amplitude * (w * c), self.amplitude * (-w * w * s)

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        tl = max(0.0, t - self.t0)
        s, ds, dds = min_jerk(tl / self.ramp) if self.ramp > 0.0 else (1.0, 0.0, 0.0)
        ds, dds = ds / max(self.ramp, 1e-9), dds / max(self.ramp, 1e-9) ** 2
        f, df, ddf = self._f(tl) if t > self.t0 else (np.zeros(3),) * 3
        out.p[:] = self.p0 + s * f
        out.v[:] = ds * f + s * df
        out.a[:] = dds * f + 2.0 * ds * df + s * ddf
        out.R[:] = self.R0
        out.w[:] = 0.0
        out.alpha[:] = 0.0
        return out


@dataclass(frozen=True)
class Hold:
    """Hold the pose ``(p0, R0)``."""

    p0: np.ndarray
    R0: np.ndarray

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s): constant."""
        out.p[:] = self.p0
        out.R[:] = self.R0
        for a in (out.v, out.w, out.a, out.alpha):
            a[:] = 0.0
        return out


Trajectory = Move | Periodic | Hold
