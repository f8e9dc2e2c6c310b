"""The vehicle over MAVLink (pymavlink): state in, HEARTBEAT and MANUAL_CONTROL out.

:class:`MavlinkLink` opens a pymavlink connection (``udpin:``, ``udpout:``, ``tcp:``,
``tcpin:`` or a serial device), and one receive thread that

- filters on the autopilot's ids (``target_system``; ``target_component`` unless 0): the
  ground station (sysid 255), cameras and companions are ignored and counted;
- fuses whichever of ODOMETRY, ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED and the depth
  pressure arrive into the latest ``eta`` = [x y z (NED, m), roll pitch yaw (Euler ZYX, rad)]
  and ``nu`` = [u v w (body FRD, m/s), p q r (body, rad/s)], with the stamps of the attitude
  (angles and rates) and the position (position and linear velocity). LOCAL_POSITION_NED's
  velocity is NED and is rotated into the body frame with the latest attitude;
- drops and counts non-finite, out-of-range and implausibly jumping values, messages older
  than the newest of their stream (out of order), BAD_DATA and undecodable frames (never
  fatal); counts the discontinuities of the vehicle's estimate it lets through (a jump that
  persists: ``jump_resets``; the autopilot's clock stepping back, ``reboots``, or running
  ahead of ours, ``clock_jumps``), which :attr:`resets` sums for the daemon;
- sends our HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz, requests message rates with
  MAV_CMD_SET_MESSAGE_INTERVAL one at a time until each is acknowledged (again after a link
  loss), and declares the link lost after ``link_timeout_s`` without the autopilot's HEARTBEAT.

Stamps are ``time.monotonic()`` seconds of the moment the autopilot measured the value: the
autopilot's boot time mapped onto the local clock by the smallest observed transport delay
(:class:`ClockSync`), never later than the arrival.

MANUAL_CONTROL (docs/protocols.md): x, y, r in -1000..1000, z in 0..1000 with 500 neutral (ArduSub's
throttle; up is positive, so ``z = 500 - 500 Z / Z_max`` for a body-FRD force ``Z``), pitch and
roll on the ``s``/``t`` extensions, each axis scaled by ``max_wrench`` (the wrench of a full
axis).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # MANUAL_CONTROL's s/t extensions need MAVLink 2
import contextlib

from pymavlink import mavutil  # noqa: E402

from uvmsd.control.linalg import wrap_angle  # noqa: E402

log = logging.getLogger(__name__)

# Plausibility bounds (SI): beyond them a value is out of range or an implausible jump
MAX_RATE = 35.0  # rad/s, body rates (a 2000 deg/s gyro)
MAX_SPEED = 20.0  # m/s
MAX_HORIZONTAL = 1.0e5  # m from the EKF origin
DEPTH_RANGE = (-1.0e3, 1.2e4)  # m, z (down)
JUMP_POSITION = 1.0  # m beyond MAX_SPEED * dt between two position messages
JUMP_ATTITUDE = 0.5  # rad beyond MAX_RATE * dt between two attitude messages
JUMP_ACCEPT_AFTER = 5  # consecutive jumps = a reset of the estimator: accepted
DEPTH_FALLBACK_AFTER = 1.0  # s: depth this much newer than the position gives z
REBOOT_BACKSTEP = 5.0  # s: the autopilot's boot time going back by more = a reboot
REBOOT_AFTER = 5  # consecutive messages older than their streams = a reboot too
HEARTBEAT_PERIOD = 1.0  # s
INTERVAL_RETRY = 0.5  # s between SET_MESSAGE_INTERVAL attempts
INTERVAL_TRIES = 5

_M = mavutil.mavlink
_REQUESTS = (
    ("ATTITUDE", _M.MAVLINK_MSG_ID_ATTITUDE, "attitude_rate_hz"),
    ("LOCAL_POSITION_NED", _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "position_rate_hz"),
    ("ATTITUDE_QUATERNION", _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "attitude_quaternion_rate_hz"),
    ("ODOMETRY", _M.MAVLINK_MSG_ID_ODOMETRY, "odometry_rate_hz"),
)
_RESULTS = {_M.MAV_RESULT_ACCEPTED: "accepted", _M.MAV_RESULT_DENIED: "denied",
            _M.MAV_RESULT_UNSUPPORTED: "unsupported", _M.MAV_RESULT_FAILED: "failed",
            _M.MAV_RESULT_TEMPORARILY_REJECTED: "temporarily rejected"}


# ---------------------------------------------------------------------------------- frames


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (NED <- body FRD)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Euler ZYX (roll, pitch, yaw, rad) of the unit quaternion ``w + xi + yj + zk`` (Hamilton,
    body FRD -> NED, MAVLink's order ``q = [w, x, y, z]``)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """``[w, x, y, z]`` of Euler ZYX angles (rad); inverse of :func:`rpy_from_quaternion`."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _angle_distance(a: Sequence[float], b: Sequence[float]) -> float:
    """Largest wrapped difference between two Euler triples (rad)."""
    return float(np.max(np.abs(wrap_angle(np.subtract(a, b)))))


