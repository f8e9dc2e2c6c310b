"""Joint actuators of the simulated arm: torque limits, friction, encoders.

A joint drive applies ``tau = clip(tau_cmd, -tau_max, tau_max)`` (N m, the model's
``tau_max``); the link sees ``tau - tau_f(qdot)`` with the smooth friction

    tau_f(qdot) = b qdot + F_c tanh(qdot / v_s)                       (viscous + Coulomb)

(``b`` N m s/rad, ``F_c`` N m, ``v_s`` rad/s, the velocity over which Coulomb friction builds
up), applied by :class:`sim.plant.Plant` with its slope so that a small ``v_s`` stays stable.
The encoder quantizes ``q`` to ``2 pi / counts_per_rev`` and the drive estimates the velocity
as the first-order low-pass filtered backward difference of the quantized position between two
samples (one per ``read``, i.e. per control tick, as a drive reports over CAN), in the compiled
core (``cpp/sim.cpp``, ``_core.Encoders``). Nothing here is random.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uvmsd.model import _core


@dataclass(frozen=True)
class JointFriction:
    """Viscous ``b`` (N m s/rad) and Coulomb ``F_c`` (N m) friction per joint, smoothed over
    ``v_s`` (rad/s)."""

    viscous: np.ndarray
    coulomb: np.ndarray
    smoothing_velocity: float = 0.01

    def torque(self, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Friction torque ``tau_f(qdot)`` (N m, opposing ``qdot``) and its slope
        ``d tau_f / d qdot`` (N m s/rad)."""
        th = np.tanh(qdot / self.smoothing_velocity)
        torque = self.viscous * qdot + self.coulomb * th
        slope = self.viscous + self.coulomb / self.smoothing_velocity * (1.0 - th * th)
        return torque, slope


class JointActuators:
    """The arm's drives: the applied torque and the encoder-based measurement.

    ``command`` saturates and holds the torque (what the drive applies, also echoed as the
    measured torque); ``sample`` takes the true ``q`` at time ``t`` and updates the quantized
    position and the filtered velocity (cut-off ``velocity_cutoff_hz``).
    """

    def __init__(
        self,
        tau_max: np.ndarray,
        counts_per_rev: int = 2**16,
        velocity_cutoff_hz: float = 100.0,
    ):
        self.tau_max = np.asarray(tau_max, float)
        n = self.tau_max.size
        self.counts_per_rev = int(counts_per_rev)
        self._encoders = _core.Encoders(n, self.counts_per_rev, 2.0 * math.pi * velocity_cutoff_hz)
        self.tau = np.zeros(n)
        self.q = self._encoders.q  # views of the encoders' state
        self.qdot = self._encoders.qdot

    @property
    def t(self) -> float:
        """Time (s) of the last encoder sample (NaN before the first)."""
        return self._encoders.t

    def command(self, tau_cmd: np.ndarray) -> np.ndarray:
        """Apply a torque command (real-time): returns the torque held (N m), clipped to
        ``tau_max``, non-finite entries 0 (the daemon's own clamp, ``_core.clamp_torque``)."""
        _core.clamp_torque(np.asarray(tau_cmd, float), self.tau_max, self.tau)
        return self.tau

    def safe(self) -> None:
        """Zero torque (the drives' safe state)."""
        self.tau[:] = 0.0

    def reset(self, q: np.ndarray, t: float = math.nan) -> None:
        """Start the encoders at ``q`` (rad), time ``t`` (s), with zero velocity estimate."""
        self._encoders.reset(np.ascontiguousarray(q, float), float(t))

    def sample(self, q_true: np.ndarray, t: float) -> None:
        """One encoder sample of the true ``q`` (rad) at time ``t`` (s) (real-time): the first
        (or one with no time elapsed since the last) only starts the encoders."""
        self._encoders.sample(q_true, t)
