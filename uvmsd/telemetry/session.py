"""zenoh sessions from the ``telemetry.zenoh`` config (zenoh 1.x keys) and the key expressions."""

from __future__ import annotations

import json
from typing import Any

import zenoh

from ..config.telemetry import ZenohConfig

TOPICS = ("state", "timing", "status", "events")


def keys(name: str) -> dict[str, str]:
    """The key expressions of vehicle ``name`` (docs/protocols.md)."""
    base = f"uvms/{name}"
    return {
        "state": f"{base}/state",
        "timing": f"{base}/timing",
        "status": f"{base}/status",
        "events": f"{base}/events",
        "config": f"{base}/config",
        "alive": f"{base}/alive",
        "cmd": f"{base}/cmd/**",
        "cmd/target": f"{base}/cmd/target",
        "cmd/mode": f"{base}/cmd/mode",
        "all": f"{base}/**",
    }


def zenoh_config(
    cfg: ZenohConfig,
    *,
    mode: str | None = None,
    listen: tuple[str, ...] | list[str] | None = None,
    connect: tuple[str, ...] | list[str] | None = None,
) -> zenoh.Config:
    """A ``zenoh.Config``: ``cfg.config_file`` (if any) overridden by the keys of ``cfg``.

    ``mode``, ``listen`` and ``connect`` override the config's (the CLI connects where the
    daemon listens). Multicast and gossip scouting follow ``cfg`` (off by default).
    """
    zc = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    settings: dict[str, Any] = {
        "mode": mode or cfg.mode,
        "listen/endpoints": list(cfg.listen if listen is None else listen),
        "connect/endpoints": list(cfg.connect if connect is None else connect),
        "scouting/multicast/enabled": cfg.multicast_scouting,
        "scouting/gossip/enabled": cfg.gossip,
    }
    for key, value in settings.items():
        zc.insert_json5(key, json.dumps(value))
    return zc


def open_session(cfg: ZenohConfig, **overrides: Any) -> zenoh.Session:
    """Open a zenoh session of ``zenoh_config(cfg, **overrides)``."""
    return zenoh.open(zenoh_config(cfg, **overrides))


def reachable(endpoints: tuple[str, ...] | list[str]) -> list[str]:
    """Listen endpoints turned into endpoints to connect to (``0.0.0.0`` -> ``127.0.0.1``)."""
    out = []
    for e in endpoints:
        e = e.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")
        out.append(e)
    return out
