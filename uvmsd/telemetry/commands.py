"""Validation of shore commands (``uvms/<name>/cmd/target`` and ``cmd/mode``).

A command passes when its payload is at most ``max_payload_bytes`` long (a longer one is rejected
unread), is UTF-8 JSON without NaN/Infinity, matches its schema
(``uvmsd/schemas/cmd_target.json``, ``cmd_mode.json``), and, for a target, ``R`` is a rotation
(``|R^T R - I| <= 1e-3``, ``det R > 0``), ``min_duration <= duration <= max_duration`` and the
tool point lies within ``workspace_radius`` of the vehicle origin (NED, from the latest state
record). Accepted commands are spaced by at least ``1 / max_rate_hz``; a command arriving sooner
is rejected. The same gate serves zenoh and Foxglove's client-publish. Runs in the publisher
process, never on the control thread.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from ..config.telemetry import CommandsConfig
from .schemas import errors, load_schema

ORTHONORMAL_TOL = 1e-3


class CommandRejected(Exception):
    """A command failed validation; ``reason`` says why in one line."""

    def __init__(self, reason: str, command_id: Any = None):
        super().__init__(reason)
        self.reason = reason
        self.command_id = command_id


def echo(payload: bytes, limit: int) -> Any:
    """What an event shows of a received ``payload``: its JSON value, else its text (bad bytes
    replaced); a payload past ``limit`` bytes is cut there unread."""
    if len(payload) > limit:
        return payload[:limit].decode("utf-8", "replace")
    try:
        return parse_payload(payload)
    except CommandRejected:
        return payload.decode("utf-8", "replace")


def _no_constants(name: str) -> float:
    raise ValueError(f"{name} is not a finite number")


def parse_payload(payload: bytes) -> Any:
    """The JSON value of ``payload``; CommandRejected when not UTF-8 strict JSON."""
    try:
        return json.loads(payload.decode("utf-8"), parse_constant=_no_constants)
    except (UnicodeDecodeError, ValueError) as exc:
        raise CommandRejected(f"payload is not JSON: {exc}") from None
    except RecursionError:  # e.g. 2 KB of nested brackets
        raise CommandRejected("payload is not JSON: nested too deep") from None


ID_CHARS = 128  # an id longer than this is cut (and the command rejected by its schema)


def _command_id(value: Any) -> str | int | None:
    """The ``id`` of a command value when it is a string or an integer (cut to ID_CHARS)."""
    cid = value.get("id") if isinstance(value, dict) else None
    if isinstance(cid, str):
        return cid[:ID_CHARS]
    return cid if isinstance(cid, int) and not isinstance(cid, bool) else None


class CommandGate:
    """Validates and rate-limits commands; ``check`` returns the dict for the control side."""

    def __init__(self, cfg: CommandsConfig):
        self.cfg = cfg
        self._last_accept = -np.inf

    def check(
        self, kind: str, payload: bytes, vehicle_xyz: np.ndarray | None, now: float
    ) -> tuple[dict[str, Any], Any]:
        """``(command, id)`` for a valid ``kind`` ("target" or "mode") command at time ``now`` (s).

        ``vehicle_xyz`` is the vehicle origin in NED (m) or None before the first state record.
        ``command`` is ``{"kind": "target", "p": [3], "R": [[3x3]], "duration": s}`` or
        ``{"kind": "mode", "mode": "hold"|"track"|"stop"|"home"|"stow"|"posture"}`` (``"name"``
        for a posture), each with ``"id"``: the payload's ``id`` (None without one), also
        returned as ``id``. Raises CommandRejected.
        """
        if kind not in ("target", "mode"):
            raise CommandRejected(f"unknown command {kind!r} (expected target or mode)")
        if len(payload) > self.cfg.max_payload_bytes:
            raise CommandRejected(
                f"payload of {len(payload)} bytes, more than max_payload_bytes "
                f"({self.cfg.max_payload_bytes})"
            )
        value = parse_payload(payload)
        command_id = _command_id(value)
        problems = errors(value, load_schema(f"cmd_{kind}"))
        if problems:
            raise CommandRejected("; ".join(problems[:3]), command_id)
        if kind == "target":
            command = self._target(value, vehicle_xyz, command_id)
        else:
            command = {"kind": "mode", "mode": value["mode"], "id": command_id}
            if value["mode"] == "posture":
                if "name" not in value:
                    raise CommandRejected("mode posture: expected a posture name", command_id)
                command["name"] = value["name"]
        if now - self._last_accept < 1.0 / self.cfg.max_rate_hz:
            raise CommandRejected(
                f"rate limited (at most {self.cfg.max_rate_hz:g} commands/s)", command_id
            )
        self._last_accept = now
        return command, command_id

    def _target(self, value: dict, vehicle_xyz: np.ndarray | None, command_id: Any) -> dict:
        try:
            p = np.array(value["p"], float)
            R = np.array(value["R"], float)
            duration = float(value["duration"])
        except OverflowError:  # a JSON integer beyond float range, e.g. 10**400
            raise CommandRejected("number out of range", command_id) from None
        cfg = self.cfg
        if not (np.isfinite(p).all() and np.isfinite(R).all() and np.isfinite(duration)):
            raise CommandRejected("non-finite number", command_id)
        residual = float(np.abs(R.T @ R - np.eye(3)).max())
        if residual > ORTHONORMAL_TOL or np.linalg.det(R) <= 0:
            raise CommandRejected(
                f"R is not a rotation (|R^T R - I| = {residual:.3g}, det {np.linalg.det(R):.3g})",
                command_id,
            )
        if not cfg.min_duration <= duration <= cfg.max_duration:
            raise CommandRejected(
                f"duration {duration:g} s outside [{cfg.min_duration:g}, {cfg.max_duration:g}] s",
                command_id,
            )
        if vehicle_xyz is None:
            raise CommandRejected("no vehicle state yet (workspace unknown)", command_id)
        reach = float(np.linalg.norm(p - vehicle_xyz))
        if reach > cfg.workspace_radius:
            raise CommandRejected(
                f"target {reach:.3g} m from the vehicle, beyond the workspace radius "
                f"{cfg.workspace_radius:g} m",
                command_id,
            )
        return {
            "kind": "target",
            "p": p.tolist(),
            "R": R.tolist(),
            "duration": duration,
            "id": command_id,
        }