# ---------------------------------------------------------------------------------- scaling


def manual_control_axes(tau_v: np.ndarray, max_wrench: np.ndarray) -> tuple[int, ...]:
    """MANUAL_CONTROL ``(x, y, z, r, s, t)`` of a body wrench ``[X Y Z K M N]`` (N, N m, FRD)
    scaled by ``max_wrench``: x = 1000 X/X_max, y = 1000 Y/Y_max, z = 500 - 500 Z/Z_max
    (0..1000, ArduSub's throttle: up is positive), r = 1000 N/N_max, s (pitch) = 1000 M/M_max,
    t (roll) = 1000 K/K_max; clipped. A non-finite wrench gives neutral."""
    w = np.asarray(tau_v, float)
    if w.shape != (6,) or not np.isfinite(w).all():
        return 0, 0, 500, 0, 0, 0
    a = w / max_wrench

    def axis(v: float) -> int:
        return int(round(min(max(v, -1.0), 1.0) * 1000.0))

    z = int(round(min(max(500.0 - 500.0 * a[2], 0.0), 1000.0)))
    return axis(a[0]), axis(a[1]), z, axis(a[5]), axis(a[4]), axis(a[3])


def wrench_from_axes(x: int, y: int, z: int, r: int, s: int, t: int,
                     max_wrench: np.ndarray) -> np.ndarray:
    """Inverse of :func:`manual_control_axes`: the body wrench (N, N m, FRD) of the axes."""
    m = np.asarray(max_wrench, float)
    return np.array([x / 1000.0 * m[0], y / 1000.0 * m[1], (500.0 - z) / 500.0 * m[2],
                     t / 1000.0 * m[3], s / 1000.0 * m[4], r / 1000.0 * m[5]])


# ---------------------------------------------------------------------------------- clock


class ClockSync:
    """Maps the autopilot's boot time (s) onto the local monotonic clock (s).

    The offset is the smallest ``arrival - remote`` seen (the least delayed message), allowed
    to creep up by ``drift`` s per s so that clock drift and a changed route are followed.
    """

    def __init__(self, drift: float = 1e-4):
        self.drift = drift
        self.reset()

    def reset(self) -> None:
        """Forget the offset (e.g. after an autopilot reboot)."""
        self.offset = math.nan
        self._last_arrival = math.nan

    def stamp(self, remote: float, arrival: float) -> float:
        """The local time of the remote time ``remote`` (s), given the message's ``arrival``."""
        sample = arrival - remote
        if math.isnan(self.offset):
            self.offset = sample
        else:
            creep = self.drift * max(arrival - self._last_arrival, 0.0)
            self.offset = min(sample, self.offset + creep)
        self._last_arrival = arrival
        return min(remote + self.offset, arrival)


# ---------------------------------------------------------------------------------- link


