"""Values that pass between the estimator, the reference generator and the controllers."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ToolReference:
    """Desired tool motion in the inertial frame (NED): position ``p`` (m), orientation ``R``
    (NED <- tool), linear/angular velocity ``v``/``w`` and accelerations ``a``/``alpha``
    (Eq. 62's ``(p_e)_d``, ``(p_e_dot)_d``, ``(p_e_ddot)_d``)."""

    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class StateEstimate:
    """The state a controller uses: ``eta``, ``nu`` (vehicle, held or predicted between
    vehicle messages), ``q``, ``qdot``; ``vehicle_age`` and ``joint_age`` (s) say how old the
    underlying measurements are (``vehicle_age`` the older of ``attitude_age`` and
    ``position_age``); ``nu_dot`` (body axes) is the estimator's vehicle acceleration when it
    predicts one (``vehicle_prediction: model``), else ``None``."""

    eta: np.ndarray
    nu: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    vehicle_age: float = 0.0
    joint_age: float = 0.0
    attitude_age: float = 0.0
    position_age: float = 0.0
    nu_dot: np.ndarray | None = None


@dataclass
class ControlOutput:
    """One fast tick's result: ``tau_m`` (N m, within limits), ``tau_v`` (vehicle wrench of
    Eq. 48, ``None`` when passive), the parts of ``u`` (Eq. 59, rad/s^2) and saturation flags.

    ``u`` is the joint acceleration the model predicts for the torque sent (Eq. 56): equal to
    ``u_fast + u_slow`` unless the soft joint limits (``joint_limited``) or the torque limit
    (``torque_saturated``) changed it; ``saturated`` is either of the two. ``fault``: a
    non-finite input or numerical failure gave the safe output (zero torque).
    ``u_slow_active``: the authority gate (Eq. 57's margin) has ``u_slow`` on.
    """

    tau_m: np.ndarray
    tau_v: np.ndarray | None
    u_fast: np.ndarray
    u_slow: np.ndarray
    saturated: bool = False
    u_slow_saturated: bool = False
    u: np.ndarray | None = None
    torque_saturated: bool = False
    joint_limited: bool = False
    fault: bool = False
    u_slow_active: bool = False
