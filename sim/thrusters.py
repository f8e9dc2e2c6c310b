"""ODIN's thrusters: configuration matrix, allocation, saturation and first-order lag.

Thruster i at ``r_i`` (body frame, m) pushing along the unit ``d_i`` with thrust ``T_i`` (N)
gives the body wrench at the body origin ``[d_i T_i; (r_i x d_i) T_i]`` (Fossen's thrust
configuration matrix), so ``tau_v = B T`` with ``B`` (6 x m). A wrench is allocated by the
damped pseudo-inverse ``T = B^T (B B^T + lambda^2 I)^-1 tau_v``, saturated at ``max_thrust``
(uniformly scaled, so the direction of the wrench is kept), and each thruster follows its
command with the lag ``tau_i T_i_dot + T_i = T_i,cmd``, discretized exactly at the plant step.
The allocation and the lags run in the compiled core (``cpp/sim.cpp``, ``_core.ThrusterLags``),
whose lags the backend steps with the plant (``_core.advance``); ``thrust``, ``command_thrust``
and ``wrench`` are views of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from uvmsd.model import _core


def configuration_matrix(thrusters: Sequence[Any]) -> np.ndarray:
    """``B`` (6 x m): column i = ``[d_i; r_i x d_i]`` (N, N m per N of thrust, body axes)."""
    B = np.zeros((6, len(thrusters)))
    for i, th in enumerate(thrusters):
        d = np.asarray(th.direction, float)
        d = d / np.linalg.norm(d)
        B[:3, i] = d
        B[3:, i] = np.cross(np.asarray(th.position, float), d)
    return B


def allocation_matrix(B: np.ndarray, damping: float = 1e-3) -> np.ndarray:
    """Damped pseudo-inverse ``B^T (B B^T + lambda^2 I)^-1`` (m x 6); ``damping`` = lambda."""
    rows = B.shape[0]
    return B.T @ np.linalg.inv(B @ B.T + damping**2 * np.eye(rows))


def lag_gain(dt: float, time_constant: np.ndarray) -> np.ndarray:
    """Per-step gain ``1 - exp(-dt / tau)`` of the exact first-order lag (1 when ``tau = 0``)."""
    tc = np.asarray(time_constant, float)
    out = np.ones_like(tc)
    pos = tc > 0
    out[pos] = 1.0 - np.exp(-dt / tc[pos])
    return out


class Thrusters:
    """The thruster set of a vehicle: ``command(tau_v)`` allocates, ``step()`` advances the lag
    by one plant step and returns the body wrench ``B T`` (N, N m, body axes at the origin)."""

    def __init__(self, thrusters: Sequence[Any], dt: float, damping: float = 1e-3):
        self.B = configuration_matrix(thrusters)
        self.B_pinv = allocation_matrix(self.B, damping)
        self.max_thrust = np.array([float(th.max_thrust) for th in thrusters])
        self.time_constant = np.array([float(th.time_constant) for th in thrusters])
        self.core = _core.ThrusterLags(self.B, self.B_pinv, self.max_thrust,
                                       lag_gain(dt, self.time_constant))
        self.thrust = self.core.thrust  # actual thrusts (N)
        self.command_thrust = self.core.command  # saturated commands (N)
        self.wrench = self.core.wrench
        self.saturated = False

    @property
    def count(self) -> int:
        """Number of thrusters."""
        return self.thrust.size

    def command(self, tau_v: np.ndarray) -> np.ndarray:
        """Allocate a body wrench (real-time; non-finite: zero thrust); returns the saturated
        thrust commands (N)."""
        self.saturated = self.core.allocate(np.asarray(tau_v, float))
        return self.command_thrust

    def safe(self) -> None:
        """Command zero thrust (the lag still runs down)."""
        self.command_thrust[:] = 0.0
        self.saturated = False
        self.core.idle = False

    def step(self) -> np.ndarray:
        """Advance the lags by one plant step; the resulting wrench (real-time). Idle (nothing
        done, zero wrench) once the command is zero and every ``|T_i| < 1e-9``."""
        self.core.step()
        return self.wrench
