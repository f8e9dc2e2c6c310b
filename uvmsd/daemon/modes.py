"""The daemon's modes (a state machine) and status flags.

::

    STARTUP -> WAIT_INPUTS -> HOLD <-> TRACK
        \\            \\          \\       /
         `-------------`--------> FAULT --(reset command, inputs healthy)--> HOLD
    any -> STOPPING (signal, stop command, --duration): hold, ramp to the safe action, exit

FAULT is latched: only an explicit ``hold`` command resets it (when the inputs are healthy).
``DEGRADED`` is a flag, not a mode: the vehicle state is stale, ``u_slow`` is off and the
vehicle is treated as static until it is fresh again.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class Mode(IntEnum):
    """Daemon mode (its integer is the telemetry ``mode`` field)."""

    STARTUP = 0
    WAIT_INPUTS = 1
    HOLD = 2
    TRACK = 3
    FAULT = 4
    STOPPING = 5


class Flag(IntFlag):
    """Status flags (the telemetry ``flags`` field)."""

    NONE = 0
    DEGRADED = 1  # vehicle state stale: u_slow off, vehicle static
    JOINT_STALE = 2  # a joint state older than the watchdog allows
    NON_FINITE = 4  # NaN/inf in an input, the estimate, the reference or the output
    CONTROLLER_FAULT = 8  # the controller returned its safe output
    SATURATED = 16  # torque or soft joint limit active
    SAFE_ACTION = 32  # the command sent is the safe action
    OVERRUN = 64  # the previous tick finished after its successor's deadline


TRANSITIONS: dict[Mode, frozenset[Mode]] = {
    Mode.STARTUP: frozenset({Mode.WAIT_INPUTS, Mode.FAULT, Mode.STOPPING}),
    Mode.WAIT_INPUTS: frozenset({Mode.HOLD, Mode.FAULT, Mode.STOPPING}),
    Mode.HOLD: frozenset({Mode.TRACK, Mode.FAULT, Mode.STOPPING}),
    Mode.TRACK: frozenset({Mode.HOLD, Mode.FAULT, Mode.STOPPING}),
    Mode.FAULT: frozenset({Mode.HOLD, Mode.STOPPING}),
    Mode.STOPPING: frozenset(),
}
"""Allowed transitions; anything else is refused (and counted) by :class:`ModeMachine`."""


class ModeMachine:
    """Current mode, when it was entered, why, and the transition history (bounded)."""

    def __init__(self) -> None:
        self.mode = Mode.STARTUP
        self.since = 0.0
        self.reason = "start-up"
        self.refused = 0
        self.history: list[tuple[float, Mode, Mode, str]] = []

    def go(self, mode: Mode, t: float, reason: str) -> bool:
        """Enter ``mode`` at time ``t`` if allowed from the current mode; False otherwise."""
        if mode not in TRANSITIONS[self.mode]:
            self.refused += 1
            return False
        if len(self.history) < 1000:
            self.history.append((t, self.mode, mode, reason))
        self.mode, self.since, self.reason = mode, t, reason
        return True
