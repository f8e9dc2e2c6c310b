"""The simulated ODIN as a separate process: an ArduSub-like autopilot over MAVLink and the arm's
MIT-mode joint nodes over CAN, around :class:`sim.backend.SimBackend` in real time.

One plant thread runs at ``loop_rate_hz`` (default 1 kHz, absolute deadlines): it advances the
SimBackend to the wall clock, applies each joint's MIT law to the latest command of its node,

    tau_i = kp (p_des - q_i) + kd (v_des - qdot_i) + tau_ff                (N m)

(``kp = kd = 0`` is torque control), then the drives' saturation, and sends the MAVLink
messages that are due. Until a node has entered motor mode (``FF..FC``), after it exits
(``FF..FD``) and when its commands stop for ``joint_timeout_s``, its torque is zero (the
drive's safe state). Every command, special or not, is answered at once with the node's
position, velocity and torque (``reply_id``, byte 0 = node id). Each node records the largest
|torque feed-forward| it decoded (:attr:`HilServer.max_abs_tau_ff`) and the largest |torque|
its drive applied (:attr:`HilServer.max_abs_tau`), for fault tests that check torque limits. A
CAN bus that fails (a canhub restarted) is re-opened every 0.5 s by
:class:`drivers.can.BusLink` (``counters``: ``bus_failures``, ``reconnects``); the nodes keep
their mode meanwhile, and their command timeout makes them safe.

The autopilot (system/component = ``backend.mavlink.target_*``) sends HEARTBEAT (1 Hz, a
submarine), ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED (NED velocity) and ODOMETRY
(LOCAL_NED pose, BODY_FRD twist) of the TRUE plant state plus Gaussian noise of
:class:`sim.sensors.SensorSpec`, stamped with the moment they are sent as ``time_boot_ms`` /
``time_usec`` (boot = :attr:`HilServer.boot`, monotonic); rates from :class:`ServerOptions`,
changed by MAV_CMD_SET_MESSAGE_INTERVAL (acknowledged; -1 disables, 0 restores the default).
MANUAL_CONTROL is scaled back into a body wrench with ``backend.mavlink.max_wrench`` and goes
to the thruster allocation; the SimBackend's pilot-input failsafe zeroes the thrusters 3 s
after the last one.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from drivers.can import (
    COMMAND_DLC,
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    SET_ZERO,
    BusLink,
    JointRanges,
    decode_command,
    encode_reply,
    open_links,
)
from drivers.mavlink import mavutil, quaternion_from_rpy, rotation_rpy, wrench_from_axes
from uvmsd.backend import Command
from uvmsd.control.linalg import wrap_angle

from .backend import SimBackend, SimOptions
from .sensors import SensorSpec

log = logging.getLogger(__name__)
_M = mavutil.mavlink

DEFAULT_RATES = {"ATTITUDE": 20.0, "LOCAL_POSITION_NED": 10.0, "ATTITUDE_QUATERNION": 0.0,
                 "ODOMETRY": 0.0}
_IDS = {"ATTITUDE": _M.MAVLINK_MSG_ID_ATTITUDE,
        "LOCAL_POSITION_NED": _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        "ATTITUDE_QUATERNION": _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        "ODOMETRY": _M.MAVLINK_MSG_ID_ODOMETRY, "HEARTBEAT": _M.MAVLINK_MSG_ID_HEARTBEAT}
_NAN21 = [math.nan] * 21


def counterpart_url(url: str) -> str:
    """The autopilot's end of the daemon's pymavlink ``url``: ``udpin:H:P`` -> ``udpout`` to
    P on loopback (or H), ``udpout:H:P`` -> ``udpin:H:P``, ``tcp:`` <-> ``tcpin:``.
    Raises ValueError for other kinds (serial: give the URL explicitly)."""
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind == "udpin":
        return f"udpout:{'127.0.0.1' if host in ('', '0.0.0.0') else host}:{port}"
    pairs = {"udpout": "udpin", "tcp": "tcpin", "tcpin": "tcp"}
    if kind in pairs and port:
        if kind == "tcpin" and host in ("", "0.0.0.0"):
            host = "127.0.0.1"
        return f"{pairs[kind]}:{host}:{port}"
    raise ValueError(f"no counterpart for MAVLink URL {url!r}: give the sim's URL explicitly")


@dataclass(frozen=True)
class ServerOptions:
    """HIL server options: the autopilot's pymavlink URL, message rates (Hz; 0 = off), the
    plant loop rate (Hz), the nodes' command timeout (s), the sensor noise, the seed and the
    rate of the true tool-point trace (Hz)."""

    mavlink_url: str
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES))
    loop_rate_hz: float = 1000.0
    joint_timeout_s: float = 0.1
    noise: SensorSpec = field(default_factory=SensorSpec)
    seed: int = 0
    trace_hz: float = 0.0  # record the true tool point at this rate (0 = off), see trace


class _Node:
    """One simulated MIT-mode joint node (its latest command and mode)."""

    def __init__(self, ranges: JointRanges, node_id: int, bus: int):
        self.ranges = ranges
        self.node_id = node_id
        self.bus = bus
        self.motor_mode = False
        self.command = (0.0, 0.0, 0.0, 0.0, 0.0)  # p_des, v_des, kp, kd, tau_ff
        self.last_command = -math.inf
        self.zero = 0.0  # position offset set by SET_ZERO (rad)
        self.max_abs_tau_ff = 0.0  # N m, the largest |feed-forward| of a decoded command


class HilServer:
    """The simulated ODIN speaking MAVLink and CAN. ``buses`` may hand in open python-can buses
    (one per ``backend.can.buses`` entry) instead of opening those of the config."""

    def __init__(self, cfg: Any, options: ServerOptions, eta0: np.ndarray | None = None,
                 q0: np.ndarray | None = None, buses: list[can.BusABC] | None = None):
        self.cfg = cfg
        self.options = options
        self.backend = SimBackend.from_config(cfg, SimOptions(seed=options.seed), eta0, q0)
        can_cfg = cfg.backend.can
        names = [b.name for b in can_cfg.buses]
        self.nodes = [_Node(JointRanges.from_config(j), j.node_id, names.index(j.bus))
                      for j in can_cfg.joints]
        self._node_of = {(n.bus, n.node_id): i for i, n in enumerate(self.nodes)}
        self._reply_id = can_cfg.reply_id
        self._given = buses
        self._links: list[BusLink] = []
        mav = cfg.backend.mavlink
        self.max_wrench = np.asarray(mav.max_wrench, float)
        self.rates = {**DEFAULT_RATES, **options.rates_hz}
        self._default_rates = dict(self.rates)
        self._rng = np.random.default_rng(options.seed)
        n = len(self.nodes)
        self._lock = threading.Lock()
        self._q = np.array(self.backend.q0, float)  # replies before the first plant step too
        self._qdot = np.zeros(n)
        self._tau = np.zeros(n)
        self._tau_cmd = np.zeros(n)
        self._max_abs_tau = np.zeros(n)
        self._tau_v: np.ndarray | None = None
        self._stop = threading.Event()
        self._conn: Any = None
        self._send_lock = threading.Lock()
        # per bus: the replies to the frames of the burst being received, sent at its end in
        # one write (as many nodes answering at once; a TCP write per reply cost the hub and
        # the daemon a wake-up each)
        self._replies: list[list[can.Message]] = [[] for _ in cfg.backend.can.buses]
        self.boot = math.nan  # monotonic time of time_boot_ms = 0
        self.trace: dict[str, list] = {"t": [], "p_e": []}  # monotonic s, NED m
        self.counters = {"commands": 0, "specials": 0, "malformed": 0, "replies": 0,
                         "reply_errors": 0, "manual_control": 0, "interval_requests": 0,
                         "overruns": 0, "mavlink_sent": 0, "bus_failures": 0,
                         "reconnects": 0}

    @property
    def buses(self) -> list[can.BusABC]:
        """The python-can buses in use now (a re-opened bus replaces the failed one)."""
        return [link.bus for link in self._links]

    @property
    def max_abs_tau_ff(self) -> list[float]:
        """Per node, the largest |torque feed-forward| of the commands it decoded (N m)."""
        with self._lock:
            return [node.max_abs_tau_ff for node in self.nodes]

    @property
    def max_abs_tau(self) -> list[float]:
        """Per node, the largest |torque| its drive applied (N m, after saturation)."""
        with self._lock:
            return self._max_abs_tau.tolist()

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Open the MAVLink connection and the CAN buses, start the receive threads."""
        mav = self.cfg.backend.mavlink
        self._conn = mavutil.mavlink_connection(
            self.options.mavlink_url, source_system=mav.target_system,
            source_component=mav.target_component, dialect="ardupilotmega")
        self._links = open_links(self.cfg.backend.can.buses, self._given, self._on_frame,
                                 self._on_bus_failure, self._on_reconnect, self._send_replies)
        self.backend.activate()
        time.sleep(0.1)  # a socketcand hub delivers to a new client only after a short grace
        self.boot = time.monotonic()
        self._mav_thread = threading.Thread(target=self._mavlink_rx, name="sim-mavlink",
                                            daemon=True)
        self._mav_thread.start()

    def stop(self) -> None:
        """Ask :meth:`run` to return (any thread, signal handlers)."""
        self._stop.set()

    def close(self) -> None:
        """Stop the threads, close buses and connection (safe twice)."""
        self._stop.set()
        for link in self._links:
            link.close()
        self._links = []
        if getattr(self, "_mav_thread", None) is not None:
            self._mav_thread.join(timeout=2.0)
            self._mav_thread = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self.backend.shutdown()

    def run(self, duration: float | None = None) -> None:
        """The plant loop, in the calling thread, until :meth:`stop` or ``duration`` (s)."""
        period = 1.0 / self.options.loop_rate_hz
        start = time.monotonic()
        end = math.inf if duration is None else start + duration
        due = {name: start for name in self.rates}
        due["HEARTBEAT"] = start
        trace_period = 1.0 / self.options.trace_hz if self.options.trace_hz > 0 else math.inf
        next_trace = start
        next_tick = start
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            self._step(now, period)
            self._stream(now, due)
            if now >= next_trace:
                next_trace += trace_period
                with self._lock:
                    tr = self.backend.truth()
                self.trace["t"].append(tr.t)
                self.trace["p_e"].append(tr.p_e.tolist())
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -10 * period:  # far behind: skip, do not bunch
                self.counters["overruns"] += 1
                next_tick = time.monotonic()

    def truth(self) -> dict[str, Any]:
        """The plant's true state now (SI, NED; JSON-ready)."""
        with self._lock:
            tr = self.backend.truth()
        return {"t": tr.t, "eta": tr.eta.tolist(), "nu": tr.nu.tolist(),
                "q": tr.q.tolist(), "qdot": tr.qdot.tolist(), "p_e": tr.p_e.tolist(),
                "R_e": tr.R_e.tolist()}

    # ------------------------------------------------------------------ plant loop

    def _step(self, now: float, period: float) -> None:
        nodes = self.nodes
        timeout = self.options.joint_timeout_s
        with self._lock:
            meas = self.backend.read(now, period)
            j = meas.joints
            for i, node in enumerate(nodes):
                if node.motor_mode and now - node.last_command <= timeout:
                    p, v, kp, kd, t_ff = node.command
                    q = j.q[i] - node.zero
                    self._tau_cmd[i] = kp * (p - q) + kd * (v - j.qdot[i]) + t_ff
                else:
                    self._tau_cmd[i] = 0.0
            tau_v, self._tau_v = self._tau_v, None
            self.backend.write(now, period, Command(self._tau_cmd, tau_v))
            self._q[:] = j.q
            self._qdot[:] = j.qdot
            self._tau[:] = self.backend.actuators.tau
            np.maximum(self._max_abs_tau, np.abs(self._tau), out=self._max_abs_tau)

    def _stream(self, now: float, due: dict[str, float]) -> None:
        for name, t_due in due.items():
            rate = 1.0 if name == "HEARTBEAT" else self.rates.get(name, 0.0)
            if rate <= 0 or now < t_due:
                continue
            self._send_state(name)
            nxt = t_due + 1.0 / rate
            due[name] = nxt if nxt > now else now + 1.0 / rate

    def _send_state(self, name: str) -> None:
        s, rng = self.options.noise, self._rng
        with self._lock:
            plant = self.backend.plant
            eta, nu = plant.eta.copy(), plant.nu.copy()
        if name == "HEARTBEAT":
            self._send(lambda m: m.heartbeat_send(
                _M.MAV_TYPE_SUBMARINE, _M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                _M.MAV_MODE_FLAG_SAFETY_ARMED | _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 19,
                _M.MAV_STATE_ACTIVE))
            return
        sent = time.monotonic()  # stamps = the moment the message leaves (state of ~1 step ago)
        boot_ms = max(int(round((sent - self.boot) * 1000.0)), 0)
        att = eta[3:] + rng.normal(0.0, s.sigma_attitude, 3)
        att = wrap_angle(att)
        rate = nu[3:] + rng.normal(0.0, s.sigma_rate, 3)
        if name == "ATTITUDE":
            self._send(lambda m: m.attitude_send(boot_ms, *att, *rate))
        elif name == "ATTITUDE_QUATERNION":
            q = quaternion_from_rpy(*att)
            self._send(lambda m: m.attitude_quaternion_send(boot_ms, *q, *rate))
        else:
            pos = eta[:3] + rng.normal(0.0, s.sigma_position, 3)
            vel = nu[:3] + rng.normal(0.0, s.sigma_velocity, 3)  # body
            if name == "LOCAL_POSITION_NED":
                v_ned = rotation_rpy(*eta[3:]) @ vel
                self._send(lambda m: m.local_position_ned_send(boot_ms, *pos, *v_ned))
            elif name == "ODOMETRY":
                usec = max(int(round((sent - self.boot) * 1e6)), 0)
                q = quaternion_from_rpy(*att)
                self._send(lambda m: m.odometry_send(
                    usec, _M.MAV_FRAME_LOCAL_NED, _M.MAV_FRAME_BODY_FRD, *pos, q, *vel, *rate,
                    _NAN21, _NAN21))

    def _send(self, fn: Any) -> None:
        try:
            with self._send_lock:
                fn(self._conn.mav)
            self.counters["mavlink_sent"] += 1
        except (OSError, AttributeError) as e:
            log.debug("MAVLink send: %r", e)

    # ------------------------------------------------------------------ MAVLink in

    def _mavlink_rx(self) -> None:
        mav = self.cfg.backend.mavlink
        while not self._stop.is_set():
            conn = self._conn
            try:
                conn.select(0.05)
                while (msg := conn.recv_msg()) is not None:
                    kind = msg.get_type()
                    if kind == "MANUAL_CONTROL" and msg.target == mav.target_system:
                        self._manual_control(msg)
                    elif (kind == "COMMAND_LONG" and msg.target_system == mav.target_system
                          and msg.command == _M.MAV_CMD_SET_MESSAGE_INTERVAL):
                        self._set_interval(msg)
            except Exception as e:  # noqa: BLE001 - keep serving whatever arrives
                log.debug("MAVLink receive: %r", e)

    def _manual_control(self, msg: Any) -> None:
        ext = getattr(msg, "enabled_extensions", 0)
        s = msg.s if ext & 1 else 0
        t = msg.t if ext & 2 else 0
        wrench = wrench_from_axes(msg.x, msg.y, msg.z, msg.r, s, t, self.max_wrench)
        with self._lock:
            self._tau_v = wrench
        self.counters["manual_control"] += 1

    def _set_interval(self, msg: Any) -> None:
        self.counters["interval_requests"] += 1
        name = next((k for k, v in _IDS.items() if v == int(msg.param1)), None)
        result = _M.MAV_RESULT_ACCEPTED
        if name is None or name == "HEARTBEAT":
            result = _M.MAV_RESULT_UNSUPPORTED
        elif msg.param2 < 0:
            self.rates[name] = 0.0
        elif msg.param2 == 0:
            self.rates[name] = self._default_rates[name]
        else:
            self.rates[name] = 1e6 / msg.param2
        self._send(lambda m: m.command_ack_send(_M.MAV_CMD_SET_MESSAGE_INTERVAL, result))

    # ------------------------------------------------------------------ CAN in

    def _on_frame(self, bus: int, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return
        i = self._node_of.get((bus, msg.arbitration_id))
        if i is None:
            return  # replies and other traffic
        node = self.nodes[i]
        data = bytes(msg.data)
        if len(data) != COMMAND_DLC:
            self.counters["malformed"] += 1
            return
        now = time.monotonic()
        with self._lock:
            if data == ENTER_MOTOR_MODE:
                node.motor_mode = True
                self.counters["specials"] += 1
            elif data == EXIT_MOTOR_MODE:
                node.motor_mode = False
                node.command = (0.0, 0.0, 0.0, 0.0, 0.0)
                self.counters["specials"] += 1
            elif data == SET_ZERO:
                node.zero = float(self._q[i])
                self.counters["specials"] += 1
            else:
                node.command = decode_command(node.ranges, data)
                node.last_command = now
                node.max_abs_tau_ff = max(node.max_abs_tau_ff, abs(node.command[4]))
                self.counters["commands"] += 1
            reply = encode_reply(node.ranges, node.node_id, self._q[i] - node.zero,
                                 self._qdot[i], self._tau[i])
        self._replies[bus].append(can.Message(arbitration_id=self._reply_id,
                                              is_extended_id=False, data=reply))

    def _send_replies(self, bus: int) -> None:
        replies, links = self._replies[bus], self._links  # links: empty until open_links returns
        if not replies:
            return
        if bus < len(links) and links[bus].send_many(replies):
            self.counters["replies"] += len(replies)
        else:
            self.counters["reply_errors"] += len(replies)
        replies.clear()

    def _on_bus_failure(self, bus: int, exc: Exception) -> None:
        self.counters["bus_failures"] += 1  # BusLink logs it and re-opens the bus

    def _on_reconnect(self, bus: int) -> None:
        self.counters["reconnects"] += 1
