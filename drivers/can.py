"""CAN joints in MIT mode (docs/protocols.md): the codec, the bus load, the DBC, the joint driver.

Frames (11-bit ids, big-endian bit packing, every field mapped linearly over its configured
``[min, max]``: ``x = min + raw (max - min) / (2^bits - 1)``):

- command, id = node id, 8 bytes: position 16 bit, velocity 12, kp 12, kd 12, torque 12;
- reply, id = ``reply_id``, 6 bytes: node id 8, position 16, velocity 12, torque 12;
- special 8-byte commands ``FF FF FF FF FF FF FF FC/FD/FE``: enter motor mode, exit, set zero.

The reported position is the DH joint variable ``q_i`` (rad); positive torque drives ``q_i``
positive. Torque control is ``kp = kd = 0`` with the torque feed-forward.

:class:`CanJoints` owns the buses of ``backend.can``: it sends one command per joint per fast
tick from the control thread (:meth:`CanJoints.send_torques`, real-time) and takes replies on a
receive thread per bus into latest-value arrays that :meth:`CanJoints.copy_state` copies.

Faults it rides out (the simulated nodes of ``sim.hil_server`` too):

- a bus that fails (a send raises, a receive raises, or a socketcand server goes away, which
  python-can's client does not report: its receive returns nothing at once, forever) is closed
  and re-opened by :class:`BusLink` from a background thread every ``RECONNECT_S`` until it
  works; meanwhile sends on it fail fast and are counted, never raised or waited for;
- a joint that answers none of its commands for ``MOTOR_MODE_LOST_S`` may have rebooted
  limp, so it is taken out of motor mode and asked to enter it again (the joints of a
  re-opened bus too): until it acknowledges it gets no torque and its state stays stale.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from uvmsd.errors import ConfigError, DriverError

log = logging.getLogger(__name__)
_HEX = [f"{b:x}" for b in range(256)]


def socketcand_ascii(msg: can.Message) -> str:
    """``msg`` as a socketcand ``< send ID DLC b0 b1 ... >`` frame, character for character
    python-can's ``convert_can_message_to_ascii_message`` (a table instead of its f-string
    generator per byte: ~2.4x cheaper, six frames every tick)."""
    can_id, n = msg.arbitration_id, msg.dlc
    ident = f"{can_id & 0x1FFFFFFF:08X}" if msg.is_extended_id else f"{can_id & 0x7FF:03X}"
    return f"< send {ident} {n:X} {' '.join([_HEX[b] for b in msg.data[:n]])} >"

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
ENTER_RETRY_S = 0.05  # s between enter-motor-mode frames to a joint that has not answered one
ENTER_ACK_S = 0.2  # s: a reply this soon after an enter frame acknowledges motor mode
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])
MOTOR_MODE_LOST_S = 0.25  # s of unanswered commands after which a joint may be limp
RECONNECT_S = 0.5  # s between attempts to re-open a failed bus
SPECIAL_FRAMES = (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO)

COMMAND_BITS = {"position": 16, "velocity": 12, "kp": 12, "kd": 12, "torque": 12}
REPLY_BITS = {"position": 16, "velocity": 12, "torque": 12}
COMMAND_DLC = 8
REPLY_DLC = 6

LOAD_WARN = 0.70  # fraction of the bitrate (worst-case stuffing) above which we warn
LOAD_REFUSE = 0.90  # ... and above which a configuration is refused

# socketcan error-frame classes (linux/can/error.h), carried in the arbitration id
_CAN_ERR_BUSOFF = 0x40
_CAN_ERR_CRTL = 0x04


# ---------------------------------------------------------------------------------- codec


@dataclass(frozen=True)
class JointRanges:
    """MIT-mode ranges of one joint: ``(min, max)`` of position (rad), velocity (rad/s),
    torque (N m), kp (N m/rad), kd (N m s/rad)."""

    position: tuple[float, float] = (-12.5, 12.5)
    velocity: tuple[float, float] = (-10.0, 10.0)
    torque: tuple[float, float] = (-30.0, 30.0)
    kp: tuple[float, float] = (0.0, 500.0)
    kd: tuple[float, float] = (0.0, 5.0)

    @classmethod
    def from_config(cls, joint: Any) -> JointRanges:
        """From a :class:`uvmsd.config.CanJoint`."""

        def pair(a: Any) -> tuple[float, float]:
            return float(a[0]), float(a[1])

        return cls(
            pair(joint.position), pair(joint.velocity), pair(joint.torque),
            pair(joint.kp), pair(joint.kd),
        )


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """``round((x - lo) (2^bits - 1) / (hi - lo))``, clipped to ``[0, 2^bits - 1]``; NaN -> the
    raw value nearest 0 in physical units (so a NaN command never becomes an extreme one)."""
    top = (1 << bits) - 1
    if not math.isfinite(x):
        x = 0.0 if math.isnan(x) else x
    raw = round((min(max(x, lo), hi) - lo) * top / (hi - lo))
    return min(max(raw, 0), top)


def uint_to_float(raw: int, lo: float, hi: float, bits: int) -> float:
    """``lo + raw (hi - lo) / (2^bits - 1)`` (docs/protocols.md)."""
    return lo + raw * (hi - lo) / ((1 << bits) - 1)


def encode_command(
    r: JointRanges, position: float, velocity: float, kp: float, kd: float, torque: float
) -> bytes:
    """The 8-byte MIT command (rad, rad/s, N m/rad, N m s/rad, N m), values clipped to the
    ranges. Never equal to a special frame (the torque LSB is lowered in that corner)."""
    p = float_to_uint(position, *r.position, 16)
    v = float_to_uint(velocity, *r.velocity, 12)
    kp_raw = float_to_uint(kp, *r.kp, 12)
    kd_raw = float_to_uint(kd, *r.kd, 12)
    t = float_to_uint(torque, *r.torque, 12)
    data = bytes((
        p >> 8, p & 0xFF,
        v >> 4, ((v & 0xF) << 4) | (kp_raw >> 8), kp_raw & 0xFF,
        kd_raw >> 4, ((kd_raw & 0xF) << 4) | (t >> 8), t & 0xFF,
    ))
    if data in SPECIAL_FRAMES:
        data = data[:7] + b"\xfb"
    return data


class TorqueFrames:
    """The MIT commands of a torque-only tick (``p = v = kp = kd = 0``, feed-forward ``tau``)
    of several joints, byte for byte :func:`encode_command`'s: the first 6.5 bytes are the
    same every tick, so only the 12-bit torques are computed, in one array operation
    (real-time; a Python float per field per joint cost ~90 us a tick)."""

    def __init__(self, ranges: Sequence[JointRanges]):
        self.lo = np.array([r.torque[0] for r in ranges])
        self.hi = np.array([r.torque[1] for r in ranges])
        self._span = self.hi - self.lo
        zero = [encode_command(r, 0.0, 0.0, 0.0, 0.0, r.torque[0]) for r in ranges]
        self._head = [d[:6] for d in zero]  # p, v, kp and kd's high byte
        self._kd_low = [d[6] & 0xF0 for d in zero]  # kd's low nibble, above the torque's top
        self._x = np.zeros(len(ranges))  # the raw torques, integers in float

    def prepare(self, tau: np.ndarray) -> None:
        """The raw torques of ``tau`` (N m) as :func:`float_to_uint` computes them: NaN -> 0,
        clipped to the range, then the same operations in the same order (its second clip, of
        the raw value, is not needed here: ``span 4095 / span`` rounds to 4095 at most)."""
        x = self._x
        np.copyto(x, tau)
        np.copyto(x, 0.0, where=x != x)  # NaN -> 0 (+-inf: clipped to the range next)
        np.clip(x, self.lo, self.hi, out=x)
        x -= self.lo
        x *= 4095
        x /= self._span
        np.rint(x, out=x)

    def data(self, i: int) -> bytearray:
        """Joint ``i``'s command of the torques last prepared."""
        t = int(self._x[i])
        data = bytearray(self._head[i])
        data.append(self._kd_low[i] | (t >> 8))
        data.append(t & 0xFF)
        if data in SPECIAL_FRAMES:
            data[7] = 0xFB
        return data


