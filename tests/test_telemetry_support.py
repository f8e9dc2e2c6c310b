"""Support for the telemetry tests (no tests here): configs on free loopback ports, records."""

from __future__ import annotations

import dataclasses
import socket
from typing import Any

import numpy as np

from uvmsd.commands import load


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def telemetry_config(port: int, commands: bool = True, **mcap: Any) -> Any:
    """The default config, zenoh on tcp/127.0.0.1:port only (scouting and gossip off), the
    Foxglove server on another free port."""
    cfg = load(None)
    t = cfg.telemetry
    z = dataclasses.replace(
        t.zenoh,
        mode="peer",
        listen=(f"tcp/127.0.0.1:{port}",),
        connect=(),
        multicast_scouting=False,
        gossip=False,
    )
    c = dataclasses.replace(t.commands, enabled=commands, max_rate_hz=100.0)
    m = dataclasses.replace(t.mcap, **mcap)
    f = dataclasses.replace(t.foxglove, port=free_port())
    return dataclasses.replace(
        cfg,
        telemetry=dataclasses.replace(t, enabled=True, zenoh=z, commands=c, mcap=m, foxglove=f),
    )


def peer_json5(port: int) -> dict[str, Any]:
    """A zenoh session config connecting to tcp/127.0.0.1:port, no listening, no scouting."""
    return {
        "mode": "peer",
        "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }


def fill(rec: np.ndarray, k: int, n: int, dt: float = 0.002) -> None:
    """Synthetic record k: a vehicle drifting north, joints swinging, a tool error decaying."""
    t = k * dt
    rec["t"] = t
    rec["mode"] = 1
    rec["flags"] = k % 4
    rec["eta"] = [0.01 * t, 0.0, 1.0, 0.01, -0.02, 0.1 * t]
    rec["nu"] = [0.01, 0.0, 0.0, 0.0, 0.0, 0.1]
    rec["q"] = 0.3 * np.sin(t + np.arange(n))
    rec["qdot"] = 0.3 * np.cos(t + np.arange(n))
    rec["tau_m"] = np.sin(2 * t + np.arange(n))
    rec["tau_v"] = 0.0
    rec["p_e"] = [0.5, 0.0, 1.2]
    rec["R_e"] = np.eye(3).ravel()
    rec["p_d"] = [0.5, 0.0, 1.2 + 0.01 * np.exp(-t)]
    rec["R_d"] = np.eye(3).ravel()
    rec["ee_error"] = 0.01 * np.exp(-t)
    rec["u_slow"] = 0.0
    rec["wake_us"] = 100.0 + (k % 7)
    rec["compute_us"] = 300.0 + (k % 5)
