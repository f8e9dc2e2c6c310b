"""The vehicle state between vehicle messages (docs/daemon.md).

Attitude (roll, pitch, yaw and the body rates ``p q r``, ~20 Hz) and position (NED ``x y z``
and the body velocity ``u v w``, ~10 Hz) arrive as separate messages with their own stamps,
both in the past. Between them the estimate is, per ``mode``:

- ``hold``: the last measurement;
- ``constant_velocity``: ``eta`` advanced with ``nu`` held (Eq. 1, ``eta_dot = J_v(eta) nu``);
- ``model``: ``nu`` advanced with ``nu_dot = -M11^-1 (M12 q_ddot + h1 - tau_v)`` (Eq. 51)
  from the previous tick's evaluated model and commanded ``q_ddot``, then ``eta`` as above.

At each new message the measurement is predicted forward from its stamp to now with the same
model (``hold``: taken as is) and blended into the estimate with gain ``blend`` (1 = reset to
it). Extrapolation stops ``max_prediction`` seconds after the newest message (then holds).
Non-finite measurements are ignored and counted in ``rejected``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from uvmsd.backend import VehicleMeasurement
from uvmsd.model import ModelData
from uvmsd.model.kinematics import J_v, euler_rate_matrix, rotation_rpy

from .laws import nu_dot_eq51
from .linalg import wrap_angle
from .settings import ControlSettings
from .types import StateEstimate

Mode = Literal["hold", "constant_velocity", "model"]
_INF = float("inf")


class VehicleEstimator:
    """Holds or predicts ``eta`` (NED, Euler ZYX) and ``nu`` (body) between vehicle messages.

    Real-time: :meth:`update` runs every fast tick and never raises for finite inputs.
    """

    def __init__(self, mode: Mode = "constant_velocity", blend: float = 1.0,
                 max_prediction: float = 0.5):
        if mode not in ("hold", "constant_velocity", "model"):
            raise ValueError(f"mode: expected hold, constant_velocity or model, found {mode!r}")
        if not 0.0 < blend <= 1.0:
            raise ValueError(f"blend: expected (0, 1], found {blend}")
        self.mode = mode
        self.blend = float(blend)
        self.max_prediction = float(max_prediction)
        self.eta = np.zeros(6)
        self.nu = np.zeros(6)
        self.nu_dot = np.zeros(6)
        self.reset()

    @classmethod
    def from_settings(cls, settings: ControlSettings) -> VehicleEstimator:
        """The estimator that ``settings`` (``vehicle_prediction`` and friends) describe."""
        return cls(settings.vehicle_prediction, settings.prediction_blend, settings.max_prediction)

    def reset(self) -> None:
        """Forget everything: zero state, no message seen."""
        self.eta[:] = 0.0
        self.nu[:] = 0.0
        self.nu_dot[:] = 0.0
        self.t = math.nan
        self.attitude_stamp = -_INF
        self.position_stamp = -_INF
        self.rejected = 0

    def update(
        self,
        t: float,
        vehicle: VehicleMeasurement,
        q: np.ndarray,
        qdot: np.ndarray,
        joint_age: float = 0.0,
        data: ModelData | None = None,
        q_ddot: np.ndarray | None = None,
        tau_v: np.ndarray | None = None,
    ) -> StateEstimate:
        """Advance to time ``t`` (s, the backend clock of the stamps), fold in new messages and
        return the estimate (real-time).

        ``data``/``q_ddot``/``tau_v``: the previous tick's evaluated model, commanded joint
        acceleration (``ControlOutput.u``) and vehicle wrench, used by ``model`` mode only.
        """
        if self.mode == "model" and data is not None and q_ddot is not None:
            M11_inv_tau_v = None if tau_v is None else np.linalg.solve(data.M11, tau_v)
            self.nu_dot[:] = nu_dot_eq51(data, q_ddot, M11_inv_tau_v)
        else:
            self.nu_dot[:] = 0.0
        if math.isnan(self.t):
            self.t = t
        newest = max(self.attitude_stamp, self.position_stamp)
        self._predict(min(t, newest + self.max_prediction) - self.t)
        self.t = max(self.t, t)
        self._correct(t, vehicle)
        att_age = t - self.attitude_stamp
        pos_age = t - self.position_stamp
        return StateEstimate(
            eta=self.eta.copy(),
            nu=self.nu.copy(),
            q=q,
            qdot=qdot,
            vehicle_age=max(att_age, pos_age),
            joint_age=joint_age,
            attitude_age=att_age,
            position_age=pos_age,
            nu_dot=self.nu_dot.copy() if self.mode == "model" else None,
        )

    def _predict(self, dt: float) -> None:
        """Advance the estimate by ``dt`` (semi-implicit Euler: ``nu`` first, then ``eta``)."""
        if self.mode == "hold" or dt <= 0.0:
            return
        if self.mode == "model":
            self.nu += self.nu_dot * dt
        self.eta += (J_v(self.eta) @ self.nu) * dt
        self.eta[3:] = wrap_angle(self.eta[3:])

    def _correct(self, t: float, vehicle: VehicleMeasurement) -> None:
        k = self.blend
        stamp = vehicle.attitude_stamp
        if math.isfinite(stamp) and stamp > self.attitude_stamp:
            angles, rates = vehicle.eta[3:], vehicle.nu[3:]
            if np.isfinite(angles).all() and np.isfinite(rates).all():
                self.attitude_stamp = stamp
                age = self._age(t, stamp)
                rates_now = rates + self.nu_dot[3:] * age
                angles_now = angles + euler_rate_matrix(angles[0], angles[1]) @ (
                    0.5 * (rates + rates_now) * age
                )
                self.eta[3:] = wrap_angle(self.eta[3:] + k * wrap_angle(angles_now - self.eta[3:]))
                self.nu[3:] += k * (rates_now - self.nu[3:])
            else:
                self.rejected += 1
        stamp = vehicle.position_stamp
        if math.isfinite(stamp) and stamp > self.position_stamp:
            position, velocity = vehicle.eta[:3], vehicle.nu[:3]
            if np.isfinite(position).all() and np.isfinite(velocity).all():
                self.position_stamp = stamp
                age = self._age(t, stamp)
                velocity_now = velocity + self.nu_dot[:3] * age
                R = rotation_rpy(self.eta[3], self.eta[4], self.eta[5])
                position_now = position + R @ (0.5 * (velocity + velocity_now) * age)
                self.eta[:3] += k * (position_now - self.eta[:3])
                self.nu[:3] += k * (velocity_now - self.nu[:3])
            else:
                self.rejected += 1

    def _age(self, t: float, stamp: float) -> float:
        """How far to predict a measurement stamped ``stamp`` forward (s); 0 in ``hold``."""
        if self.mode == "hold":
            return 0.0
        return min(max(t - stamp, 0.0), self.max_prediction)
