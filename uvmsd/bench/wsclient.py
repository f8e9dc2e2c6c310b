"""A minimal Foxglove WebSocket client from the specifications alone (no SDK): RFC 6455 framing
over a plain socket and the messages of ws-protocol v1 (``docs/spec.md``, subprotocol
``foxglove.websocket.v1``).

The handshake offers ``foxglove.websocket.v1`` and ``foxglove.sdk.v1``, as the Foxglove app
does: foxglove-sdk 0.30's server accepts only the latter name (its successor, with the same
serverInfo, advertise, subscribe and Message Data messages), a ws-protocol server the former.

It is the independent client of the live-view tests and the load of ``uvmsd bench loop
--foxglove-client``: it checks the handshake (``Sec-WebSocket-Accept``, the subprotocol), reads
``serverInfo`` and ``advertise``, subscribes, decodes Message Data (opcode 0x01: uint32
subscription id, uint64 receive time in ns, payload; little-endian), advertises client channels
and publishes on them (opcode 0x01: uint32 channel id, payload), and can send arbitrary bytes.
It answers pings and reassembles fragmented messages. Run as a module it subscribes to every
topic and prints what it received as JSON::

    python -m uvmsd.bench.wsclient --port 8765 --seconds 10
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import hashlib
import json
import os
import socket
import struct
import sys
import time
from typing import Any

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455 section 1.3
TEXT, BINARY, CLOSE, PING, PONG, CONTINUATION = 0x1, 0x2, 0x8, 0x9, 0xA, 0x0
MESSAGE_DATA = 0x01  # server and client binary opcode (spec: Message Data, Client Message Data)


class Closed(Exception):
    """The server closed the connection (``code`` from its close frame, or None)."""

    def __init__(self, code: int | None, reason: str = ""):
        super().__init__(f"closed ({code}): {reason}")
        self.code = code


def accept_key(key: str) -> str:
    """The ``Sec-WebSocket-Accept`` a server must answer to ``key`` (RFC 6455 section 4.2.2)."""
    return base64.b64encode(hashlib.sha1(key.encode() + _GUID).digest()).decode()


def mask(payload: bytes, key: bytes) -> bytes:
    """``payload`` XOR the repeated 4-byte ``key`` (RFC 6455 section 5.3)."""
    n = len(payload)
    if n == 0:
        return b""
    stream = (key * (n // 4 + 1))[:n]
    return (int.from_bytes(payload, "little") ^ int.from_bytes(stream, "little")).to_bytes(
        n, "little"
    )


def frame(opcode: int, payload: bytes, fin: bool = True) -> bytes:
    """One masked client frame (RFC 6455 section 5.2)."""
    n = len(payload)
    head = bytes([(0x80 if fin else 0) | opcode])
    if n < 126:
        head += bytes([0x80 | n])
    elif n < 1 << 16:
        head += bytes([0x80 | 126]) + struct.pack(">H", n)
    else:
        head += bytes([0x80 | 127]) + struct.pack(">Q", n)
    key = os.urandom(4)
    return head + key + mask(payload, key)


class FoxgloveClient:
    """One connection; ``channels`` maps an advertised topic to its channel object."""

    def __init__(self, host: str, port: int, timeout: float = 5.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = b""
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self._subs: dict[int, str] = {}
        self.subprotocol = ""
        self._handshake(host, port)

    # ------------------------------------------------------------ RFC 6455

    def _handshake(self, host: str, port: int) -> None:
        key = base64.b64encode(os.urandom(16)).decode()
        request = (
            f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        while b"\r\n\r\n" not in self._buf:
            self._fill()
        head, self._buf = self._buf.split(b"\r\n\r\n", 1)
        lines = head.decode("latin-1").split("\r\n")
        if " 101 " not in lines[0] + " ":
            raise ConnectionError(f"no upgrade: {lines[0]}")
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        if headers.get("sec-websocket-accept") != accept_key(key):
            raise ConnectionError("bad Sec-WebSocket-Accept")
        self.subprotocol = headers.get("sec-websocket-protocol", "")
        if self.subprotocol not in SUBPROTOCOLS:
            raise ConnectionError(f"subprotocol {self.subprotocol!r}")

    def _fill(self) -> None:
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            raise Closed(None, "connection reset")
        self._buf += chunk

    def _take(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._fill()
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _frame(self) -> tuple[bool, int, bytes]:
        b0, b1 = self._take(2)
        n = b1 & 0x7F
        if n == 126:
            (n,) = struct.unpack(">H", self._take(2))
        elif n == 127:
            (n,) = struct.unpack(">Q", self._take(8))
        key = self._take(4) if b1 & 0x80 else None
        payload = self._take(n)
        return bool(b0 & 0x80), b0 & 0x0F, mask(payload, key) if key else payload

    def recv(self, timeout: float | None = None) -> tuple[int, bytes]:
        """The next data message ``(TEXT or BINARY, payload)``; TimeoutError past ``timeout``
        s. Pings are answered, fragments joined; a close frame raises Closed."""
        self.sock.settimeout(timeout)
        parts: list[bytes] = []
        first = None
        while True:
            fin, opcode, payload = self._frame()
            if opcode == PING:
                self.sock.sendall(frame(PONG, payload))
                continue
            if opcode == PONG:
                continue
            if opcode == CLOSE:
                code = struct.unpack(">H", payload[:2])[0] if len(payload) >= 2 else None
                raise Closed(code, payload[2:].decode("utf-8", "replace"))
            if opcode != CONTINUATION:
                first = opcode
            parts.append(payload)
            if fin:
                return first or BINARY, b"".join(parts)

    def send_text(self, obj: Any) -> None:
        """A JSON text message."""
        self.sock.sendall(frame(TEXT, json.dumps(obj).encode()))

    def send_raw(self, data: bytes) -> None:
        """Bytes as they are (a test's malformed frames)."""
        self.sock.sendall(data)

    def close(self, timeout: float = 1.0) -> None:
        """The closing handshake: send a close frame (1000), read until the server's, close
        the socket."""
        with contextlib.suppress(OSError, Closed, TimeoutError):
            self.sock.sendall(frame(CLOSE, struct.pack(">H", 1000)))
            end = time.monotonic() + timeout
            while (rest := end - time.monotonic()) > 0:
                self.recv(rest)
        self.sock.close()

    # ------------------------------------------------------------ foxglove.websocket.v1

    def handle(self, opcode: int, data: bytes) -> tuple[str, int, bytes] | None:
        """Digest one message: ``(topic, receive ns, payload)`` for Message Data, None for the
        JSON ones (serverInfo, advertise, unadvertise, status are kept on the client)."""
        if opcode == BINARY:
            if data[:1] != bytes([MESSAGE_DATA]):
                return None
            sub, ns = struct.unpack_from("<IQ", data, 1)
            return self._subs.get(sub, ""), ns, data[13:]
        msg = json.loads(data)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch
        elif op == "unadvertise":
            gone = set(msg["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
        elif op == "status":
            self.statuses.append(msg)
        return None

    def wait_for(self, topics: tuple[str, ...], timeout: float = 5.0) -> None:
        """Read until serverInfo arrived and every one of ``topics`` is advertised."""
        deadline = time.monotonic() + timeout
        while not self.server_info or not all(t in self.channels for t in topics):
            rest = deadline - time.monotonic()
            if rest <= 0:
                raise TimeoutError(f"advertised: {sorted(self.channels)}")
            self.handle(*self.recv(rest))

    def subscribe(self, topics: list[str]) -> None:
        """Subscribe to ``topics`` (advertised), one subscription id each."""
        subs = []
        for topic in topics:
            sid = len(self._subs) + 1
            self._subs[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.send_text({"op": "subscribe", "subscriptions": subs})

    def advertise(self, channel_id: int, topic: str, schema_name: str) -> None:
        """Advertise a client channel (JSON encoding) for publishing."""
        channel = {"id": channel_id, "topic": topic, "encoding": "json", "schemaName": schema_name}
        self.send_text({"op": "advertise", "channels": [channel]})

    def publish(self, channel_id: int, payload: bytes) -> None:
        """Client Message Data on an advertised client channel."""
        self.sock.sendall(frame(BINARY, bytes([MESSAGE_DATA]) + struct.pack("<I", channel_id)
                                + payload))


def main(argv: list[str] | None = None) -> int:
    """Subscribe to every advertised topic for ``--seconds``; print counts as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8765)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--connect-timeout", type=float, default=30.0)
    args = ap.parse_args(argv)
    deadline = time.monotonic() + args.connect_timeout
    while True:
        try:
            client = FoxgloveClient(args.host, args.port)
            client.wait_for(("/state", "/tf"))
            break
        except (OSError, TimeoutError, Closed):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    client.subscribe(sorted(client.channels))
    counts: dict[str, int] = {}
    nbytes = 0
    end = time.monotonic() + args.seconds
    while (rest := end - time.monotonic()) > 0:
        try:
            got = client.handle(*client.recv(rest))
        except (TimeoutError, Closed):
            break
        if got is not None:
            counts[got[0]] = counts.get(got[0], 0) + 1
            nbytes += len(got[2])
    client.close()
    print(json.dumps({"messages": sum(counts.values()), "bytes": nbytes, "by_topic": counts}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