def decode_command(r: JointRanges, data: bytes) -> tuple[float, float, float, float, float]:
    """``(position, velocity, kp, kd, torque)`` of an 8-byte command (caller checks length)."""
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp_raw = ((data[3] & 0xF) << 8) | data[4]
    kd_raw = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return (
        uint_to_float(p, *r.position, 16),
        uint_to_float(v, *r.velocity, 12),
        uint_to_float(kp_raw, *r.kp, 12),
        uint_to_float(kd_raw, *r.kd, 12),
        uint_to_float(t, *r.torque, 12),
    )


def encode_reply(
    r: JointRanges, node_id: int, position: float, velocity: float, torque: float
) -> bytes:
    """The 6-byte reply of node ``node_id``: position (rad), velocity (rad/s), torque (N m)."""
    p = float_to_uint(position, *r.position, 16)
    v = float_to_uint(velocity, *r.velocity, 12)
    t = float_to_uint(torque, *r.torque, 12)
    return bytes((node_id & 0xFF, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF))


def decode_reply(r: JointRanges, data: bytes) -> tuple[float, float, float]:
    """``(position, velocity, torque)`` of a reply (caller checks length and node id)."""
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return (
        uint_to_float(p, *r.position, 16),
        uint_to_float(v, *r.velocity, 12),
        uint_to_float(t, *r.torque, 12),
    )


# ---------------------------------------------------------------------------------- bus load


