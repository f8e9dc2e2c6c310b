"""The configuration schema (docs/config.md): one frozen dataclass per YAML section.

Frames and units follow docs/conventions.md: SI, radians, body frame FRD at the vehicle origin, NED
inertial frame, standard DH for the arm. Adding a section = writing a ``@section`` class here
and a field for it in its parent.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np

from uvmsd.config.engine import Issue, Section, array, param, section
from uvmsd.config.joints import joint_angle_issues
from uvmsd.config.loop import LoopConfig
from uvmsd.config.postures import posture_issues
from uvmsd.config.telemetry import TelemetryConfig
from uvmsd.control.settings import ControlSettings

# ---------------------------------------------------------------- value checks


def _spd_inertia(I: np.ndarray) -> tuple[str, str] | None:
    """Symmetric positive definite, principal moments obey I1 + I2 >= I3 (a real body)."""
    problem = _symmetric(I)
    if problem:
        return problem
    moments = np.linalg.eigvalsh(I)
    tol = 1e-6 * max(abs(moments).max(), 1e-12)
    if moments[0] <= 0.0:
        return "a symmetric positive definite matrix", f"principal moments {_fmt(moments)}"
    if moments[0] + moments[1] < moments[2] - tol:
        return (
            "principal moments obeying the triangle inequality I1 + I2 >= I3",
            f"principal moments {_fmt(moments)}",
        )
    return None


def _psd(A: np.ndarray) -> tuple[str, str] | None:
    """Symmetric positive semi-definite (added mass)."""
    problem = _symmetric(A)
    if problem:
        return problem
    eig = np.linalg.eigvalsh(A)
    if eig[0] < -1e-6 * max(abs(eig).max(), 1e-12):
        return "a symmetric positive semi-definite matrix", f"eigenvalues {_fmt(eig)}"
    return None


def _symmetric(A: np.ndarray) -> tuple[str, str] | None:
    asym = abs(A - A.T).max()
    if asym > 1e-6 * max(abs(A).max(), 1e-12):
        return "a symmetric matrix", f"an asymmetry of {asym:.3g}"
    return None


def _nonzero(v: np.ndarray) -> tuple[str, str] | None:
    return None if np.linalg.norm(v) > 1e-9 else ("a nonzero vector", _fmt(v))


def _increasing(r: np.ndarray) -> tuple[str, str] | None:
    return None if r[0] < r[1] else ("[min, max] with min < max", _fmt(r))


def _range(lo: float, hi: float, unit: str) -> Any:
    """A ``[min, max]`` field, default ``[lo, hi]``."""
    return array(2, default=(lo, hi), check=_increasing, unit=unit, form="[min, max]")


_MAVLINK_URL = re.compile(r"(udpin|udpout|udp|udpbcast|tcp|tcpin):[^:\s]*:(\d{1,5})|"
                          r"(/dev/\S+|COM\d+)(,\d+)?")


def _mavlink_url(url: str) -> tuple[str, str] | None:
    """A pymavlink connection string: ``KIND:HOST:PORT`` (udpin, udpout, udp, udpbcast, tcp,
    tcpin) or a serial device (``/dev/ttyACM0[,BAUD]``)."""
    m = _MAVLINK_URL.fullmatch(url)
    if m is not None and (m.group(2) is None or int(m.group(2)) <= 65535):
        return None
    return ("udpin|udpout|udp|udpbcast|tcp|tcpin:HOST:PORT or a serial device /dev/...[,BAUD]",
            repr(url))


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


# ---------------------------------------------------------------- plant


@section
class Environment(Section):
    """Water and gravity."""

    gravity: float = param(9.81, gt=0, unit="m/s^2")
    water_density: float = param(1025.0, gt=0, unit="kg/m^3")
    current: np.ndarray = array(3, default=0.0, unit="m/s", doc="ocean current, inertial NED")


@section
class Body(Section):
    """Rigid body with hydrostatics and hydrodynamics (docs/conventions.md), in its own frame.

    Inertia is about the centre of gravity; added mass and damping are at the centre of
    buoyancy, body axes. Damping wrench: ``(D_lin + D_quad * |v|) * v`` elementwise.
    """

    mass: float = param(gt=0, unit="kg")
    center_of_gravity: np.ndarray = array(3, default=0.0, unit="m")
    inertia: np.ndarray = array(
        3, 3, diagonal=True, check=_spd_inertia, unit="kg m^2", doc="about the CG, body axes"
    )
    # a hydrostatic key: absent = no buoyancy (docs/config.md), but a volume written must be > 0
    volume: float = param(0.0, gt=0, unit="m^3", doc="displaced volume (default: none)")
    center_of_buoyancy: np.ndarray = array(3, default=0.0, unit="m")
    added_mass: np.ndarray = array(
        6, 6, default=0.0, diagonal=True, check=_psd, doc="M_A at the CB, [linear; angular]"
    )
    linear_damping: np.ndarray = array(6, default=0.0, ge=0, doc="N/(m/s), N m/(rad/s)")
    quadratic_damping: np.ndarray = array(6, default=0.0, ge=0, doc="N/(m/s)^2, N m/(rad/s)^2")


@section
class Thruster(Section):
    """A fixed thruster: force ``direction * thrust`` at ``position`` (body frame)."""

    position: np.ndarray = array(3, unit="m")
    direction: np.ndarray = array(3, check=_nonzero, doc="stored as a unit vector")
    max_thrust: float = param(gt=0, unit="N")
    time_constant: float = param(0.2, ge=0, unit="s", doc="first-order thrust lag")

    def __post_init__(self) -> None:
        super().__post_init__()
        norm = np.linalg.norm(self.direction)
        if norm > 0:
            unit = self.direction / norm
            unit.setflags(write=False)
            object.__setattr__(self, "direction", unit)


@section
class Vehicle(Body):
    """The vehicle body; its frame is the body frame B (FRD)."""

    thrusters: tuple[Thruster, ...] = param(())


@section
class Pose(Section):
    """A rigid transform: translation ``xyz`` then ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""

    xyz: np.ndarray = array(3, default=0.0, unit="m")
    rpy: np.ndarray = array(3, default=0.0, unit="rad", doc="roll, pitch, yaw (ZYX)")

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation matrix, parent <- child."""
        (cr, cp, cy), (sr, sp, sy) = np.cos(self.rpy), np.sin(self.rpy)
        return np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )

    @property
    def homogeneous(self) -> np.ndarray:
        """4x4 homogeneous transform, parent <- child."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.xyz
        return T


