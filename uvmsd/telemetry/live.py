"""The live view: a Foxglove WebSocket server (``foxglove-sdk``; the ws-protocol v1 messages,
negotiated as subprotocol ``foxglove.sdk.v1`` by SDK 0.30).

It serves the MCAP record's topics (:data:`TOPICS`: ``/state``, ``/timing``, ``/status``,
``/events``, ``/tf``, ``/scene``) with the same JSON Schemas and the same bytes, so one layout
opens both. It runs in the telemetry publisher process only, on the SDK's own threads; the
publisher's thread hands it encoded messages (:meth:`LiveView.log`; the SDK sends each to the
clients subscribed to its topic and drops it when there are none). With commands enabled it
advertises ``clientPublish``: messages a client publishes on ``/cmd/target`` or ``/cmd/mode``
wait in a bounded queue (:meth:`LiveView.commands`) for the publisher's thread, which puts them
through the same :class:`CommandGate` as zenoh's. Nothing a client sends reaches the control
process unvalidated.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from typing import Any

import foxglove
from foxglove.websocket import Capability, Client, ClientChannel, ServerListener

from ..config.telemetry import FoxgloveConfig
from .recorder import CHANNELS, schema_name
from .schemas import schema_text

TOPICS = tuple(topic for topic in CHANNELS if topic != "/commands")
COMMAND_TOPICS = {"/cmd/target": "target", "/cmd/mode": "mode"}
QUEUE = 16  # client commands waiting for the publisher's thread
MAX_CLIENT_CHANNELS = 256  # client channels remembered at most (a flood of advertisements)


class _Listener(ServerListener):
    """SDK callbacks (its threads): client channels and the messages published on them."""

    def __init__(self, accept_commands: bool):
        self.accept = accept_commands
        self.channels: dict[tuple[int, int], str] = {}
        self.inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(QUEUE)
        self.overflow = 0  # client commands dropped on a full inbox
        self._lock = threading.Lock()

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        with self._lock:
            if len(self.channels) < MAX_CLIENT_CHANNELS:
                self.channels[(client.id, channel.id)] = channel.topic

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        with self._lock:
            self.channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        with self._lock:
            topic = self.channels.get((client.id, client_channel_id))
        if not self.accept or topic not in COMMAND_TOPICS:
            return  # commands off, or a topic that is not a command's
        try:
            self.inbox.put_nowait((topic, bytes(data)))
        except queue.Full:
            self.overflow += 1


class LiveView:
    """The Foxglove server of one daemon; build with :meth:`start`. Not real-time."""

    def __init__(
        self,
        context: foxglove.Context,
        server: Any,
        channels: dict[str, foxglove.Channel],
        listener: _Listener,
        host: str,
    ):
        self.context = context  # its channels close when it goes
        self.server = server
        self.host = host
        self.channels = channels
        self.listener = listener
        self._overflow_seen = 0

    @classmethod
    def start(cls, cfg: FoxgloveConfig, name: str, commands: bool) -> LiveView:
        """Listen on ``cfg.host:cfg.port``; ``commands``: advertise client publishing. Raises
        RuntimeError (the SDK's) when the port cannot be bound."""
        context = foxglove.Context()  # our channels reach this server only
        channels = {}
        for topic in TOPICS:
            schema = CHANNELS[topic]
            channels[topic] = foxglove.Channel(
                topic,
                message_encoding="json",
                schema=foxglove.Schema(
                    name=schema_name(schema),
                    encoding="jsonschema",
                    data=schema_text(schema).encode(),
                ),
                context=context,
            )
        listener = _Listener(commands)
        server = foxglove.start_server(
            name=f"uvmsd {name}",
            host=cfg.host,
            port=cfg.port,
            capabilities=[Capability.ClientPublish] if commands else [],
            supported_encodings=["json"] if commands else None,
            server_listener=listener,
            context=context,
        )
        return cls(context, server, channels, listener, cfg.host)

    @property
    def url(self) -> str:
        """``ws://host:port`` of the running server (the port actually bound)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.server.port}"

    def log(self, topic: str, data: bytes, log_ns: int) -> None:
        """Send the encoded JSON message ``data`` on ``topic`` (one of :data:`TOPICS`)."""
        self.channels[topic].log(data, log_time=log_ns)

    def commands(self) -> list[tuple[str, bytes]]:
        """``(topic, payload)`` of every client command received since the last call."""
        out = []
        while True:
            try:
                out.append(self.listener.inbox.get_nowait())
            except queue.Empty:
                return out

    def overflowed(self) -> int:
        """Client commands dropped on a full queue since the last call."""
        total = self.listener.overflow
        new, self._overflow_seen = total - self._overflow_seen, total
        return new

    def close(self) -> None:
        """Stop the server; safe twice."""
        for channel in self.channels.values():
            with contextlib.suppress(Exception):
                channel.close()
        self.channels = {}
        if self.server is not None:
            self.server.stop()
            self.server = None
