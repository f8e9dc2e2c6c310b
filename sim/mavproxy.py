"""A fault-injecting UDP proxy between the HIL sim-server and the daemon's MAVLink link.

    sim (udpout:127.0.0.1:<proxy.port>)  ->  MavProxy  ->  daemon (udpin:127.0.0.1:<daemon_port>)

Loopback only, one background thread (``selectors``, no polling). Datagrams from the sim go
to the daemon from a second, daemon-side socket; what the daemon sends back to that socket
(HEARTBEAT, SET_MESSAGE_INTERVAL, MANUAL_CONTROL: pymavlink's ``udpin`` answers the last
sender) goes to the last sim address seen, untouched. Faults (:class:`MavFaults`, changeable
at any time with :meth:`MavProxy.set_faults`) act on the sim -> daemon direction only, in this
order, each decided per datagram by a seeded RNG:

- ``block``: every datagram is discarded (e.g. while a log is injected in the sim's place);
- :meth:`MavProxy.freeze`: every datagram is discarded for ``duration_s`` (a held one too),
  then traffic resumes: the daemon sees a gap, not a burst;
- ``drop``: the datagram is lost with this probability;
- ``nan``: each ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ODOMETRY in it, with
  this probability, gets every float field (arrays included) set to NaN and is re-packed with
  its original system id, component id, sequence number and protocol version and a valid CRC:
  a well-formed message with NaN fields. Frames with a bad CRC or a signature are left alone;
- ``duplicate``: the datagram is sent twice, back to back;
- ``reorder``: the datagram is held back and sent right after the next one that is forwarded
  (one held at a time; held longer than ``REORDER_HOLD_MAX_S`` it goes alone, late).

:meth:`MavProxy.inject_tlog` replays a tlog's raw records (BAD_DATA ones included) at their
recorded spacing from the daemon-side socket, so the daemon's replies still reach the sim.
Injected records bypass all faults.
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import random
import selectors
import socket
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _mavlink

REORDER_HOLD_MAX_S = 0.5  # a held datagram without a successor is sent late rather than lost
NAN_MESSAGES = frozenset((_mavlink.MAVLINK_MSG_ID_ATTITUDE,
                          _mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                          _mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                          _mavlink.MAVLINK_MSG_ID_ODOMETRY))
_V1, _V2 = 0xFE, 0xFD
_COUNTERS = ("from_sim", "to_daemon", "to_sim", "dropped", "duplicated", "reordered",
             "nan_messages", "frozen_dropped", "blocked", "injected")


def frame_length(buf: bytes, i: int) -> int | None:
    """Length of the MAVLink frame whose magic is at ``buf[i]`` (by its header, signature
    included), or None if ``buf[i]`` is not a magic byte or the header is cut."""
    if buf[i] == _V2 and i + 2 < len(buf):
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
    if buf[i] == _V1 and i + 1 < len(buf):
        return 8 + buf[i + 1]
    return None


def ardusub_tlogs() -> Path:
    """The real ArduSub logs shipped beside the checkout (``../shared/data/ardusub-tlogs``;
    ``/work/shared/...`` when the checkout is elsewhere, e.g. a CI clone)."""
    local = Path(__file__).resolve().parents[2] / "shared" / "data" / "ardusub-tlogs"
    return local if local.is_dir() else Path("/work/shared/data/ardusub-tlogs")


def tlog_records(path: Path | str) -> list[tuple[float, bytes]]:
    """(time s, raw packet) records of a tlog: 8-byte big-endian microseconds + one packet."""
    buf = Path(path).read_bytes()
    out, i = [], 0
    while i + 10 < len(buf):
        size = frame_length(buf, i + 8)
        if size is None:
            i += 1  # not a record here: resynchronise byte by byte
            continue
        out.append((struct.unpack(">Q", buf[i:i + 8])[0] * 1e-6, buf[i + 8:i + 8 + size]))
        i += 8 + size
    return out


def _probability(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"MavFaults.{name} must be a probability in [0, 1], got {value!r}")


@dataclass(frozen=True)
class MavFaults:
    """The faults of :class:`MavProxy` (see the module docstring); probabilities per datagram
    (``nan``: per state message). ``seed`` reseeds the proxy's RNG when the faults are set."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    nan: float = 0.0
    block: bool = False
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder", "nan"):
            _probability(name, getattr(self, name))
        if not isinstance(self.block, bool):
            raise ValueError(f"MavFaults.block must be a bool, got {self.block!r}")
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, int)):
            raise ValueError(f"MavFaults.seed must be an int or None, got {self.seed!r}")


