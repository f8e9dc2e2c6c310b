"""The real plant behind the Backend interface: the vehicle over MAVLink, the joints over CAN.

``HardwareBackend.from_config(cfg)`` is the entry point (``backend.kind: hardware``). Lifecycle
(not real-time): ``configure`` opens the MAVLink connection and the CAN buses (a bus that cannot
be opened raises :class:`~uvmsd.errors.DriverError`); ``activate`` enters motor mode on every
joint and waits up to ``backend.can.startup_timeout_s`` for their replies (silent joints are
logged; their stamps stay ``nan``, which the daemon turns into a fault); ``deactivate`` sends
zero torque and exits motor mode, and a neutral MANUAL_CONTROL if the vehicle was commanded;
``shutdown`` closes everything (safe twice).

Real-time: ``read(t, dt)`` copies the latest state the receive threads hold; ``write`` sends one
torque command per joint and, only when ``Command.tau_v`` is not ``None`` (vehicle P controller
on), MANUAL_CONTROL at ``manual_control_rate_hz``. When ``tau_v`` returns to ``None`` one
neutral MANUAL_CONTROL is sent (ArduSub would otherwise hold the last input until its
pilot-input failsafe, FS_PILOT_TIMEOUT), then nothing.

Clock: stamps are the receive threads' ``time.monotonic()`` values moved onto the caller's
clock by ``t - time.monotonic()`` at each ``read`` (the caller's ``t`` is any clock running at
real-time rate, e.g. the loop's monotonic time since start).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

from uvmsd.backend import (
    Backend,
    Command,
    JointMeasurement,
    Lifecycle,
    Measurements,
    VehicleMeasurement,
)

from .can import CanJoints, check_bus_load
from .mavlink import MavlinkLink

log = logging.getLogger(__name__)


class HardwareBackend(Backend):
    """MAVLink vehicle + MIT-mode CAN joints (see the module docstring)."""

    def __init__(self, cfg: Any, mavlink: MavlinkLink | None = None,
                 joints: CanJoints | None = None):
        super().__init__()
        self.cfg = cfg
        env = cfg.environment
        self.mavlink = mavlink or MavlinkLink(cfg.backend.mavlink, env.water_density,
                                              env.gravity)
        self.joints = joints or CanJoints(cfg.backend.can)
        n = self.joints.n
        self._vehicle = VehicleMeasurement()
        self._joint_meas = JointMeasurement(np.zeros(n), np.zeros(n), np.zeros(n),
                                            np.full(n, math.nan))
        self._vehicle_commanded = False
        self.silent_joints: list[int] = []

    @classmethod
    def from_config(cls, cfg: Any) -> HardwareBackend:
        """Build from a :class:`uvmsd.config.Config` (``backend.mavlink``, ``backend.can``);
        refuses (ConfigError) a CAN configuration that loads a bus above 90 % at
        ``loop.fast_rate_hz``, warns above 70 %. Opens nothing yet."""
        check_bus_load(cfg.backend.can, cfg.loop.fast_rate_hz)
        return cls(cfg)

    # ------------------------------------------------------------------ lifecycle hooks

    def _on_configure(self) -> None:
        self.mavlink.open()
        try:
            self.joints.open()
        except Exception:
            self.mavlink.close()
            raise

    def _on_activate(self) -> None:
        self.silent_joints = self.joints.start(self.cfg.backend.can.startup_timeout_s)
        if self.silent_joints:
            names = [self.cfg.manipulator.links[i].name for i in self.silent_joints]
            log.warning("CAN: no reply from joints %s after entering motor mode", names)

    def _on_deactivate(self) -> None:
        if self._vehicle_commanded:
            self.mavlink.send_neutral()
            self._vehicle_commanded = False
        self.joints.stop()

    def _on_shutdown(self) -> None:
        self.joints.close()
        self.mavlink.close()

    # ------------------------------------------------------------------ real-time path

    def read(self, t: float, dt: float) -> Measurements:
        """The latest vehicle and joint state, stamps on the caller's clock (real-time)."""
        v, j = self._vehicle, self._joint_meas
        if self.state is not Lifecycle.UNCONFIGURED and self.state is not Lifecycle.FINALIZED:
            offset = float(t) - time.monotonic()
            att, pos = self.mavlink.copy_state(v.eta, v.nu)
            v.attitude_stamp = att + offset
            v.position_stamp = pos + offset
            v.resets = self.mavlink.resets
            self.joints.copy_state(j.q, j.qdot, j.tau, j.stamp)
            j.stamp += offset
        return Measurements(float(t), v, j)

    def _write(self, t: float, dt: float, command: Command) -> bool:
        tau_m = np.asarray(command.tau_m, float)
        if tau_m.shape != (self.joints.n,):
            return False
        ok = self.joints.send_torques(tau_m)
        if command.tau_v is not None:
            self.mavlink.send_wrench(command.tau_v, time.monotonic())
            self._vehicle_commanded = True
        elif self._vehicle_commanded:
            self.mavlink.send_neutral()
            self._vehicle_commanded = False
        return ok

    # ------------------------------------------------------------------ status (not RT)

    def stats(self) -> dict[str, Any]:
        """Driver counters: ``{"mavlink": {...}, "can": {...}}`` (not real-time)."""
        return {"mavlink": self.mavlink.stats(), "can": self.joints.stats()}