def frame_bits(dlc: int, worst_case: bool = False) -> int:
    """Bits of a classic CAN frame with an 11-bit id and ``dlc`` data bytes, with the 3-bit
    interframe space: ``47 + 8 dlc``, plus worst-case bit stuffing ``(34 + 8 dlc - 1) // 4``.
    (8 bytes: 111 / 135 bits; 6 bytes: 95 / 115.)"""
    bits = 47 + 8 * dlc
    return bits + (34 + 8 * dlc - 1) // 4 if worst_case else bits


@dataclass(frozen=True)
class BusLoad:
    """Computed load of one bus: joints, frames/s, and the fraction of the bitrate used without
    (``nominal``) and with worst-case bit stuffing (``worst``)."""

    bus: str
    joints: int
    frames_per_s: float
    bitrate: int
    nominal: float
    worst: float


def bus_loads(can_cfg: Any, rate_hz: float) -> list[BusLoad]:
    """The load of every bus of ``backend.can`` at one command + one reply per joint per tick
    of ``rate_hz`` (the fast loop rate, Hz)."""
    per_joint = (frame_bits(COMMAND_DLC), frame_bits(REPLY_DLC))
    per_joint_worst = (frame_bits(COMMAND_DLC, True), frame_bits(REPLY_DLC, True))
    out = []
    for bus in can_cfg.buses:
        n = sum(1 for j in can_cfg.joints if j.bus == bus.name)
        out.append(BusLoad(
            bus.name, n, 2.0 * n * rate_hz, int(bus.bitrate),
            n * rate_hz * sum(per_joint) / bus.bitrate,
            n * rate_hz * sum(per_joint_worst) / bus.bitrate,
        ))
    return out


def check_bus_load(can_cfg: Any, rate_hz: float) -> list[BusLoad]:
    """Warn (logging) when a bus's worst-case load exceeds 70 %, raise ConfigError above 90 %
    (not real-time). Returns the loads."""
    loads = bus_loads(can_cfg, rate_hz)
    problems = []
    for b in loads:
        what = (
            f"backend.can bus {b.bus!r}: {b.joints} joints at {rate_hz:g} Hz load "
            f"{b.bitrate / 1e6:g} Mbit/s to {100 * b.nominal:.0f} % "
            f"({100 * b.worst:.0f} % with worst-case stuffing)"
        )
        if b.worst > LOAD_REFUSE:
            problems.append(f"{what}: expected at most {100 * LOAD_REFUSE:.0f} %")
        elif b.worst > LOAD_WARN:
            log.warning("%s: above %.0f %%", what, 100 * LOAD_WARN)
    if problems:
        raise ConfigError(problems)
    return loads


# ---------------------------------------------------------------------------------- DBC


def _dbc_signal(name: str, start: int, bits: int, lo: float, hi: float, unit: str,
                mux: str = "") -> str:
    scale = (hi - lo) / ((1 << bits) - 1)
    m = f" {mux}" if mux else ""
    return (f' SG_ {name}{m} : {start}|{bits}@0+ ({scale:.17g},{lo:.17g}) '
            f'[{lo:.17g}|{hi:.17g}] "{unit}" Vector__XXX')