class MavProxy:
    """The fault-injecting proxy (see the module docstring). Binds at construction (``port``
    0 = a free one; the bound port is :attr:`port`); :meth:`start` starts the thread."""

    def __init__(self, daemon_port: int, host: str = "127.0.0.1", port: int = 0,
                 faults: MavFaults | None = None):
        addr = socket.gethostbyname(host)
        if not ipaddress.ip_address(addr).is_loopback:
            raise ValueError(f"MavProxy is loopback only, got host {host!r}")
        if not 0 < int(daemon_port) < 65536:
            raise ValueError(f"daemon_port must be 1..65535, got {daemon_port!r}")
        self.daemon = (addr, int(daemon_port))
        self._sim_sock = self._bind(addr, port)
        try:
            self._daemon_sock = self._bind(addr, 0)
        except OSError:
            self._sim_sock.close()
            raise
        self.port: int = self._sim_sock.getsockname()[1]
        self._wake_r, self._wake_w = socket.socketpair()
        self._faults = MavFaults()
        self._rng = random.Random()
        self.set_faults(faults or MavFaults())
        self._frozen_until = -math.inf
        self._sim_addr: tuple[str, int] | None = None
        self._held: tuple[bytes, int, float] | None = None  # (datagram, copies, deadline)
        self._packer = _mavlink.MAVLink(None)  # re-packs NaN messages
        self._parser = _mavlink.MAVLink(None)  # decodes single frames (CRC checked)
        self._counters = dict.fromkeys(_COUNTERS, 0)
        self._lock = threading.Lock()  # counters (the proxy and the injection threads)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._injectors: list[threading.Thread] = []
        self._closed = False

    @staticmethod
    def _bind(host: str, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        return sock

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> MavProxy:
        """Start the proxy thread (once); returns self."""
        if self._closed:
            raise RuntimeError("MavProxy is stopped")
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mavproxy", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the proxy and injection threads, join them, close the sockets (safe twice)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for t in self._injectors:
            t.join(timeout=2.0)
        for sock in (self._sim_sock, self._daemon_sock, self._wake_r, self._wake_w):
            sock.close()

    def __enter__(self) -> MavProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> dict[str, int]:
        """Counters (datagrams; ``nan_messages``: messages; ``injected``: tlog records):
        ``from_sim`` received from the sim, ``to_daemon`` forwarded to the daemon (copies
        included), ``to_sim`` replies forwarded, ``dropped``, ``duplicated``, ``reordered``,
        ``nan_messages``, ``frozen_dropped``, ``blocked``, ``injected``; and ``held``, the
        datagrams held back for reordering now (0 or 1)."""
        with self._lock:
            return {**self._counters, "held": int(self._held is not None)}

    # ------------------------------------------------------------------ faults

    def set_faults(self, faults: MavFaults) -> None:
        """Replace the faults (any thread, any time); a ``seed`` reseeds the RNG."""
        if not isinstance(faults, MavFaults):
            raise ValueError(f"faults must be a MavFaults, got {faults!r}")
        if faults.seed is not None:
            self._rng = random.Random(faults.seed)
        self._faults = faults  # one reference assignment: the proxy thread sees old or new

    @property
    def faults(self) -> MavFaults:
        return self._faults

    def freeze(self, duration_s: float) -> None:
        """Let nothing from the sim reach the daemon for ``duration_s`` (s) from now."""
        if not (isinstance(duration_s, (int, float)) and 0.0 <= duration_s < math.inf):
            raise ValueError(f"freeze duration must be finite and >= 0, got {duration_s!r}")
        self._frozen_until = max(self._frozen_until, time.monotonic() + duration_s)
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")  # a held datagram must not slip out during the freeze

    def inject_tlog(self, path: Path | str, start: int = 0, stop: int | None = None,
                    speed: float = 1.0) -> threading.Thread:
        """Replay records ``start:stop`` of the tlog ``path`` (raw bytes, BAD_DATA included)
        to the daemon at their recorded spacing / ``speed``, from the daemon-side socket, in
        a background thread (returned, started; ended early by :meth:`stop`)."""
        if not (isinstance(speed, (int, float)) and 0.0 < speed < math.inf):
            raise ValueError(f"speed must be finite and > 0, got {speed!r}")
        if self._closed:
            raise RuntimeError("MavProxy is stopped")
        records = tlog_records(path)[start:stop]  # read here: a bad path raises in the caller
        t = threading.Thread(target=self._inject, args=(records, float(speed)),
                             name="mavproxy-inject", daemon=True)
        self._injectors = [x for x in self._injectors if x.is_alive()] + [t]
        t.start()
        return t

    def _inject(self, records: list[tuple[float, bytes]], speed: float) -> None:
        if not records:
            return
        t_log0, t0 = records[0][0], time.monotonic()
        for t, pkt in records:
            delay = (t - t_log0) / speed - (time.monotonic() - t0)
            if (delay > 0 and self._stop.wait(delay)) or self._stop.is_set():
                return
            if self._sendto(self._daemon_sock, pkt, self.daemon):
                self._count("injected")

    # ------------------------------------------------------------------ proxy thread

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counters[name] += n

    @staticmethod
    def _sendto(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> bool:
        try:
            sock.sendto(data, addr)
            return True
        except OSError:  # closed, full buffer, or an ICMP error of an earlier datagram
            return False

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._sim_sock, selectors.EVENT_READ, self._from_sim)
        sel.register(self._daemon_sock, selectors.EVENT_READ, self._from_daemon)
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            while not self._stop.is_set():
                timeout = None
                if self._held is not None:
                    timeout = max(self._held[2] - time.monotonic(), 0.0)
                for key, _ in sel.select(timeout):
                    if key.data is None:
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(64)
                    else:
                        self._drain(key.fileobj, key.data)
                self._expire_held(time.monotonic())
        finally:
            sel.close()

    def _drain(self, sock: Any, handler: Any) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # an ICMP error of an earlier send: keep serving
                continue
            except OSError:
                return
            handler(data, addr)

    def _from_daemon(self, data: bytes, addr: tuple[str, int]) -> None:
        if self._sim_addr is not None and self._sendto(self._sim_sock, data, self._sim_addr):
            self._count("to_sim")

    def _from_sim(self, data: bytes, addr: tuple[str, int]) -> None:
        self._sim_addr = addr
        self._apply_faults(data)
        # counted last: once from_sim says n, the fate of those n datagrams is in the counters
        self._count("from_sim")

    def _apply_faults(self, data: bytes) -> None:
        f, rng, now = self._faults, self._rng, time.monotonic()
        if f.block:
            self._count("blocked")
            return
        if now < self._frozen_until:
            self._count("frozen_dropped")
            return
        if rng.random() < f.drop:
            self._count("dropped")
            return
        if f.nan > 0.0:
            data = self._nan_fields(data, f.nan, rng)
        copies = 2 if rng.random() < f.duplicate else 1
        if copies == 2:
            self._count("duplicated")
        if self._held is None and rng.random() < f.reorder:
            self._held = (data, copies, now + REORDER_HOLD_MAX_S)
            self._count("reordered")
            return
        self._forward(data, copies)
        if self._held is not None:
            self._forward(self._held[0], self._held[1])
            self._held = None  # cleared once sent: stats() shows it held or sent, never neither

    def _forward(self, data: bytes, copies: int) -> None:
        for _ in range(copies):
            if self._sendto(self._daemon_sock, data, self.daemon):
                self._count("to_daemon")

    def _expire_held(self, now: float) -> None:
        if self._held is None:
            return
        if self._faults.block or now < self._frozen_until:
            self._count("blocked" if self._faults.block else "frozen_dropped")
            self._held = None
        elif now >= self._held[2]:
            self._forward(self._held[0], self._held[1])
            self._held = None

    def _nan_fields(self, data: bytes, p: float, rng: random.Random) -> bytes:
        """``data`` with each state message replaced, with probability ``p``, by its NaN copy."""
        out, i, n = bytearray(), 0, len(data)
        while i < n:
            size = frame_length(data, i)
            if size is None or i + size > n:
                out.append(data[i])  # not a (whole) frame: bytes pass through as they are
                i += 1
                continue
            frame = data[i:i + size]
            if self._msg_id(frame) in NAN_MESSAGES and rng.random() < p:
                nan = self._nan_frame(frame)
                if nan is not None:
                    frame = nan
                    self._count("nan_messages")
            out += frame
            i += size
        return bytes(out)

    @staticmethod
    def _msg_id(frame: bytes) -> int | None:
        if frame[0] == _V1:
            return frame[5] if len(frame) > 5 else None
        if len(frame) > 9 and not frame[2] & 1:  # signed: cannot be re-signed, left alone
            return frame[7] | frame[8] << 8 | frame[9] << 16
        return None

    def _nan_frame(self, frame: bytes) -> bytes | None:
        try:
            msg = self._parser.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - bad CRC or length: pass it on untouched
            return None
        for name, kind in zip(msg.fieldnames, msg.fieldtypes, strict=True):
            if kind in ("float", "double"):
                value = getattr(msg, name)
                setattr(msg, name, [math.nan] * len(value) if isinstance(value, list)
                        else math.nan)
        pk = self._packer
        pk.srcSystem, pk.srcComponent, pk.seq = (msg.get_srcSystem(), msg.get_srcComponent(),
                                                 msg.get_seq())
        return msg.pack(pk, force_mavlink1=frame[0] == _V1)