@section
class DH(Section):
    """Standard DH row: ``T_{i-1,i} = Rz(q_i + theta_offset) Tz(d) Tx(a) Rx(alpha)``."""

    a: float = param(0.0, unit="m")
    alpha: float = param(0.0, unit="rad")
    d: float = param(0.0, unit="m")
    theta_offset: float = param(0.0, unit="rad")


@section
class JointLimits(Section):
    """Limits of a revolute joint (DH variable ``q_i``)."""

    min: float = param(-math.pi, unit="rad")
    max: float = param(math.pi, unit="rad")
    max_velocity: float = param(2.0, gt=0, unit="rad/s")
    max_torque: float = param(20.0, gt=0, unit="N m")

    def validate(self) -> Iterator[Issue]:
        if self.min >= self.max:
            yield Issue(("max",), f"a number > min ({self.min:g})", f"{self.max:g}")


@section
class Link(Body):
    """One manipulator link, moved by joint i; body quantities in DH frame i."""

    name: str = param("", doc="default joint{i+1}")
    dh: DH = param()
    joint: JointLimits = param(factory=JointLimits)


@section
class Manipulator(Section):
    """A serial revolute arm, base to tip."""

    mount: Pose = param(factory=Pose, doc="^B T_0: DH frame 0 in the body frame")
    links: tuple[Link, ...] = param(min_items=1)
    end_effector: Pose = param(factory=Pose, doc="tool frame in the last DH frame")

    def __post_init__(self) -> None:
        super().__post_init__()
        named = tuple(
            link if link.name else dataclasses.replace(link, name=f"joint{i + 1}")
            for i, link in enumerate(self.links)
        )
        object.__setattr__(self, "links", named)

    def validate(self) -> Iterator[Issue]:
        first: dict[str, int] = {}
        for i, link in enumerate(self.links):
            if link.name in first:
                again = f"{link.name!r} (as links[{first[link.name]}])"
                yield Issue(("links", i, "name"), "a unique link name", again)
            first.setdefault(link.name, i)


