"""Vehicle sensing as an ArduSub autopilot reports it, and joint sensing per control tick.

The autopilot samples the true state at fixed rates (default ATTITUDE + angular rate 20 Hz,
LOCAL_POSITION_NED + velocity 10 Hz), adds Gaussian noise and delivers each message after a
latency (default 30 ms). A message's stamp is its measurement time, not its arrival: the
controller sees ``t - stamp >= latency``. Noise (1 sigma): position 3 mm, attitude 3 mrad,
linear velocity 0.01 m/s (body axes), angular rate 5 mrad/s.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from uvmsd.backend import VehicleMeasurement
from uvmsd.control.linalg import wrap_angle


@dataclass(frozen=True)
class SensorSpec:
    """Rates (Hz), latency (s) and noise sigmas (m, rad, m/s, rad/s) of the vehicle sensing."""

    attitude_rate_hz: float = 20.0
    position_rate_hz: float = 10.0
    latency_s: float = 0.03
    sigma_position: float = 0.003
    sigma_attitude: float = 0.003
    sigma_velocity: float = 0.01
    sigma_rate: float = 0.005


class VehicleSensors:
    """Samples, noise and delivery of the vehicle messages (seeded by ``rng``).

    Call :meth:`sample` after every plant step with the plant time and the true state (it only
    reads the state when a message is due: pass callables), and :meth:`deliver` from ``read``.
    """

    def __init__(self, spec: SensorSpec, rng: np.random.Generator):
        self.spec = spec
        self._rng = rng
        self._att_period = 1.0 / spec.attitude_rate_hz
        self._pos_period = 1.0 / spec.position_rate_hz
        self._next_att = 0.0
        self._next_pos = 0.0
        self._queue: deque[tuple[float, str, float, np.ndarray, np.ndarray]] = deque()
        self.measurement = VehicleMeasurement()

    def reset(self, t: float) -> None:
        """Start sampling at ``t`` (s): first messages measured at ``t``, nothing delivered."""
        self._next_att = self._next_pos = float(t)
        self._queue.clear()
        self.measurement = VehicleMeasurement()

    @property
    def next_due(self) -> float:
        """Plant time (s) at which the next message is to be measured."""
        return min(self._next_att, self._next_pos)

    def due(self, t: float) -> bool:
        """True when a message is to be measured at plant time ``t`` (real-time)."""
        eps = 1e-9
        return t + eps >= self._next_att or t + eps >= self._next_pos

    def sample(self, t: float, eta: np.ndarray, nu: np.ndarray) -> None:
        """Measure the messages due at ``t`` from the true ``eta``, ``nu`` (real-time)."""
        eps, s, rng = 1e-9, self.spec, self._rng
        arrival = t + s.latency_s
        if t + eps >= self._next_att:
            att = wrap_angle(eta[3:] + rng.normal(0.0, s.sigma_attitude, 3))
            rate = nu[3:] + rng.normal(0.0, s.sigma_rate, 3)
            self._queue.append((arrival, "attitude", t, att, rate))
            self._next_att = self._next(t, self._next_att, self._att_period)
        if t + eps >= self._next_pos:
            pos = eta[:3] + rng.normal(0.0, s.sigma_position, 3)
            vel = nu[:3] + rng.normal(0.0, s.sigma_velocity, 3)
            self._queue.append((arrival, "position", t, pos, vel))
            self._next_pos = self._next(t, self._next_pos, self._pos_period)

    @staticmethod
    def _next(t: float, due: float, period: float) -> float:
        """The first sample time after ``t`` on the grid ``due + k period`` (late samples are
        skipped, not bunched)."""
        return due + period * (1 + math.floor((t - due) / period + 1e-9))

    def deliver(self, t: float) -> VehicleMeasurement:
        """Apply every message arrived by ``t`` and return the latest measurement (real-time)."""
        m, q = self.measurement, self._queue
        while q and q[0][0] <= t + 1e-9:
            _, kind, stamp, a, b = q.popleft()
            if kind == "attitude":
                m.eta[3:] = a
                m.nu[3:] = b
                m.attitude_stamp = stamp
            else:
                m.eta[:3] = a
                m.nu[:3] = b
                m.position_stamp = stamp
        return m
