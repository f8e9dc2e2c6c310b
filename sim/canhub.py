"""A loopback CAN bus for machines without SocketCAN: a socketcand-protocol hub (docs/protocols.md).

Every TCP client speaks the socketcand ASCII protocol as python-can's ``socketcand`` interface
does: the hub greets with ``< hi >``; ``< open CHANNEL >`` and ``< rawmode >`` are answered
with ``< ok >``; then each ``< send ID LEN B0 B1 ... >`` (hex) of a client in raw mode is
forwarded to every OTHER raw-mode client on the same channel as
``< frame ID SEC.USEC DATAHEX >`` (11-bit ids as 3 hex digits, 29-bit as 8). Channels are
separate buses. A malformed or unknown command is dropped and counted; a client whose output
backs up beyond ``max_backlog`` bytes loses frames (counted) instead of stalling the bus.
python-can's client reads the ``< ok >`` of ``< rawmode >`` with one ``recv`` and fails when a
frame shares it, so a client receives frames only ``grace_s`` after entering raw mode (frames
in between are not delivered to it and are counted as dropped).

Fault injection (:class:`HubFaults`, :meth:`CanHub.set_faults` from any thread while serving):
each delivery of a frame to a client may be lost (``drop``), delayed (``delay_s`` plus a
uniform ``0..jitter_s``; with a constant delay only, each client still gets its frames in
order) or held back and delivered right after the next frame to the same client
(``reorder``; one with no next frame within ``REORDER_HOLD_S`` goes alone); frames to the
``silent_nodes`` (11-bit ids) are never delivered. :meth:`CanHub.bus_off` sends every
raw-mode client a bus-off error frame (``< error 20000040 SEC.USEC >``, which python-can's
client turns into an error frame with arbitration id ``0x40`` = CAN_ERR_BUSOFF) and forwards
nothing for a while, as a controller that is bus-off until its restart. Every fault is counted
in :meth:`CanHub.stats`, per delivery (one frame to one client).

The hub binds to loopback by default and runs in one thread (``selectors``, with a heap of
timed deliveries): :meth:`CanHub.serve_forever` in the foreground (``uvmsd canhub``) or
:meth:`CanHub.start` in a background thread (tests).
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import math
import random
import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536
BUS_OFF_ERROR = 0x20000040  # CAN_ERR_FLAG | CAN_ERR_BUSOFF (linux/can/error.h)
REORDER_HOLD_S = 0.05  # s a frame held back for reordering waits for a next frame at most


@dataclass(frozen=True)
class HubFaults:
    """Faults the hub injects: ``drop`` and ``reorder`` are probabilities per delivery,
    ``delay_s`` + uniform ``0..jitter_s`` the extra latency of every delivery (s), frames to the
    ``silent_nodes`` (11-bit arbitration ids) are never delivered; ``seed`` seeds the draws
    (``None``: unseeded). Out-of-range values raise ValueError."""

    drop: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder: float = 0.0
    silent_nodes: frozenset[int] = frozenset()
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("drop", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:  # NaN fails too
                raise ValueError(f"HubFaults.{name}: expected a probability in [0, 1], "
                                 f"found {getattr(self, name)!r}")
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"HubFaults.{name}: expected a finite time >= 0 s, "
                                 f"found {value!r}")
        nodes = frozenset(int(n) for n in self.silent_nodes)
        if any(not 0 <= n <= 0x7FF for n in nodes):
            raise ValueError(f"HubFaults.silent_nodes: expected 11-bit ids (0..0x7FF), found "
                             f"{sorted(nodes)}")
        object.__setattr__(self, "silent_nodes", nodes)


@dataclass
class _Client:
    sock: socket.socket
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    channel: str | None = None
    raw_since: float = float("inf")  # monotonic time it entered raw mode
    writing: bool = False
    held: tuple[int, bytes] | None = None  # (timer seq, frame line) held back for reordering


def parse_send(body: list[str]) -> tuple[str, bytes] | None:
    """``ID LEN B0 ...`` of a ``< send >`` command -> (normalized id text, data), or None when
    malformed (id not hex or too large, LEN not 0..8 or not the number of bytes given)."""
    if len(body) < 2:
        return None
    ident, length, *data = body
    try:
        can_id = int(ident, 16)
        n = int(length, 16)
        payload = bytes(int(b, 16) for b in data)
    except ValueError:
        return None
    extended = len(ident) > 3
    if can_id > (0x1FFFFFFF if extended else 0x7FF) or not 0 <= n <= 8 or len(payload) != n:
        return None
    return (f"{can_id:08X}" if extended else f"{can_id:03X}"), payload


def frame_message(ident: str, data: bytes, t: float) -> bytes:
    """The ``< frame ID SEC.USEC DATAHEX >`` line a socketcand server sends (``t`` in s)."""
    sec = int(t)
    usec = int((t - sec) * 1e6)
    # an empty payload still gets its field (python-can's parser expects three fields)
    return f"< frame {ident} {sec}.{usec:06d} {data.hex().upper()} >".encode("ascii")


def error_message(error_id: int, t: float) -> bytes:
    """The ``< error ID SEC.USEC >`` line of an error frame (``error_id``: socketcan error
    class bits with CAN_ERR_FLAG, ``t`` in s)."""
    sec = int(t)
    return f"< error {error_id:08X} {sec}.{int((t - sec) * 1e6):06d} >".encode("ascii")


class CanHub:
    """The hub: ``host``/``port`` to listen on (``port`` 0 = any free port, see ``.port``),
    ``faults`` to inject from the start."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 max_backlog: int = 1 << 20, grace_s: float = 0.05,
                 faults: HubFaults | None = None):
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind((host, port))
        self._server.listen(16)
        self._server.setblocking(False)
        self.host, self.port = self._server.getsockname()[:2]
        self.max_backlog = max_backlog
        self.grace_s = grace_s
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._server, selectors.EVENT_READ, None)
        self._clients: dict[socket.socket, _Client] = {}
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)  # a wake-up from another thread never waits
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread: threading.Thread | None = None
        # swapped whole (one assignment) by set_faults from any thread; the draws stay on the
        # serving thread
        self._faults = self._fault_state(faults or HubFaults())
        self._timers: list[tuple[float, int, _Client, bytes | None]] = []  # due, seq, to, line
        self._seq = itertools.count()
        self._bus_off_requests: deque[float] = deque()  # monotonic ends, from any thread
        self._bus_off_until = -math.inf
        # clients with output queued in this pass of the loop, written at its end: a burst of
        # frames (a tick's commands, a node's replies) leaves in one write, not one per frame
        self._dirty: dict[socket.socket, _Client] = {}
        self.frames_in = 0
        self.payload_bytes = 0
        self.frames_out = 0
        self.dropped = 0
        self.malformed = 0
        self.fault_dropped = 0
        self.fault_delayed = 0
        self.fault_reordered = 0
        self.fault_silenced = 0
        self.bus_off_dropped = 0
        self.bus_off_events = 0

    # ------------------------------------------------------------------ running

    def start(self) -> CanHub:
        """Serve in a background thread; returns self."""
        self._thread = threading.Thread(target=self.serve_forever, name="canhub", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close every socket (safe twice)."""
        self._stop.set()
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
            self._thread = None

    def __enter__(self) -> CanHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Run until :meth:`stop` (blocking)."""
        try:
            while not self._stop.is_set():
                timeout = 0.5
                if self._timers:
                    timeout = min(timeout, max(self._timers[0][0] - time.monotonic(), 0.0))
                for key, events in self._sel.select(timeout=timeout):
                    if key.data is None:
                        self._accept()
                    elif key.data == "wake":
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(64)
                    else:
                        self._service(key.data, events)
                while self._bus_off_requests:
                    self._enter_bus_off(self._bus_off_requests.popleft())
                self._run_timers()
                dirty, self._dirty = self._dirty, {}
                for client in dirty.values():
                    if self._clients.get(client.sock) is client:
                        self._flush(client)
        finally:
            self._close_all()

    def set_faults(self, faults: HubFaults) -> None:
        """Inject ``faults`` from now on (any thread; a new random generator from
        ``faults.seed``). Deliveries already delayed keep their time."""
        self._faults = self._fault_state(faults)
        self._wake()

    @property
    def faults(self) -> HubFaults:
        """The faults in force."""
        return self._faults[0]

    def bus_off(self, duration_s: float) -> None:
        """Go bus-off now for ``duration_s`` (s; any thread): every raw-mode client gets a
        bus-off error frame, and no frame is delivered until the time is over."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"bus_off: expected a finite duration >= 0 s, found {duration_s!r}")
        self._bus_off_requests.append(time.monotonic() + duration_s)
        self._wake()

    def stats(self) -> dict[str, int]:
        """Clients, frames received (and their data bytes) and delivered, frames dropped for
        slow or new clients, malformed commands, the monotonic time (s), and the injected
        faults: deliveries lost (``fault_dropped``), delayed, held back (``fault_reordered``),
        not made to a silent node (``fault_silenced``) or while bus-off (``bus_off_dropped``),
        and the bus-off events."""
        return {"clients": len(self._clients), "frames_in": self.frames_in,
                "payload_bytes": self.payload_bytes, "monotonic": time.monotonic(),
                "frames_out": self.frames_out, "dropped": self.dropped,
                "malformed": self.malformed, "fault_dropped": self.fault_dropped,
                "fault_delayed": self.fault_delayed, "fault_reordered": self.fault_reordered,
                "fault_silenced": self.fault_silenced, "bus_off_dropped": self.bus_off_dropped,
                "bus_off_events": self.bus_off_events}

    # ------------------------------------------------------------------ internals

    @staticmethod
    def _fault_state(faults: HubFaults) -> tuple[HubFaults, random.Random]:
        if not isinstance(faults, HubFaults):
            raise TypeError(f"expected HubFaults, found {type(faults).__name__}")
        return faults, random.Random(faults.seed)

    def _wake(self) -> None:
        with contextlib.suppress(OSError):  # full (a wake-up is pending anyway) or closed
            self._wake_w.send(b"x")

    def _accept(self) -> None:
        try:
            sock, _ = self._server.accept()
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock)
        self._clients[sock] = client
        self._sel.register(sock, selectors.EVENT_READ, client)
        self._queue(client, b"< hi >")

    def _service(self, client: _Client, events: int) -> None:
        if events & selectors.EVENT_WRITE:
            self._flush(client)
        if not events & selectors.EVENT_READ:
            return
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        client.inbuf += data
        self._parse(client)

    def _parse(self, client: _Client) -> None:
        buf = client.inbuf
        while True:
            start = buf.find(b"<")
            if start < 0:
                buf.clear()
                return
            end = buf.find(b">", start)
            if end < 0:
                if len(buf) - start > 256:  # no command is that long: resynchronize
                    self.malformed += 1
                    buf.clear()
                else:
                    del buf[:start]
                return
            words = buf[start + 1:end].decode("ascii", "replace").split()
            del buf[:end + 1]
            self._command(client, words)

    def _command(self, client: _Client, words: list[str]) -> None:
        if not words:
            self.malformed += 1
            return
        verb, body = words[0], words[1:]
        if verb == "open" and len(body) == 1:
            client.channel = body[0]
            self._queue(client, b"< ok >")
        elif verb == "rawmode" and client.channel is not None:
            client.raw_since = time.monotonic()
            self._queue(client, b"< ok >")
        elif verb == "send" and client.raw_since < float("inf"):
            parsed = parse_send(body)
            if parsed is None:
                self.malformed += 1
                return
            self.frames_in += 1
            self.payload_bytes += len(parsed[1])
            self._forward(client, *parsed)
        else:
            self.malformed += 1

    def _forward(self, sender: _Client, ident: str, data: bytes) -> None:
        """Deliver a frame to every other raw-mode client of the sender's channel, through the
        faults."""
        faults, rng = self._faults
        now = time.monotonic()
        line = frame_message(ident, data, time.time())
        ready = now - self.grace_s
        silenced = len(ident) == 3 and int(ident, 16) in faults.silent_nodes
        bus_off = now < self._bus_off_until
        for other in list(self._clients.values()):
            if other is sender or other.channel != sender.channel:
                continue
            if other.raw_since > ready:
                if other.raw_since < float("inf"):
                    self.dropped += 1
                continue
            if silenced:
                self.fault_silenced += 1
            elif bus_off:
                self.bus_off_dropped += 1
            elif faults.drop and rng.random() < faults.drop:
                self.fault_dropped += 1
            else:
                lag = faults.delay_s + (rng.uniform(0.0, faults.jitter_s) if faults.jitter_s
                                        else 0.0)
                if lag > 0.0:
                    self.fault_delayed += 1
                    # (due, seq): equal delays keep the order of arrival
                    heapq.heappush(self._timers, (now + lag, next(self._seq), other, line))
                else:
                    self._deliver(other, line)

    def _deliver(self, client: _Client, line: bytes) -> None:
        """Deliver now, unless this one is held back for reordering; a held one goes right
        after."""
        faults, rng = self._faults
        if client.held is None and faults.reorder and rng.random() < faults.reorder:
            seq = next(self._seq)
            client.held = (seq, line)
            self.fault_reordered += 1
            heapq.heappush(self._timers, (time.monotonic() + REORDER_HOLD_S, seq, client, None))
            return
        self._emit(client, line)
        if client.held is not None:
            self._emit(client, client.held[1])
            client.held = None

    def _emit(self, client: _Client, line: bytes) -> None:
        if self._clients.get(client.sock) is not client:
            return  # gone while its frame was delayed
        if len(client.outbuf) > self.max_backlog:
            self.dropped += 1
            return
        self._queue(client, line)
        self.frames_out += 1

    def _run_timers(self) -> None:
        now = time.monotonic()
        while self._timers and self._timers[0][0] <= now:
            _, seq, client, line = heapq.heappop(self._timers)
            if line is None:  # a held frame that no next frame came to carry
                if client.held is None or client.held[0] != seq:
                    continue
                line, client.held = client.held[1], None
                if now < self._bus_off_until:
                    self.bus_off_dropped += 1
                else:
                    self._emit(client, line)
            elif now < self._bus_off_until:
                self.bus_off_dropped += 1
            else:
                self._deliver(client, line)

    def _enter_bus_off(self, until: float) -> None:
        self._bus_off_until = max(self._bus_off_until, until)
        self.bus_off_events += 1
        line = error_message(BUS_OFF_ERROR, time.time())
        ready = time.monotonic() - self.grace_s
        for client in list(self._clients.values()):
            if client.raw_since <= ready:  # python-can reads the rawmode < ok > alone
                self._queue(client, line)

    def _queue(self, client: _Client, line: bytes) -> None:
        client.outbuf += line
        if not client.writing:  # else the selector says when it can take more
            self._dirty[client.sock] = client

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.outbuf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(client)
            return
        del client.outbuf[:sent]
        writing = bool(client.outbuf)
        if writing != client.writing and client.sock in self._clients:
            client.writing = writing
            events = selectors.EVENT_READ | (selectors.EVENT_WRITE if writing else 0)
            self._sel.modify(client.sock, events, client)

    def _drop(self, client: _Client) -> None:
        if self._clients.pop(client.sock, None) is None:
            return
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(client.sock)
        client.sock.close()

    def _close_all(self) -> None:
        # the listening socket first: a client that reconnects as soon as it is dropped finds
        # the hub gone, not half-way down
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(self._server)
        self._server.close()
        for client in list(self._clients.values()):
            self._drop(client)
        for s in (self._wake_r, self._wake_w):
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(s)
            s.close()
        self._sel.close()