@dataclasses.dataclass(frozen=True, eq=False)
class Plant:
    """What the model is built from: environment, vehicle and arm."""

    name: str
    environment: Environment
    vehicle: Vehicle
    manipulator: Manipulator


# ---------------------------------------------------------------- controller and loop


# ---------------------------------------------------------------- backend (fixed contract)


@section
class MavlinkConfig(Section):
    """Autopilot link (pymavlink connection string and ids)."""

    url: str = param("udpin:0.0.0.0:14550", check=_mavlink_url, doc="pymavlink connection string")
    target_system: int = param(1, ge=1, le=255, doc="the autopilot's system id")
    target_component: int = param(1, ge=0, le=255, doc="the autopilot's component id")
    source_system: int = param(1, ge=1, le=255, doc="our system id (the vehicle's)")
    source_component: int = param(191, ge=1, le=255, doc="191 = MAV_COMP_ID_ONBOARD_COMPUTER")
    # optional (drivers.mavlink): requested rates (MAV_CMD_SET_MESSAGE_INTERVAL; 0 = leave
    # the autopilot's own rate), timeouts, depth source and MANUAL_CONTROL scaling
    attitude_rate_hz: float = param(50.0, ge=0, le=1000, unit="Hz", doc="ATTITUDE")
    position_rate_hz: float = param(10.0, ge=0, le=1000, unit="Hz", doc="LOCAL_POSITION_NED")
    attitude_quaternion_rate_hz: float = param(0.0, ge=0, le=1000, unit="Hz")
    odometry_rate_hz: float = param(0.0, ge=0, le=1000, unit="Hz", doc="ODOMETRY")
    link_timeout_s: float = param(3.0, gt=0, unit="s", doc="no HEARTBEAT for this = link lost")
    depth_message: Literal["SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3", "none"] = (
        param("SCALED_PRESSURE2", doc="the water-pressure sensor (BlueROV2 Bar30: 2)")
    )
    surface_pressure: float = param(101325.0, gt=0, unit="Pa", doc="absolute, for the depth")
    manual_control_rate_hz: float = param(25.0, gt=0, le=200, unit="Hz")
    max_wrench: np.ndarray = array(
        6, default=(300.0, 300.0, 600.0, 105.0, 105.0, 120.0), gt=0,
        doc="body wrench of a full MANUAL_CONTROL axis [X Y Z K M N], N and N m (ODIN default)",
    )


@section
class CanBus(Section):
    """One CAN bus (python-can interface and channel)."""

    name: str = param(check=lambda s: None if s else ("a non-empty name", "''"))
    interface: Literal["socketcan", "socketcand", "virtual"] = param()
    channel: str = param(doc="e.g. can0")
    host: str = param("127.0.0.1", doc="socketcand only")
    port: int = param(29536, ge=1, le=65535, doc="socketcand only")
    bitrate: int = param(1_000_000, ge=10_000, le=1_000_000, unit="bit/s")


