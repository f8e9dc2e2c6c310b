"""The `telemetry` section of the config: zenoh publishing, the Foxglove live view, shore
commands, MCAP recording.

Everything here is consumed by the telemetry publisher process (:mod:`uvmsd.telemetry`), never by
the control thread, except ``ring_size`` and ``queue_size`` which size the shared buffers.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Literal

from uvmsd.config.engine import Issue, Section, param, section

_PROTOCOLS = ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws", "serial")


def _endpoints(value: tuple[str, ...]) -> tuple[str, str] | None:
    """Each entry is a zenoh locator ``PROTO/ADDRESS`` (``tcp/127.0.0.1:7447``)."""
    for e in value:
        proto, sep, address = e.partition("/")
        if not sep or not address or proto not in _PROTOCOLS:
            return f"zenoh endpoints PROTO/ADDRESS with PROTO one of {', '.join(_PROTOCOLS)}", repr(
                e
            )
    return None


@section
class ZenohConfig(Section):
    """The publisher's zenoh session (zenoh 1.x configuration keys)."""

    mode: Literal["peer", "client"] = param("peer", doc="client needs a router in connect")
    listen: tuple[str, ...] = param(
        ("tcp/127.0.0.1:7447",), check=_endpoints, doc="endpoints the session listens on"
    )
    connect: tuple[str, ...] = param((), check=_endpoints, doc="routers or peers to connect to")
    multicast_scouting: bool = param(False, doc="UDP multicast discovery (off: it leaves the host)")
    gossip: bool = param(False, doc="peer gossip scouting")
    config_file: str = param(
        "", doc="a zenoh JSON5 config read first (ACL, TLS); the keys above override it"
    )

    def validate(self) -> Iterator[Issue]:
        if self.mode == "client" and not self.connect:
            yield Issue(("connect",), "at least one router endpoint in client mode", "none")


@section
class CommandsConfig(Section):
    """Shore commands on ``uvms/<name>/cmd/{target,mode}``: validated, rate-limited, acked."""

    enabled: bool = param(False, doc="off: no command subscriber is declared at all")
    max_rate_hz: float = param(2.0, gt=0, le=100, unit="Hz", doc="accepted commands per second")
    workspace_radius: float = param(
        1.2, gt=0, unit="m", doc="a target's distance from the vehicle origin (NED), at most"
    )
    min_duration: float = param(0.5, ge=0, unit="s", doc="shortest target move")
    max_duration: float = param(120.0, gt=0, unit="s", doc="longest target move")
    max_payload_bytes: int = param(
        4096, ge=64, le=1 << 20, unit="B", doc="a longer command is rejected unread"
    )

    def validate(self) -> Iterator[Issue]:
        if self.max_duration < self.min_duration:
            yield Issue(
                ("max_duration",),
                f"a number >= min_duration ({self.min_duration:g})",
                f"{self.max_duration:g}",
            )


@section
class McapConfig(Section):
    """The MCAP recorder: every fast tick, commands, timing, events, Foxglove 3D topics."""

    enabled: bool = param(True)
    dir: str = param("records", doc="output directory (relative: to the working directory)")
    chunk_kb: float = param(64.0, ge=1, le=65536, unit="KiB", doc="chunk size (lost on a crash)")
    flush_s: float = param(
        1.0, gt=0, le=60, unit="s", doc="close the open chunk at least this often"
    )
    rotate_mb: float = param(256.0, gt=0, unit="MiB", doc="start a new file past this size")
    rotate_s: float = param(3600.0, gt=0, unit="s", doc="start a new file past this age")
    frames_hz: float = param(
        50.0, gt=0, le=1000, unit="Hz", doc="foxglove.FrameTransforms (vehicle and link poses)"
    )


def _host(value: str) -> tuple[str, str] | None:
    """A host name or address to bind (no scheme, port or spaces)."""
    if not value or any(c in value for c in " /\t") or value.count(":") == 1:
        return "a host name or IP address without scheme or port", repr(value)
    return None


@section
class FoxgloveConfig(Section):
    """The Foxglove WebSocket server (live view, protocol foxglove.websocket.v1)."""

    enabled: bool = param(True, doc="off: no server; zenoh and MCAP unaffected")
    host: str = param(
        "127.0.0.1", check=_host, doc="address to bind; a vehicle's tether address exposes it"
    )
    port: int = param(8765, ge=0, le=65535, doc="TCP port (0: any free port)")


@section
class TelemetryConfig(Section):
    """Telemetry (zenoh, Foxglove) and recording (MCAP), in a separate publisher process.

    ``state_rate_hz`` paces the fast topics of both zenoh and Foxglove (state, link poses).
    """

    enabled: bool = param(True, doc="off: TelemetryLink is a no-op and no process starts")
    ring_size: int = param(
        4096, ge=16, le=1 << 20, doc="shared-memory ring of fast-tick records (8 s at 500 Hz)"
    )
    queue_size: int = param(256, ge=8, le=65536, doc="events/status/timing/command queues")
    state_rate_hz: float = param(
        50.0, gt=0, le=1000, unit="Hz", doc="state and /tf decimation (zenoh, Foxglove)"
    )
    timing_period_s: float = param(1.0, gt=0, unit="s", doc="zenoh timing period")
    status_period_s: float = param(1.0, gt=0, unit="s", doc="zenoh status period (and on change)")
    max_event_bytes: int = param(
        4096, ge=512, le=1 << 20, unit="B", doc="no event or command record is longer"
    )
    zenoh: ZenohConfig = param(factory=ZenohConfig)
    foxglove: FoxgloveConfig = param(factory=FoxgloveConfig)
    commands: CommandsConfig = param(factory=CommandsConfig)
    mcap: McapConfig = param(factory=McapConfig)