class MavlinkLink:
    """The autopilot link of ``backend.mavlink`` (see the module docstring).

    ``water_density`` (kg/m^3) and ``gravity`` (m/s^2) turn the absolute pressure of the depth
    message into a depth, used for ``z`` only when it is more than ``DEPTH_FALLBACK_AFTER``
    newer than the newest position (its stamp stays the position's: x, y are not known).
    Not real-time: ``open``, ``close``, ``stats``; real-time: ``copy_state``, ``send_wrench``,
    ``send_neutral``.
    """

    def __init__(self, cfg: Any, water_density: float = 1025.0, gravity: float = 9.81):
        self.cfg = cfg
        self.rho_g = float(water_density) * float(gravity)
        self.max_wrench = np.asarray(cfg.max_wrench, float)
        self._depth_type = None if cfg.depth_message == "none" else cfg.depth_message
        self._conn: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()  # state
        self._send_lock = threading.Lock()  # pymavlink's encoder is not thread-safe
        self._clock = ClockSync()
        self.eta = np.zeros(6)
        self.nu = np.zeros(6)
        self._v_ned = np.zeros(3)
        self._R = np.eye(3)
        self.attitude_stamp = math.nan
        self.position_stamp = math.nan
        self.attitude_time = -math.inf  # autopilot time (s) of the newest attitude
        self.position_time = -math.inf
        self.depth = math.nan
        self.depth_stamp = math.nan
        self._depth_time = -math.inf
        self._clock_ref = (-math.inf, -math.inf)  # newest autopilot time (s) and its arrival
        self._backsteps = 0  # consecutive messages older than their stream
        self._jumps = {"attitude": 0, "position": 0}
        self.last_heartbeat = math.nan
        self.link_ok = False
        self._last_manual = -math.inf
        self.counters = {
            "messages": 0, "bad_data": 0, "decode_errors": 0, "other_systems": 0,
            "other_components": 0, "rejected_nonfinite": 0, "rejected_range": 0,
            "rejected_jump": 0, "jump_resets": 0, "out_of_order": 0, "reboots": 0,
            "clock_jumps": 0,
            "unsupported_frames": 0, "link_losses": 0, "manual_control_sent": 0,
            "heartbeats_sent": 0,
        }
        self.intervals: dict[str, str] = {}
        self._pending: list[tuple[str, int, float]] = []
        self._tries = 0
        self._next_try = 0.0
        self._next_heartbeat = 0.0

    # ------------------------------------------------------------------ lifecycle (not RT)

    def open(self) -> None:
        """Open the connection and start the receive thread."""
        if self._conn is not None:
            return
        cfg = self.cfg
        try:
            self._conn = mavutil.mavlink_connection(
                cfg.url, source_system=cfg.source_system,
                source_component=cfg.source_component, dialect="ardupilotmega",
                autoreconnect=True,
            )
        except (OSError, ValueError, ImportError) as e:  # ImportError: serial needs pyserial
            from uvmsd.errors import DriverError

            raise DriverError(f"backend.mavlink.url {cfg.url!r}: {e}") from e
        self._queue_requests()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavlink-rx", daemon=True)
        self._thread.start()

    @property
    def local_port(self) -> int | None:
        """The local UDP/TCP port of the connection (useful with port 0), or None."""
        port = getattr(self._conn, "port", None)
        try:
            return int(port.getsockname()[1])
        except (AttributeError, OSError):
            return None

    def close(self) -> None:
        """Stop the thread and close the connection (safe twice)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None

    @property
    def resets(self) -> int:
        """Discontinuities of the vehicle's estimate let through so far (see the module)."""
        c = self.counters
        return c["jump_resets"] + c["reboots"] + c["clock_jumps"]

    def stats(self) -> dict[str, Any]:
        """Counters, link state, heartbeat age (s) and the rate requests' outcomes."""
        now = time.monotonic()
        with self._lock:
            return {**self.counters, "link_ok": self.link_ok,
                    "heartbeat_age_s": now - self.last_heartbeat,
                    "intervals": dict(self.intervals), "depth_m": self.depth}

    # ------------------------------------------------------------------ real-time path

    def copy_state(self, eta: np.ndarray, nu: np.ndarray) -> tuple[float, float]:
        """Copy the latest ``eta``, ``nu``; returns (attitude_stamp, position_stamp), s
        monotonic, ``nan`` = never (real-time)."""
        with self._lock:
            eta[:] = self.eta
            nu[:] = self.nu
            pos = -math.inf if math.isnan(self.position_stamp) else self.position_stamp
            if self.depth_stamp > pos + DEPTH_FALLBACK_AFTER:
                eta[2] = self.depth  # no position for a while, but depth: z from pressure
            return self.attitude_stamp, self.position_stamp

    def send_wrench(self, tau_v: np.ndarray, now: float) -> bool:
        """MANUAL_CONTROL for the body wrench ``tau_v`` (N, N m, FRD), at most at
        ``manual_control_rate_hz`` (``now``: s, monotonic). Real-time; False if not sent."""
        if now - self._last_manual < 1.0 / self.cfg.manual_control_rate_hz:
            return False
        self._last_manual = now
        return self._manual(manual_control_axes(tau_v, self.max_wrench))

    def send_neutral(self) -> bool:
        """One neutral MANUAL_CONTROL (x = y = r = s = t = 0, z = 500). Real-time."""
        self._last_manual = -math.inf
        return self._manual((0, 0, 500, 0, 0, 0))

    def _manual(self, axes: tuple[int, ...]) -> bool:
        x, y, z, r, s, t = axes
        try:
            with self._send_lock:
                if self._conn is None:
                    return False
                self._conn.mav.manual_control_send(self.cfg.target_system, x, y, z, r, 0, 0,
                                                   0b11, s, t)
        except (OSError, ValueError, AttributeError):
            return False
        self.counters["manual_control_sent"] += 1
        return True

    # ------------------------------------------------------------------ receive thread

    def _run(self) -> None:
        conn = self._conn
        while not self._stop.is_set():
            try:
                conn.select(0.02)
                while True:
                    msg = conn.recv_msg()
                    if msg is None:
                        break
                    self._handle(msg, time.monotonic())
            except Exception as e:  # noqa: BLE001 - a decoder bug must not kill the link
                self.counters["decode_errors"] += 1
                log.debug("MAVLink receive: %r", e)
            self._service(time.monotonic())

    def _service(self, now: float) -> None:
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_PERIOD
            self._send(lambda mav: mav.heartbeat_send(
                _M.MAV_TYPE_ONBOARD_CONTROLLER, _M.MAV_AUTOPILOT_INVALID, 0, 0,
                _M.MAV_STATE_ACTIVE))
            self.counters["heartbeats_sent"] += 1
        if self.link_ok and not now - self.last_heartbeat <= self.cfg.link_timeout_s:
            with self._lock:
                self.link_ok = False
            self.counters["link_losses"] += 1
            log.warning("MAVLink: no HEARTBEAT from system %d for %.1f s: link lost",
                        self.cfg.target_system, self.cfg.link_timeout_s)
        if self._pending and self.link_ok and now >= self._next_try:
            name, msg_id, rate = self._pending[0]
            if self._tries >= INTERVAL_TRIES:
                self.intervals[name] = "no answer"
                self._pending.pop(0)
                self._tries = 0
                return
            self._send(lambda mav: mav.command_long_send(
                self.cfg.target_system, self.cfg.target_component,
                _M.MAV_CMD_SET_MESSAGE_INTERVAL, self._tries, msg_id, 1e6 / rate,
                0, 0, 0, 0, 0))
            self._tries += 1
            self._next_try = now + INTERVAL_RETRY

    def _send(self, fn: Any) -> None:
        try:
            with self._send_lock:
                fn(self._conn.mav)
        except (OSError, ValueError) as e:
            log.debug("MAVLink send: %r", e)

    def _queue_requests(self) -> None:
        self._pending = [
            (name, msg_id, float(getattr(self.cfg, key)))
            for name, msg_id, key in _REQUESTS if getattr(self.cfg, key) > 0
        ]
        for name, _, _ in self._pending:
            self.intervals[name] = "pending"
        self._tries = 0
        self._next_try = 0.0

    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        c = self.counters
        if kind == "BAD_DATA":
            c["bad_data"] += 1
            return
        c["messages"] += 1
        if msg.get_srcSystem() != self.cfg.target_system:
            c["other_systems"] += 1
            return
        comp = self.cfg.target_component
        if comp and msg.get_srcComponent() != comp:
            c["other_components"] += 1
            return
        handler = self._HANDLERS.get(kind)
        if kind == self._depth_type:
            handler = MavlinkLink._on_depth
        if handler is not None:
            handler(self, msg, now)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        with self._lock:
            recovered = not self.link_ok
            self.last_heartbeat = now
            self.link_ok = True
        if recovered:
            log.info("MAVLink: system %d up", self.cfg.target_system)
            if self.counters["link_losses"]:
                self._queue_requests()  # the autopilot may have rebooted: ask again

    def _on_ack(self, msg: Any, now: float) -> None:
        if msg.command != _M.MAV_CMD_SET_MESSAGE_INTERVAL or not self._pending:
            return
        name = self._pending.pop(0)[0]
        self.intervals[name] = _RESULTS.get(msg.result, f"result {msg.result}")
        self._tries = 0
        self._next_try = 0.0

    # --- state messages

    def _stream_time(self, remote: float, last: float, now: float) -> bool:
        """Ordering check of a stream at local arrival ``now``; False = out of order (dropped).
        The autopilot's clock stepping back by more than REBOOT_BACKSTEP, or REBOOT_AFTER
        messages in a row older than their streams (an autopilot that ran for less than
        REBOOT_BACKSTEP before it restarted), is a reboot; running ahead of ours by
        REBOOT_BACKSTEP is another clock (a restarted autopilot that booted earlier, another
        source): either way the clock and the streams restart."""
        ref_remote, ref_arrival = self._clock_ref
        if remote - ref_remote > now - ref_arrival + REBOOT_BACKSTEP:  # -inf ref: never
            self._restart_clock("clock_jumps")
        elif remote < last:
            self._backsteps += 1
            if last - remote <= REBOOT_BACKSTEP and self._backsteps < REBOOT_AFTER:
                self.counters["out_of_order"] += 1
                return False
            self._restart_clock("reboots")
        self._backsteps = 0
        if remote >= self._clock_ref[0]:
            self._clock_ref = (remote, now)
        return True

    def _restart_clock(self, why: str) -> None:
        self.counters[why] += 1
        self._backsteps = 0
        self._clock.reset()
        self._clock_ref = (-math.inf, -math.inf)
        with self._lock:
            self.attitude_time = self.position_time = self._depth_time = -math.inf

    def _jump(self, stream: str, implausible: bool) -> bool:
        """True when the value is to be rejected as an implausible jump."""
        if not implausible:
            self._jumps[stream] = 0
            return False
        self._jumps[stream] += 1
        if self._jumps[stream] >= JUMP_ACCEPT_AFTER:  # it persists: an estimator reset
            self._jumps[stream] = 0
            self.counters["jump_resets"] += 1
            return False
        self.counters["rejected_jump"] += 1
        return True

    def _attitude(self, remote: float, now: float, rpy: tuple[float, float, float],
                  rates: tuple[float, float, float]) -> None:
        c = self.counters
        if not all(math.isfinite(v) for v in (*rpy, *rates)):
            c["rejected_nonfinite"] += 1
            return
        roll, pitch, yaw = rpy
        if (abs(roll) > math.pi + 0.01 or abs(pitch) > math.pi / 2 + 0.01
                or abs(yaw) > 2 * math.pi + 0.01 or max(abs(v) for v in rates) > MAX_RATE):
            c["rejected_range"] += 1
            return
        if not self._stream_time(remote, self.attitude_time, now):
            return
        dt = remote - self.attitude_time
        if math.isfinite(dt) and self._jump(
            "attitude", _angle_distance(rpy, self.eta[3:]) > MAX_RATE * dt + JUMP_ATTITUDE
        ):
            return
        R = rotation_rpy(roll, pitch, yaw)
        stamp = self._clock.stamp(remote, now)
        with self._lock:
            self.eta[3:] = (wrap_angle(roll), pitch, wrap_angle(yaw))
            self.nu[3:] = rates
            self._R = R
            self.nu[:3] = R.T @ self._v_ned
            self.attitude_time = remote
            self.attitude_stamp = stamp

    def _position(self, remote: float, now: float, p: Sequence[float],
                  v: Sequence[float], v_is_body: bool) -> None:
        c = self.counters
        if not all(math.isfinite(x) for x in (*p, *v)):
            c["rejected_nonfinite"] += 1
            return
        if (max(abs(p[0]), abs(p[1])) > MAX_HORIZONTAL
                or not DEPTH_RANGE[0] <= p[2] <= DEPTH_RANGE[1]
                or math.sqrt(sum(x * x for x in v)) > MAX_SPEED):
            c["rejected_range"] += 1
            return
        if not self._stream_time(remote, self.position_time, now):
            return
        dt = remote - self.position_time
        if math.isfinite(dt):
            step = math.sqrt(sum((a - b) ** 2 for a, b in zip(p, self.eta[:3], strict=True)))
            if self._jump("position", step > MAX_SPEED * dt + JUMP_POSITION):
                return
        stamp = self._clock.stamp(remote, now)
        with self._lock:
            self.eta[:3] = p
            v_arr = np.asarray(v, float)
            self._v_ned[:] = self._R @ v_arr if v_is_body else v_arr
            self.nu[:3] = v_arr if v_is_body else self._R.T @ v_arr
            self.position_time = remote
            self.position_stamp = stamp

    def _on_attitude(self, msg: Any, now: float) -> None:
        self._attitude(msg.time_boot_ms * 1e-3, now, (msg.roll, msg.pitch, msg.yaw),
                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))

    def _on_attitude_quaternion(self, msg: Any, now: float) -> None:
        q = (msg.q1, msg.q2, msg.q3, msg.q4)
        if not self._unit(q):
            return
        self._attitude(msg.time_boot_ms * 1e-3, now, rpy_from_quaternion(*self._normed(q)),
                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))

    def _on_local_position(self, msg: Any, now: float) -> None:
        self._position(msg.time_boot_ms * 1e-3, now, (msg.x, msg.y, msg.z),
                       (msg.vx, msg.vy, msg.vz), v_is_body=False)

    def _on_odometry(self, msg: Any, now: float) -> None:
        if msg.frame_id not in (_M.MAV_FRAME_LOCAL_NED, _M.MAV_FRAME_LOCAL_FRD) or (
            msg.child_frame_id not in (_M.MAV_FRAME_BODY_FRD, _M.MAV_FRAME_LOCAL_NED)
        ):
            self.counters["unsupported_frames"] += 1
            return
        q = tuple(msg.q)
        if not self._unit(q):
            return
        # time_usec: boot time (ArduPilot), or UNIX time from some external sources
        remote = msg.time_usec * 1e-6 if msg.time_usec < 1e14 else now
        self._attitude(remote, now, rpy_from_quaternion(*self._normed(q)),
                       (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        body = msg.child_frame_id == _M.MAV_FRAME_BODY_FRD
        self._position(remote, now, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), body)

    def _on_depth(self, msg: Any, now: float) -> None:
        remote = msg.time_boot_ms * 1e-3
        depth = (msg.press_abs * 100.0 - self.cfg.surface_pressure) / self.rho_g
        if not math.isfinite(depth):
            self.counters["rejected_nonfinite"] += 1
            return
        if not DEPTH_RANGE[0] <= depth <= DEPTH_RANGE[1]:
            self.counters["rejected_range"] += 1
            return
        if not self._stream_time(remote, self._depth_time, now):
            return
        stamp = self._clock.stamp(remote, now)
        with self._lock:
            self.depth = depth
            self.depth_stamp = stamp
            self._depth_time = remote

    def _unit(self, q: Sequence[float]) -> bool:
        if not all(math.isfinite(x) for x in q):
            self.counters["rejected_nonfinite"] += 1
            return False
        if abs(math.sqrt(sum(x * x for x in q)) - 1.0) > 0.1:
            self.counters["rejected_range"] += 1
            return False
        return True

    @staticmethod
    def _normed(q: Sequence[float]) -> tuple[float, float, float, float]:
        n = math.sqrt(sum(x * x for x in q))
        return q[0] / n, q[1] / n, q[2] / n, q[3] / n

    _HANDLERS = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_ACK": _on_ack,
        "ATTITUDE": _on_attitude,
        "ATTITUDE_QUATERNION": _on_attitude_quaternion,
        "LOCAL_POSITION_NED": _on_local_position,
        "ODOMETRY": _on_odometry,
    }