def dbc_text(can_cfg: Any) -> str:
    """A DBC describing the MIT-mode frames of ``backend.can`` (per-joint scales): one command
    message per joint, and the reply message multiplexed by its byte 0 (the node id)."""
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: uvmsd joints", ""]
    units = {"position": "rad", "velocity": "rad/s", "kp": "Nm/rad", "kd": "Nms/rad",
             "torque": "Nm"}
    starts = {"position": 7, "velocity": 23, "kp": 27, "kd": 47, "torque": 51}
    for i, j in enumerate(can_cfg.joints):
        lines.append(f"BO_ {j.node_id} MIT_CMD_{i + 1}: 8 uvmsd")
        for field, bits in COMMAND_BITS.items():
            lo, hi = (float(x) for x in getattr(j, field))
            lines.append(_dbc_signal(f"{field}_{i + 1}", starts[field], bits, lo, hi,
                                     units[field]))
        lines.append("")
    lines.append(f"BO_ {can_cfg.reply_id} MIT_REPLY: 6 joints")
    lines.append(' SG_ node_id M : 7|8@0+ (1,0) [0|255] "" Vector__XXX')
    reply_starts = {"position": 15, "velocity": 31, "torque": 35}
    for i, j in enumerate(can_cfg.joints):
        for field, bits in REPLY_BITS.items():
            lo, hi = (float(x) for x in getattr(j, field))
            lines.append(_dbc_signal(f"{field}_{i + 1}_reply", reply_starts[field], bits, lo,
                                     hi, units[field], f"m{j.node_id}"))
    lines += ["", 'CM_ "MIT-mode joints of uvmsd (docs/protocols.md). Special commands on a '
              'node id: FFFFFFFFFFFFFFFC enter motor mode, FD exit, FE set zero.";', ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- buses


class _QuietSocketcand(logging.Filter):
    """python-can's socketcand client logs a warning whenever a TCP read ends inside a frame
    (normal at thousands of frames/s), and a whole traceback when the server resets the
    connection (which :class:`BusLink` handles and logs in one line): keep those out of the
    daemon's log."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return "incomplete message" not in text and "Failed to receive" not in text


_SOCKETCAND_LOG = logging.getLogger("can.interfaces.socketcand.socketcand")
_SOCKETCAND_LOG.addFilter(_QuietSocketcand())


_SEND_TIMEOUT_S = 0.005  # s a socketcand send may wait for TCP buffer space before it fails
_CONNECT_LOCK = threading.Lock()


@contextlib.contextmanager
def _socketcand_connect(timeout_s: float) -> Iterator[list[socket.socket]]:
    """For the socketcand ``can.Bus`` made inside: ONE connect attempt, it and the handshake
    bounded by ``timeout_s``, and the sockets handed out. python-can's client retries a refused
    connect in a busy loop for 10 s (a server that accepted our probe and then went away spins
    a core and floods the log) and blocks on its socket without a timeout."""
    from can.interfaces.socketcand import socketcand as client

    sockets: list[socket.socket] = []

    def connect(sock: socket.socket, host: str, port: int) -> None:
        sock.settimeout(timeout_s)
        sock.connect((host, port))
        sockets.append(sock)

    with _CONNECT_LOCK:
        original = getattr(client, "connect_to_server", None)
        if original is not None:
            client.connect_to_server = connect
        try:
            yield sockets
        finally:
            if original is not None:
                client.connect_to_server = original


def open_bus(bus_cfg: Any, connect_timeout_s: float = 2.0) -> can.BusABC:
    """A python-can bus for one ``backend.can.buses`` entry (not real-time). A socketcand
    server that does not accept a TCP connection and greet within ``connect_timeout_s`` raises
    DriverError (python-can itself would retry for 10 s); a send to it that finds its TCP
    buffer full for ``_SEND_TIMEOUT_S`` fails (the server stalled) instead of blocking."""
    kind = bus_cfg.interface
    try:
        if kind == "socketcand":
            try:
                socket.create_connection((bus_cfg.host, bus_cfg.port), connect_timeout_s).close()
            except OSError as e:
                raise DriverError(
                    f"CAN bus {bus_cfg.name!r}: no socketcand server at "
                    f"{bus_cfg.host}:{bus_cfg.port} ({e})"
                ) from None
            with _socketcand_connect(connect_timeout_s) as sockets:
                bus = can.Bus(interface="socketcand", channel=bus_cfg.channel,
                              host=bus_cfg.host, port=bus_cfg.port, tcp_tune=True)
            for sock in sockets:
                sock.settimeout(_SEND_TIMEOUT_S)  # its receives wait in select, not here
            return bus
        if kind == "virtual":
            return can.Bus(interface="virtual", channel=bus_cfg.channel, receive_own_messages=False)
        return can.Bus(interface="socketcan", channel=bus_cfg.channel)
    except (can.CanError, OSError, ValueError) as e:
        raise DriverError(f"CAN bus {bus_cfg.name!r} ({kind} {bus_cfg.channel}): {e}") from e


_POLL_S = 0.02  # s a receive thread blocks in recv: how soon it notices a stop
_SPIN_CPU = 0.1  # an empty recv that kept its thread this busy (CPU / wall time) was a spin ...
_SPINS = 3  # ... and this many in a row mean the socketcand server closed the connection
_BURST_MAX = 64  # frames handled before on_burst at most: a flood does not defer it for ever


class BusLink:
    """One python-can bus with its receive thread, re-opened when it fails (not real-time,
    except :meth:`send`).

    ``opener()`` opens the bus (``None``: the ``bus`` handed in is never re-opened nor shut
    down here); ``on_frame(msg)`` runs on the receive thread for every frame, and
    ``on_burst()`` after the last frame of those that arrived together (a node answering all
    the commands of one write in one write of its own). A failure (a send
    or receive raising, or a socketcand server gone: python-can's client then returns nothing
    from ``recv`` at once, forever, which shows as a receive thread busy for ``_SPINS`` empty
    polls) marks the link down, so sends fail fast. The link's supervisor thread, started with
    it, then logs it, calls ``on_failure(exc)``, stops the receive thread (so it does not spin),
    shuts the bus down and calls ``opener`` at once and then every ``retry_s`` until it works,
    calls ``on_reconnect()`` and only then takes the new bus into use. ``failures`` and
    ``reconnects`` count both. The thread that detects a failure (the control thread, when a
    send fails) starts no thread: a SCHED_FIFO thread's children would inherit its policy.
    """

    def __init__(self, name: str, opener: Callable[[], can.BusABC] | None,
                 on_frame: Callable[[can.Message], None], bus: can.BusABC | None = None,
                 on_failure: Callable[[Exception], None] | None = None,
                 on_reconnect: Callable[[], None] | None = None, retry_s: float = RECONNECT_S,
                 on_burst: Callable[[], None] | None = None):
        self.name = name
        self._opener = opener
        self._on_frame = on_frame
        self._on_burst = on_burst
        self._on_failure = on_failure
        self._on_reconnect = on_reconnect
        self.retry_s = retry_s
        self.bus: can.BusABC | None = None
        self.ok = False  # open and not failed: sends go out
        self.failures = 0
        self.reconnects = 0
        self.handler_errors = 0
        # guards bus/ok/_failed; held only for one send, one shutdown or a flag change
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._wake = threading.Event()  # a failure to handle, or close()
        self._failed: tuple[can.BusABC, Exception] | None = None
        self._reader: threading.Thread | None = None
        self._reader_stop = threading.Event()
        if bus is None:
            if opener is None:
                raise ValueError(f"CAN bus {name!r}: neither a bus nor a way to open one")
            bus = opener()
        self._live(bus)
        self._supervisor = threading.Thread(target=self._supervise, daemon=True,
                                            name=f"can-link-{name}")
        self._supervisor.start()

    def send(self, msg: can.Message) -> bool:
        """Send ``msg`` now (real-time): False, never an exception, when the link is down or
        the send fails (which takes the link down)."""
        return self.send_many((msg,))

    def send_many(self, msgs: Sequence[can.Message]) -> bool:
        """Send ``msgs`` now, in order (real-time): to a socketcand server in ONE TCP write
        (python-can's client makes a write and a setsockopt per frame), else frame by frame.
        False, never an exception, when the link is down or a send fails (which takes the
        link down)."""
        with self._lock:
            if not self.ok:
                return False
            bus = self.bus
            try:
                batch = getattr(bus, "_tcp_send", None)
                if batch is not None and len(msgs) > 1:
                    batch("".join(map(socketcand_ascii, msgs)))
                else:
                    for msg in msgs:
                        bus.send(msg, timeout=0.0)
                return True
            except (can.CanError, OSError, ValueError) as e:
                # without its traceback: no frame cycle left for a disabled gc to collect
                error = e.with_traceback(None)
        self._fail(bus, error)
        return False

    def close(self) -> None:
        """Stop the threads and shut the bus down (only one this link opened; safe twice)."""
        self._closed.set()
        self._wake.set()
        if self._supervisor is not threading.current_thread():
            self._supervisor.join(timeout=2.0)
        with self._lock:
            bus, self.ok = self.bus, False
        self._retire(bus)

    # ------------------------------------------------------------------ internals

    def _live(self, bus: can.BusABC) -> None:
        stop = threading.Event()
        reader = threading.Thread(target=self._read, args=(bus, stop), daemon=True,
                                  name=f"can-rx-{self.name}")
        with self._lock:
            if self._closed.is_set():  # closed while re-opening: give the new bus up
                if self._opener is not None:
                    with contextlib.suppress(Exception):
                        bus.shutdown()
                return
            self.bus, self.ok = bus, True
            self._reader, self._reader_stop = reader, stop
            reader.start()  # under the lock: close() never sees it unstarted

    def _read(self, bus: can.BusABC, stop: threading.Event) -> None:
        spins = 0
        while not stop.is_set():
            t0, cpu0 = time.monotonic(), time.thread_time()
            try:
                msg = bus.recv(_POLL_S)
            except Exception as e:  # noqa: BLE001 - any failure of the bus: re-open it
                if not stop.is_set():
                    self._fail(bus, e)
                return
            if msg is not None:
                spins = 0
                for k in range(1, _BURST_MAX + 1):
                    self._handle(self._on_frame, msg)
                    if k == _BURST_MAX:
                        break  # the rest on the next pass
                    try:
                        msg = bus.recv(0.0)  # the rest of the burst, already here
                    except Exception as e:  # noqa: BLE001 - as above
                        if not stop.is_set():
                            self._fail(bus, e)
                        return
                    if msg is None:
                        break
                if self._on_burst is not None:
                    self._handle(self._on_burst)
                continue
            busy = (time.thread_time() - cpu0) / max(time.monotonic() - t0, 1e-9)
            spins = spins + 1 if busy > _SPIN_CPU else 0
            if spins >= _SPINS:
                self._fail(bus, ConnectionError("the socketcand server closed the connection"))
                return

    def _handle(self, handler: Callable[..., None], *args: Any) -> None:
        try:
            handler(*args)
        except Exception:  # noqa: BLE001 - a bad frame must not end the receiving
            self.handler_errors += 1
            if self.handler_errors == 1:
                log.exception("CAN bus %s: frame handler failed", self.name)

    def _fail(self, bus: can.BusABC, exc: Exception) -> None:
        """Take the link down (any thread, real-time: no thread, no logging here)."""
        with self._lock:
            if bus is not self.bus or not self.ok or self._closed.is_set():
                return  # already being handled, or a bus of the past
            self.ok = False
            self.failures += 1
            self._failed = (bus, exc)
        self._wake.set()

    def _supervise(self) -> None:
        while True:
            self._wake.wait()
            if self._closed.is_set():
                return
            self._wake.clear()
            with self._lock:
                failed, self._failed = self._failed, None
            if failed is None:
                continue
            bus, exc = failed
            # python-can appends a whole traceback to some messages (on their first line too:
            # "Failed to receive: ...  Traceback (most recent call last): ..."): keep what it says
            reason = str(exc).split("Traceback (most recent call last)")[0].strip()
            log.error("CAN bus %s failed: %s", self.name, (reason.splitlines() or [""])[0])
            if self._on_failure is not None:
                self._on_failure(exc)
            self._retire(bus)
            if self._opener is not None:
                self._reopen()

    def _retire(self, bus: can.BusABC | None) -> None:
        """Stop the receive thread of ``bus``, then shut the bus down (one this link opened).
        A spinning recv also returns within its ``_POLL_S``, and a bus shut down under a
        receiving thread makes python-can log an error."""
        self._reader_stop.set()
        reader = self._reader
        if reader is not None and reader is not threading.current_thread():
            reader.join(timeout=1.0)
        if bus is not None and self._opener is not None:
            with self._lock, contextlib.suppress(Exception):  # no send is using it
                bus.shutdown()

    def _reopen(self) -> None:
        delay = 0.0
        while not self._closed.wait(delay):
            delay = self.retry_s
            try:
                new = self._opener()
            except Exception as e:  # noqa: BLE001 - not there yet: try again later
                log.debug("CAN bus %s: re-open failed: %s", self.name, e)
                continue
            self.reconnects += 1
            if self._on_reconnect is not None:
                self._on_reconnect()
            self._live(new)
            log.warning("CAN bus %s re-opened", self.name)
            return


def open_links(bus_cfgs: Sequence[Any], given: Sequence[can.BusABC] | None,
               on_frame: Callable[[int, can.Message], None],
               on_failure: Callable[[int, Exception], None] | None = None,
               on_reconnect: Callable[[int], None] | None = None,
               on_burst: Callable[[int], None] | None = None) -> list[BusLink]:
    """A started :class:`BusLink` per ``backend.can.buses`` entry (``on_*`` get the bus
    index), on the ``given`` open buses instead when there are some (never re-opened). Raises
    DriverError, with every link opened so far closed, when a bus cannot be opened."""
    links: list[BusLink] = []
    try:
        for i, b in enumerate(bus_cfgs):
            links.append(BusLink(
                b.name, None if given is not None else functools.partial(open_bus, b),
                functools.partial(on_frame, i), given[i] if given is not None else None,
                on_failure and functools.partial(on_failure, i),
                on_reconnect and functools.partial(on_reconnect, i),
                on_burst=on_burst and functools.partial(on_burst, i)))
    except DriverError:
        for link in links:
            link.close()
        raise
    return links


class CanJoints:
    """The MIT-mode joint nodes of ``backend.can`` (one per manipulator link, same order).

    ``open()`` opens the buses (one :class:`BusLink` each: receive thread, re-opened when it
    fails); ``start()`` enters motor mode; ``send_torques`` (real-time) sends one torque
    command per joint; ``stop()`` sends zero torque and exits motor mode; ``close()`` stops
    everything (safe twice). ``buses`` may hand in already open buses (tests) instead of
    opening those of the config (those are not re-opened when they fail).

    Latest state per joint (``copy_state``): ``q`` (rad), ``qdot`` (rad/s), ``tau`` (N m),
    ``stamp`` (s, ``time.monotonic()`` of the reply; ``nan`` = never). Counters in ``stats()``,
    among them ``bus_failures`` and ``reconnects`` (per bus failure and re-open) and
    ``motor_mode_lost`` (joints whose commands went unanswered for ``MOTOR_MODE_LOST_S``,
    asked to enter motor mode again; the joints of a re-opened bus are too, uncounted). While
    a bus is down its sends fail fast (``send_errors``).
    """

    def __init__(self, can_cfg: Any, buses: Sequence[can.BusABC] | None = None,
                 reply_timeout_s: float | None = None):
        self.cfg = can_cfg
        self.reply_timeout_s = (
            float(getattr(can_cfg, "reply_timeout_s", 0.05)) if reply_timeout_s is None
            else float(reply_timeout_s)
        )
        joints = can_cfg.joints
        self.n = n = len(joints)
        self.ranges = [JointRanges.from_config(j) for j in joints]
        self._bus_names = [b.name for b in can_cfg.buses]
        self._bus_of = [self._bus_names.index(j.bus) for j in joints]
        # (bus index, node id) -> joint index, for the replies
        self._joint_of = {(self._bus_of[i], j.node_id): i for i, j in enumerate(joints)}
        self._reply_id = int(can_cfg.reply_id)
        self._given = list(buses) if buses is not None else None
        self._links: list[BusLink] = []
        self._node_ids = frozenset(j.node_id for j in joints)
        self._lock = threading.Lock()
        self.q = np.zeros(n)
        self.qdot = np.zeros(n)
        self.tau = np.zeros(n)
        self.stamp = np.full(n, math.nan)
        self._sent = np.full(n, math.nan)  # monotonic time of the last command per joint
        # ... and of the first command since its last reply (nan: none is waiting for one)
        self._asked = np.full(n, math.nan)
        self.in_motor_mode = np.zeros(n, dtype=bool)  # answered an enter-motor-mode frame
        self._enter_sent = np.full(n, -math.inf)  # monotonic time of the last enter frame
        self._msgs = [
            can.Message(arbitration_id=j.node_id, is_extended_id=False, data=bytes(8))
            for j in joints
        ]
        self._batches: list[list[can.Message]] = [[] for _ in can_cfg.buses]  # per tick
        self._frames = TorqueFrames(self.ranges)
        self.counters = {
            "commands": 0, "replies": 0, "send_errors": 0, "error_frames": 0, "bus_off": 0,
            "short_frames": 0, "unknown_ids": 0, "unknown_nodes": 0, "foreign_commands": 0,
            "unanswered": 0, "bus_failures": 0, "reconnects": 0, "motor_mode_lost": 0,
            "replies_outside_motor_mode": 0,
        }
        self.unanswered = np.zeros(n, dtype=np.int64)  # commands not answered before the next
        self.active = False

    @property
    def buses(self) -> list[can.BusABC]:
        """The python-can buses in use now (empty before :meth:`open` and after :meth:`close`;
        a re-opened bus replaces the failed one)."""
        return [link.bus for link in self._links]

    @property
    def bus_ok(self) -> list[bool]:
        """Per bus: open and not failed (False while being re-opened)."""
        return [link.ok for link in self._links] or [False] * len(self._bus_names)

    # ------------------------------------------------------------------ lifecycle (not RT)

    def open(self) -> None:
        """Open the buses and start receiving (DriverError when a bus cannot be opened)."""
        if self._links:
            return
        self._links = open_links(
            self.cfg.buses, self._given,
            lambda i, msg: self._on_frame(i, msg, time.monotonic()),
            self._on_bus_error, self._on_reconnect)

    def start(self, wait_s: float = 0.0) -> list[int]:
        """Enter motor mode on every joint and wait up to ``wait_s`` (s) for each to reply;
        returns the indices of the joints that did not (not real-time). Those keep being asked
        by :meth:`send_torques` (a node may still be booting) and their state stays hidden
        (``stamp`` nan: stale to the daemon) until they answer an enter-motor-mode frame."""
        deadline = time.monotonic() + wait_s
        self.in_motor_mode[:] = False
        self.active = True
        while True:
            self._enter_motor_mode(self._silent())
            resend = time.monotonic() + ENTER_RETRY_S
            while time.monotonic() < min(resend, deadline):
                time.sleep(0.005)
                if not self._silent():
                    return []
            if time.monotonic() >= deadline:
                return self._silent()

    def _silent(self) -> list[int]:
        return [i for i in range(self.n) if not self.in_motor_mode[i]]

    def _enter_motor_mode(self, joints: Sequence[int]) -> bool:
        ok = self._special(ENTER_MOTOR_MODE, joints)
        self._enter_sent[list(joints)] = time.monotonic()
        return ok

    def stop(self) -> None:
        """Zero torque on every joint, then exit motor mode (the safe action; not real-time)."""
        if not self.buses:
            return
        self.send_torques(np.zeros(self.n))
        self._special(EXIT_MOTOR_MODE)
        self.active = False

    def close(self) -> None:
        """Stop receiving and shut the buses down (safe twice)."""
        for link in self._links:
            link.close()
        self._links = []

    def _special(self, data: bytes, joints: Sequence[int] | None = None) -> bool:
        ok = True
        for i in range(self.n) if joints is None else joints:
            ok &= self._send(self._bus_of[i], can.Message(
                arbitration_id=self.cfg.joints[i].node_id, is_extended_id=False, data=data))
        return ok

    # ------------------------------------------------------------------ real-time path

    def send_torques(self, tau: np.ndarray) -> bool:
        """One MIT command per joint in motor mode: ``kp = kd = 0``, torque feed-forward
        ``tau`` (N m); the others are asked to enter motor mode again (every ENTER_RETRY_S).
        A joint that has answered none of its commands for MOTOR_MODE_LOST_S is taken out of
        motor mode first (silence while nothing is sent is no sign of a reboot).
        Real-time: never raises nor waits for a failed bus; False when any frame could not be
        sent."""
        now = time.monotonic()
        ok = True
        with self._lock:
            unanswered = self._sent > self.stamp  # NaN stamps compare False: never answered
            unanswered |= np.isnan(self.stamp) & ~np.isnan(self._sent)
            self.unanswered += unanswered
            self.counters["unanswered"] += int(unanswered.sum())
            # a node that rebooted is limp and silent until asked again; under the lock, as
            # an acknowledgement sets in_motor_mode and stamp together
            lost = self.in_motor_mode & (now - self._asked >= MOTOR_MODE_LOST_S)  # nan: False
            if lost.any():
                self.in_motor_mode[lost] = False
                self._asked[lost] = math.nan
                self.counters["motor_mode_lost"] += int(lost.sum())
            moving = self.in_motor_mode.copy()  # one view of the modes for the whole tick
            np.fmin(self._asked, now, out=self._asked, where=moving)  # fmin(nan, now) = now
        retry = [i for i in range(self.n)
                 if not moving[i] and now - self._enter_sent[i] >= ENTER_RETRY_S]
        if retry and self.active:
            ok &= self._enter_motor_mode(retry)
        batches, frames = self._batches, self._frames
        frames.prepare(tau)
        for i in range(self.n):
            if not moving[i]:
                # no torque to a joint that has not acknowledged motor mode: a node replies to
                # every frame, so only then does a reply prove that the enter frame arrived
                continue
            msg = self._msgs[i]
            msg.data = frames.data(i)
            batches[self._bus_of[i]].append(msg)
        for bus_index, batch in enumerate(batches):  # one write per bus for all its frames
            if batch:
                ok &= self._send_many(bus_index, batch)
                batch.clear()
        self._sent[moving] = now
        self.counters["commands"] += int(moving.sum())
        return ok

    def _send(self, bus_index: int, msg: can.Message) -> bool:
        return self._send_many(bus_index, (msg,))

    def _send_many(self, bus_index: int, msgs: Sequence[can.Message]) -> bool:
        if self._links and self._links[bus_index].send_many(msgs):
            return True
        self.counters["send_errors"] += len(msgs)
        return False

    def copy_state(self, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray,
                   stamp: np.ndarray) -> None:
        """Copy the latest joint state into the given arrays (real-time)."""
        with self._lock:
            q[:] = self.q
            qdot[:] = self.qdot
            tau[:] = self.tau
            stamp[:] = self.stamp

    def timed_out(self, now: float | None = None) -> list[int]:
        """Joints without a reply for ``reply_timeout_s`` (or never), at ``time.monotonic()``
        ``now``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            return [i for i in range(self.n) if not now - self.stamp[i] <= self.reply_timeout_s]

    def stats(self) -> dict[str, Any]:
        """Counters, per-joint unanswered commands and bus health (not real-time)."""
        return {**self.counters, "unanswered_per_joint": self.unanswered.tolist(),
                "bus_ok": dict(zip(self._bus_names, self.bus_ok, strict=True)),
                "timed_out": self.timed_out()}

    # ------------------------------------------------------------------ receive thread

    def _on_frame(self, bus_index: int, msg: can.Message, now: float) -> None:
        c = self.counters
        if msg.is_error_frame:
            c["error_frames"] += 1
            if msg.arbitration_id & _CAN_ERR_BUSOFF:
                c["bus_off"] += 1
                log.error("CAN bus %s: bus-off", self._bus_names[bus_index])
            return
        if msg.arbitration_id != self._reply_id or msg.is_extended_id or msg.is_remote_frame:
            if msg.arbitration_id in self._node_ids and not msg.is_extended_id:
                c["foreign_commands"] += 1  # another controller commands our joints
            else:
                c["unknown_ids"] += 1
            return
        data = msg.data
        if len(data) < REPLY_DLC:
            c["short_frames"] += 1
            return
        i = self._joint_of.get((bus_index, data[0]))
        if i is None:
            c["unknown_nodes"] += 1
            return
        p, v, t = decode_reply(self.ranges[i], data)
        if not self.in_motor_mode[i] and now - self._enter_sent[i] > ENTER_ACK_S:
            c["replies_outside_motor_mode"] += 1
            return  # its torque commands are not being applied: keep its state stale
        with self._lock:
            self.q[i] = p
            self.qdot[i] = v
            self.tau[i] = t
            self.stamp[i] = now
            self.in_motor_mode[i] = True
            self._asked[i] = math.nan
        c["replies"] += 1

    def _on_bus_error(self, bus_index: int, exc: Exception) -> None:
        # its joints keep their mode until re-opened (or silent for MOTOR_MODE_LOST_S)
        self.counters["bus_failures"] += 1

    def _on_reconnect(self, bus_index: int) -> None:
        # the nodes may have lost power or their command timeout passed: ask them again
        self.counters["reconnects"] += 1
        self._forget_motor_mode(bus_index)

    def _forget_motor_mode(self, bus_index: int) -> None:
        on_bus = np.array(self._bus_of) == bus_index
        with self._lock:
            self.in_motor_mode[on_bus] = False
            self._asked[on_bus] = math.nan
            self._enter_sent[on_bus] = -math.inf  # the next tick asks at once
