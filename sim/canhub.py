"""A loopback CAN bus for machines without SocketCAN: a socketcand-protocol hub (DESIGN.md §7).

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

The hub binds to loopback by default and runs in one thread (``selectors``):
:meth:`CanHub.serve_forever` in the foreground (``uvmsd canhub``) or :meth:`CanHub.start` in
a background thread (tests).
"""

from __future__ import annotations

import contextlib
import logging
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536


@dataclass
class _Client:
    sock: socket.socket
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    channel: str | None = None
    raw_since: float = float("inf")  # monotonic time it entered raw mode
    writing: bool = False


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


class CanHub:
    """The hub: ``host``/``port`` to listen on (``port`` 0 = any free port, see ``.port``)."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 max_backlog: int = 1 << 20, grace_s: float = 0.05):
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
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread: threading.Thread | None = None
        self.frames_in = 0
        self.payload_bytes = 0
        self.frames_out = 0
        self.dropped = 0
        self.malformed = 0

    # ------------------------------------------------------------------ running

    def start(self) -> CanHub:
        """Serve in a background thread; returns self."""
        self._thread = threading.Thread(target=self.serve_forever, name="canhub", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close every socket (safe twice)."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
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
                for key, events in self._sel.select(timeout=0.5):
                    if key.data is None:
                        self._accept()
                    elif key.data == "wake":
                        self._wake_r.recv(64)
                    else:
                        self._service(key.data, events)
        finally:
            self._close_all()

    def stats(self) -> dict[str, int]:
        """Clients, frames received (and their data bytes) and delivered, frames dropped for
        slow or new clients, malformed commands, and the monotonic time (s)."""
        return {"clients": len(self._clients), "frames_in": self.frames_in,
                "payload_bytes": self.payload_bytes, "monotonic": time.monotonic(),
                "frames_out": self.frames_out, "dropped": self.dropped,
                "malformed": self.malformed}

    # ------------------------------------------------------------------ internals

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
            line = frame_message(*parsed, time.time())
            ready = time.monotonic() - self.grace_s
            for other in list(self._clients.values()):
                if other is not client and other.channel == client.channel:
                    if other.raw_since > ready:
                        if other.raw_since < float("inf"):
                            self.dropped += 1
                        continue
                    if len(other.outbuf) > self.max_backlog:
                        self.dropped += 1
                        continue
                    self._queue(other, line)
                    self.frames_out += 1
        else:
            self.malformed += 1

    def _queue(self, client: _Client, line: bytes) -> None:
        pending = bool(client.outbuf)
        client.outbuf += line
        if not pending:
            self._flush(client)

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
        for client in list(self._clients.values()):
            self._drop(client)
        for s in (self._server, self._wake_r, self._wake_w):
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(s)
            s.close()
        self._sel.close()
