"""Shore commands as typed values: parsed where they enter the control process (the
supervisor thread, :meth:`uvmsd.daemon.tick.DaemonTick.command`), so the control thread only
ever sees a well-formed :class:`TargetCommand` or :class:`ModeCommand`.

A command arrives as the dict the telemetry gate passes on (``{"kind": "target", "p": [3],
"R": [[3x3]], "duration": s}`` or ``{"kind": "mode", "mode": ..., "name": ...}``, each with an
optional ``"id"``); :func:`parse_command` returns the typed value or a one-line reason. Every
refusal, here or later in the tick, is the event ``command_refused`` of :func:`refusal`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

ModeName = Literal["hold", "track", "stop", "home", "stow", "posture"]
MODES: tuple[str, ...] = ("hold", "track", "stop", "home", "stow", "posture")


@dataclass(frozen=True)
class TargetCommand:
    """Move the tool to ``(p, R)`` (NED, m; NED <- tool) within ``loop.motion``, lasting at
    least ``duration`` s."""

    id: Any
    p: np.ndarray
    R: np.ndarray
    duration: float
    raw: Any


@dataclass(frozen=True)
class ModeCommand:
    """``hold``, ``track``, ``stop``, ``home``, ``stow`` or ``posture`` (with its ``name``)."""

    id: Any
    mode: ModeName
    name: str
    raw: Any


ShoreCommand = TargetCommand | ModeCommand


def _jsonable(value: Any) -> Any:
    """``value`` as JSON-able data (numbers, strings, lists, dicts), at most ~1 KB of it."""
    try:
        text = json.dumps(value, default=lambda o: o.tolist() if hasattr(o, "tolist") else
                          repr(o), allow_nan=False)
    except (TypeError, ValueError, RecursionError):
        return repr(value)[:200]
    return value if len(text) <= 1024 else text[:1024]


def _id(raw: Any) -> Any:
    cid = raw.get("id") if isinstance(raw, dict) else None
    return cid if isinstance(cid, (str, int)) and not isinstance(cid, bool) else None


def refusal(raw: Any, reason: str, **extra: Any) -> dict[str, Any]:
    """The fields of a ``command_refused`` event: ``{"id": <the command's id or null>,
    "reason": "<one line>", "command": <the command as JSON>}`` (and ``extra``)."""
    return {"id": _id(raw), "reason": reason.splitlines()[0] if reason else "refused",
            "command": _jsonable(raw), **extra}


def parse_command(raw: Any) -> ShoreCommand | str:
    """The typed command of ``raw``, or why it is malformed (never raises)."""
    if not isinstance(raw, dict):
        return f"a command is a mapping, not {type(raw).__name__}"
    cid, kind = _id(raw), raw.get("kind")
    if kind == "target":
        try:
            p = np.array(raw["p"], float).reshape(3)
            R = np.array(raw["R"], float).reshape(3, 3)
            duration = float(raw.get("duration", 0.0))
        except (KeyError, TypeError, ValueError, OverflowError):
            return "target: expected p (3 numbers), R (3x3 numbers) and duration (s)"
        if not (np.isfinite(p).all() and np.isfinite(R).all() and math.isfinite(duration)):
            return "target: non-finite number"
        if duration < 0:
            return f"target: duration {duration:g} s < 0"
        residual = float(np.abs(R.T @ R - np.eye(3)).max())
        if residual > 1e-3 or np.linalg.det(R) <= 0:
            return f"target: R is not a rotation (|R^T R - I| = {residual:.3g})"
        p.setflags(write=False)
        R.setflags(write=False)
        return TargetCommand(cid, p, R, duration, raw)
    if kind == "mode":
        mode = raw.get("mode")
        if mode not in MODES:
            return f"mode: expected one of {', '.join(MODES)}, found {mode!r}"
        name = raw.get("name", mode if mode in ("home", "stow") else "")
        if not isinstance(name, str) or (mode == "posture" and not name):
            return "mode posture: expected a posture name"
        return ModeCommand(cid, mode, name, raw)
    return f"unknown command kind {kind!r} (expected target or mode)"