@section
class CanJoint(Section):
    """One MIT-mode joint node: ranges map the packed integers linearly (docs/protocols.md)."""

    bus: str = param(doc="name of a backend.can.buses entry")
    node_id: int = param(ge=0, le=255, doc="command arbitration id; byte 0 of its replies")
    position: np.ndarray = _range(-12.5, 12.5, "rad")
    velocity: np.ndarray = _range(-10.0, 10.0, "rad/s")
    torque: np.ndarray = _range(-30.0, 30.0, "N m")
    kp: np.ndarray = _range(0.0, 500.0, "N m/rad")
    kd: np.ndarray = _range(0.0, 5.0, "N m s/rad")


@section
class CanConfig(Section):
    """CAN buses and the joint nodes on them (one per manipulator link, same order)."""

    buses: tuple[CanBus, ...] = param(())
    reply_id: int = param(0, ge=0, le=0x7FF, doc="arbitration id the nodes reply on")
    joints: tuple[CanJoint, ...] = param(())
    # optional (drivers.can)
    reply_timeout_s: float = param(0.05, gt=0, unit="s", doc="a joint silent this long: timed out")
    startup_timeout_s: float = param(1.0, ge=0, unit="s", doc="wait for replies at activation")

    def validate(self) -> Iterator[Issue]:
        names = [bus.name for bus in self.buses]
        for i, name in enumerate(names):
            if name in names[:i]:
                yield Issue(("buses", i, "name"), "a unique bus name", repr(name))
        known = ", ".join(names) or "none configured"
        used: dict[tuple[str, int], int] = {}
        for i, joint in enumerate(self.joints):
            if joint.bus not in names:
                yield Issue(
                    ("joints", i, "bus"), f"a bus of backend.can.buses ({known})", repr(joint.bus)
                )
            if joint.node_id == self.reply_id:
                yield Issue(
                    ("joints", i, "node_id"),
                    f"an id other than reply_id ({self.reply_id})",
                    str(joint.node_id),
                )
            key = (joint.bus, joint.node_id)
            if key in used:
                yield Issue(
                    ("joints", i, "node_id"),
                    f"a node id unique on bus {joint.bus!r}",
                    f"{joint.node_id} (as joints[{used[key]}])",
                )
            used.setdefault(key, i)


@section
class BackendConfig(Section):
    """Which plant the loop talks to: the in-process sim or the hardware drivers."""

    kind: Literal["sim", "hardware"] = param("sim")
    mavlink: MavlinkConfig = param(factory=MavlinkConfig)
    can: CanConfig = param(factory=CanConfig)


# ---------------------------------------------------------------- the file


@section
class Config(Section):
    """A whole uvmsd configuration file (docs/config.md)."""

    name: str = param("odin", doc="zenoh key prefix and MCAP file stem")
    environment: Environment = param(factory=Environment)
    vehicle: Vehicle = param()
    manipulator: Manipulator = param()
    control: ControlSettings = param(factory=ControlSettings)
    loop: LoopConfig = param(factory=LoopConfig)
    postures: dict[str, tuple[float, ...]] = param(
        factory=dict, doc="named arm postures, rad (uvmsd.config.postures)"
    )
    backend: BackendConfig = param(factory=BackendConfig)
    telemetry: TelemetryConfig = param(factory=TelemetryConfig)
    source: str = param("", yaml=False, doc="path of the file this was read from")

    @property
    def plant(self) -> Plant:
        """The plant the model is built from."""
        return Plant(self.name, self.environment, self.vehicle, self.manipulator)

    def validate(self) -> Iterator[Issue]:
        if self.control.q_0 is not None:
            yield from joint_angle_issues(self.control.q_0, self.manipulator, ("control", "q_0"))
        n_links, n_can = len(self.manipulator.links), len(self.backend.can.joints)
        if self.backend.kind == "hardware" and n_can != n_links:
            yield Issue(
                ("backend", "can", "joints"),
                f"{n_links} joints (one per manipulator link) for backend.kind hardware",
                f"{n_can}",
            )
        yield from posture_issues(self)
