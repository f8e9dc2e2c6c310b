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
Non-finite measurements are ignored and counted in ``rejected``. The prediction and the
correction are the compiled core's (``cpp/estimator.cpp``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from uvmsd.backend import VehicleMeasurement
from uvmsd.model import ModelData, _core

from .settings import ControlSettings
from .types import StateEstimate

Mode = Literal["hold", "constant_velocity", "model"]
MODES = ("hold", "constant_velocity", "model")
_NONE = np.zeros(0)


class VehicleEstimator:
    """Holds or predicts ``eta`` (NED, Euler ZYX) and ``nu`` (body) between vehicle messages.

    Real-time: :meth:`update` runs every fast tick and never raises for finite inputs.
    ``core`` is the compiled estimator; ``eta``, ``nu``, ``nu_dot`` are views of its state.
    """

    def __init__(self, mode: Mode = "constant_velocity", blend: float = 1.0,
                 max_prediction: float = 0.5):
        if mode not in MODES:
            raise ValueError(f"mode: expected hold, constant_velocity or model, found {mode!r}")
        if not 0.0 < blend <= 1.0:
            raise ValueError(f"blend: expected (0, 1], found {blend}")
        self.mode = mode
        self.blend = float(blend)
        self.max_prediction = float(max_prediction)
        self.core = _core.Estimator(MODES.index(mode), self.blend, self.max_prediction)
        self.eta, self.nu, self.nu_dot = self.core.eta, self.core.nu, self.core.nu_dot

    @classmethod
    def from_settings(cls, settings: ControlSettings) -> VehicleEstimator:
        """The estimator that ``settings`` (``vehicle_prediction`` and friends) describe."""
        return cls(settings.vehicle_prediction, settings.prediction_blend, settings.max_prediction)

    def reset(self) -> None:
        """Forget everything: zero state, no message seen."""
        self.core.reset()

    @property
    def t(self) -> float:
        """The time the estimate is at (s; nan before the first update)."""
        return self.core.t

    @property
    def attitude_stamp(self) -> float:
        return self.core.attitude_stamp

    @property
    def position_stamp(self) -> float:
        return self.core.position_stamp

    @property
    def rejected(self) -> int:
        """Non-finite measurements ignored since :meth:`reset`."""
        return self.core.rejected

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
        acceleration (``ControlOutput.u``) and vehicle wrench, used by ``model`` mode only
        (Eq. 51).
        """
        core = self.core
        core.update(t, vehicle.eta, vehicle.nu, vehicle.attitude_stamp, vehicle.position_stamp,
                    None if data is None or q_ddot is None else data.core,
                    _NONE if q_ddot is None else q_ddot, _NONE if tau_v is None else tau_v)
        return estimate(core, q, qdot, joint_age, self.mode == "model")


def estimate(core: _core.Estimator, q: np.ndarray, qdot: np.ndarray, joint_age: float,
             with_nu_dot: bool) -> StateEstimate:
    """The :class:`StateEstimate` of the compiled estimator's state (copies)."""
    att, pos = core.attitude_age, core.position_age
    return StateEstimate(
        eta=core.eta.copy(), nu=core.nu.copy(), q=q, qdot=qdot,
        vehicle_age=max(att, pos), joint_age=joint_age, attitude_age=att, position_age=pos,
        nu_dot=core.nu_dot.copy() if with_nu_dot else None,
    )
