"""The one interface every plant implements: the simulated ODIN and the MAVLink + CAN hardware.

Lifecycle as in ros2_control: ``configure`` -> ``activate`` -> ``read``/``write`` each tick ->
``deactivate`` -> ``shutdown``. ``read`` and ``write`` are real-time: they do not block and do not
raise; a failure shows in the returned values (stale stamps, ``ok = False``). Commands are
refused unless the backend is active. ``shutdown`` is safe to call twice.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np


@dataclass
class VehicleMeasurement:
    """Latest vehicle state as measured. ``eta`` NED/Euler ZYX (m, rad), ``nu`` body-fixed.

    ``attitude_stamp`` (roll, pitch, yaw, angular rate) and ``position_stamp`` (x, y, z, linear
    velocity) are the times (s, backend clock) of the messages they came from; ``nan`` = never.
    ``resets`` counts the discontinuities of the vehicle's own estimate the backend has seen
    (an autopilot reboot, an EKF reset accepted as a persistent jump): the daemon re-anchors
    the tool reference when it changes.
    """

    eta: np.ndarray = field(default_factory=lambda: np.zeros(6))
    nu: np.ndarray = field(default_factory=lambda: np.zeros(6))
    attitude_stamp: float = float("nan")
    position_stamp: float = float("nan")
    resets: int = 0


@dataclass
class JointMeasurement:
    """Latest joint state: ``q`` (rad, the DH joint variables), ``qdot`` (rad/s), ``tau``
    (N m, measured or echoed), ``stamp`` (s) per joint (``nan`` = never)."""

    q: np.ndarray
    qdot: np.ndarray
    tau: np.ndarray
    stamp: np.ndarray


@dataclass
class Measurements:
    """What ``Backend.read`` returns each tick (arrays are owned by the backend: copy to keep)."""

    t: float
    vehicle: VehicleMeasurement
    joints: JointMeasurement


@dataclass
class Command:
    """What ``Backend.write`` sends: joint torques ``tau_m`` (N m) and, only when the vehicle
    P controller (Eq. 48) is on, the body wrench ``tau_v`` (N, N m, body axes); ``None`` =
    passive vehicle, nothing is sent to the thrusters."""

    tau_m: np.ndarray
    tau_v: np.ndarray | None = None


class Lifecycle(Enum):
    """Backend lifecycle states."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


class Backend(ABC):
    """A plant the control loop talks to. Subclasses implement the ``_on_*`` hooks."""

    def __init__(self) -> None:
        self.state = Lifecycle.UNCONFIGURED

    def configure(self) -> None:
        """Open connections, allocate; not real-time."""
        if self.state is Lifecycle.UNCONFIGURED:
            self._on_configure()
            self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Start accepting commands (e.g. CAN motor mode on); not real-time."""
        self.configure()
        if self.state is Lifecycle.INACTIVE:
            self._on_activate()
            self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """Stop accepting commands after sending the safe command; not real-time."""
        if self.state is Lifecycle.ACTIVE:
            self._on_deactivate()
            self.state = Lifecycle.INACTIVE

    def shutdown(self) -> None:
        """Deactivate and release everything; safe to call twice."""
        if self.state is Lifecycle.FINALIZED:
            return
        self.deactivate()
        if self.state is Lifecycle.INACTIVE:
            self._on_shutdown()
        self.state = Lifecycle.FINALIZED

    def __enter__(self) -> Backend:
        self.activate()
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def write(self, t: float, dt: float, command: Command) -> bool:
        """Send a command (real-time). Returns False, sending nothing, unless active."""
        if self.state is not Lifecycle.ACTIVE:
            return False
        return self._write(t, dt, command)

    def stats(self) -> dict[str, Any]:
        """Counters of the backend's drivers (not real-time); none by default."""
        return {}

    def prepare(self, t: float) -> None:  # noqa: B027 - optional hook
        """Work that can be done before the tick at time ``t`` (s), called by the loop as it
        wakes for that tick, before its last spin to the deadline (real-time): nothing for
        real hardware, which moves on by itself between ticks."""

    @abstractmethod
    def read(self, t: float, dt: float) -> Measurements:
        """Latest measurements at time ``t`` (real-time, never blocks)."""

    @abstractmethod
    def _write(self, t: float, dt: float, command: Command) -> bool: ...

    def _on_configure(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_activate(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_deactivate(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_shutdown(self) -> None:  # noqa: B027 - optional hook
        pass
