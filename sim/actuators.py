"""Joint actuators of the simulated arm: torque limits, friction, encoders.

A joint drive applies ``tau = clip(tau_cmd, -tau_max, tau_max)`` (N m, the model's
``tau_max``); the link sees ``tau - tau_f(qdot)`` with the smooth friction

    tau_f(qdot) = b qdot + F_c tanh(qdot / v_s)                       (viscous + Coulomb)

(``b`` N m s/rad, ``F_c`` N m, ``v_s`` rad/s, the velocity over which Coulomb friction builds
up), applied by :class:`sim.plant.Plant` with its slope so that a small ``v_s`` stays stable.
The encoder quantizes ``q`` to ``2 pi / counts_per_rev`` and the drive estimates the velocity
as the first-order low-pass filtered backward difference of the quantized position between two
samples (one per ``read``, i.e. per control tick, as a drive reports over CAN). Nothing here is
random.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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


def saturate(tau: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Joint torque limit: ``clip(tau, -tau_max, tau_max)`` (N m); non-finite commands -> 0."""
    if not np.isfinite(tau).all():
        tau = np.where(np.isfinite(tau), tau, 0.0)
    return np.clip(tau, -tau_max, tau_max)


def quantize(q: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """Encoder reading of ``q`` (rad): the nearest multiple of ``2 pi / counts_per_rev``."""
    resolution = 2.0 * math.pi / counts_per_rev
    return np.round(q / resolution) * resolution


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
        self._omega_c = 2.0 * math.pi * velocity_cutoff_hz
        self.t = math.nan
        self.tau = np.zeros(n)
        self.q = np.zeros(n)
        self.qdot = np.zeros(n)

    def command(self, tau_cmd: np.ndarray) -> np.ndarray:
        """Apply a torque command (real-time): returns the saturated torque held (N m)."""
        self.tau[:] = saturate(np.asarray(tau_cmd, float), self.tau_max)
        return self.tau

    def safe(self) -> None:
        """Zero torque (the drives' safe state)."""
        self.tau[:] = 0.0

    def reset(self, q: np.ndarray, t: float = math.nan) -> None:
        """Start the encoders at ``q`` (rad), time ``t`` (s), with zero velocity estimate."""
        self.q[:] = quantize(np.asarray(q, float), self.counts_per_rev)
        self.qdot[:] = 0.0
        self.t = float(t)

    def sample(self, q_true: np.ndarray, t: float) -> None:
        """One encoder sample of the true ``q`` (rad) at time ``t`` (s) (real-time)."""
        dt = t - self.t
        if not dt > 0.0:  # first sample, or no time elapsed
            if math.isnan(self.t):
                self.reset(q_true, t)
            return
        q = quantize(q_true, self.counts_per_rev)
        alpha = 1.0 - math.exp(-self._omega_c * dt)  # exact first-order low-pass over dt
        self.qdot += alpha * ((q - self.q) / dt - self.qdot)
        self.q[:] = q
        self.t = t
