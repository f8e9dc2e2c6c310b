"""Scripted sequences of tool motions (`config/missions/*.yaml`) and the daemon's trajectories.

A mission is strict YAML (the config engine: unknown keys are errors with file:line)::

    purpose: what it shows
    posture: home               # optional: the start posture (config postures:), homed first
    initial: {q: [...]}         # optional, simulated plant only: where the arm starts (rad)
    repeat: 1                   # times through the steps (0 = until stopped)
    steps:
      - {kind: move, offset: [0, 0, -0.1], rotation: [0, 0, 0], duration: 0}
      - {kind: hold, duration: 2.0}

``offset`` (m, NED) and ``rotation`` (rotation vector, rad, NED axes) are relative to the
mission's anchor (absolute within the mission, not incremental): the tool pose when the mission
starts, moved at the start of each pass by as much as the vehicle has drifted since
(``anchor: vehicle``, the default: a passive vehicle coasts for minutes after the arm has pushed
it, ~6 mm/s after homing a fallen arm, and a mission fixed in NED would walk the arm into its
limits), or fixed in NED (``anchor: world``). A move is a jerk-limited
:class:`~uvmsd.trajectory.ToolMove` (ruckig) from rest to rest within ``loop.motion``, lasting
at least ``duration`` s. Within a pass a trajectory is a pure function of the backend time (s).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from ..config.engine import Issue, Section, array, load_named, param, section, shipped_names
from ..control.linalg import so3_exp
from ..control.types import ToolReference
from ..scenario import Initial
from ..trajectory import Hold, MotionError, ToolLimits, ToolMove, at_rest

MISSION_DIR = Path(__file__).resolve().parents[2] / "config" / "missions"


class Trajectory(Protocol):
    """Anything with ``sample(t, out) -> out`` (t in s, backend clock)."""

    def sample(self, t: float, out: ToolReference) -> ToolReference: ...


@section
class Step(Section):
    """One step of a mission."""

    kind: Literal["move", "hold"] = param(doc="move to a pose, or hold the current target")
    offset: np.ndarray = array(3, default=0.0, unit="m", doc="target - start tool point, NED")
    rotation: np.ndarray = array(3, default=0.0, unit="rad", doc="target rotation vector, NED")
    duration: float = param(0.0, ge=0, unit="s", doc="hold time; a move's shortest duration")

    def validate(self) -> Iterator[Issue]:
        if self.kind == "hold" and self.duration <= 0:
            yield Issue(("duration",), "a hold duration > 0", f"{self.duration:g}")
        if self.kind == "hold" and (np.any(self.offset) or np.any(self.rotation)):
            yield Issue(("offset",), "no offset or rotation on a hold step", "one")


@section
class Mission(Section):
    """A scripted sequence of tool moves and holds."""

    purpose: str = param(doc="what the mission shows")
    posture: str = param(
        "", doc="start posture (a name of the config's postures:); the daemon homes the arm "
        "there in joint space first when it is elsewhere ('' = start where the tool is)"
    )
    initial: Initial | None = param(None, doc="simulated plant only: the initial state")
    repeat: int = param(1, ge=0, doc="times through the steps (0 = until stopped)")
    anchor: Literal["vehicle", "world"] = param(
        "vehicle", doc="what the offsets are relative to at each pass: the start tool pose moved "
        "with the vehicle's drift since the start (vehicle) or fixed in NED (world)"
    )
    steps: tuple[Step, ...] = param(min_items=1)
    name: str = param("", yaml=False)


def mission_names() -> list[str]:
    """The missions shipped in ``config/missions``."""
    return shipped_names(MISSION_DIR)


def load_mission(name_or_path: str, cfg: Any = None) -> Mission:
    """A shipped mission by name, or a mission file by path; with ``cfg`` (the Config it will
    run with) also checked against its plant (ConfigError with file:line)."""
    return load_named(Mission, MISSION_DIR, name_or_path, "mission", cfg)


class Pass:
    """One pass through ``steps`` from the pose ``(p, R)`` at backend time ``t0`` (s), offsets
    relative to the anchor ``(p0, R0)``. Each step's trajectory is planned when the step begins:
    a move is one ruckig plan (~0.1 ms) in that tick, where planning a whole pass at once took
    ~0.7 ms, an overrun at 1 kHz. So the pass's length is known once its last step is planned:
    ``end`` (backend s) is ``inf`` until then. After it the last pose is held. A move ruckig
    refuses ends the pass where the last step left the tool (``refused`` says why). Sample at
    non-decreasing times."""

    def __init__(self, steps: tuple[Step, ...], t0: float, p0: np.ndarray, R0: np.ndarray,
                 p: np.ndarray, R: np.ndarray, limits: ToolLimits):
        self.steps, self.limits = steps, limits
        self.t0, self.p0, self.R0 = t0, p0, R0
        self.final = Hold(np.array(p, float), np.array(R, float))  # where the planned steps end
        self.traj: Trajectory = self.final
        self.k = 0  # steps planned
        self.stop = 0.0  # when the present step ends, relative to t0 (s)
        self.end = math.inf
        self.refused = ""
        self._plan()

    def _plan(self) -> None:
        """The next step, from where the last one ends."""
        step = self.steps[self.k]
        self.k += 1
        p, R, start = self.final.p0, self.final.R0, self.stop
        if step.kind == "hold":
            self.traj = Hold(p, R)
            self.stop += step.duration
        else:
            p1 = self.p0 + step.offset
            R1 = so3_exp(np.asarray(step.rotation)) @ self.R0
            try:
                move = ToolMove(start, at_rest(p, R), p1, R1, self.limits, step.duration)
            except MotionError as e:
                self.refused = f"step {self.k - 1}: {e}"
                self.k = len(self.steps)
            else:
                self.traj, self.final = move, Hold(p1, R1)
                self.stop += move.duration
        if self.k == len(self.steps):
            self.end = self.t0 + self.stop

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        tl = t - self.t0
        while tl >= self.stop and self.k < len(self.steps):
            self._plan()
        if t >= self.end:
            return self.final.sample(t, out)
        return self.traj.sample(tl, out)


class Passes:
    """A mission from ``t0``, pass after pass (``mission.repeat`` passes; 0 = until stopped), each
    from where the last ended; the offsets of pass ``k`` are relative to ``(p0 + shift, R0)``
    with ``shift`` the last :meth:`follow` value as the pass begins (zero for ``anchor:
    world``). Each :class:`Pass` plans its steps as they begin; sample at non-decreasing times.
    ``end`` is the backend time (s) the last pass ends (or the pass with a move ruckig refused:
    the mission ends there), ``inf`` until that pass has planned its last step; after it the
    final pose is held."""

    def __init__(self, mission: Mission, t0: float, p0: np.ndarray, R0: np.ndarray,
                 limits: ToolLimits):
        self.mission, self.limits = mission, limits
        self.p0, self.R0 = np.array(p0, float), np.array(R0, float)
        self.shift = np.zeros(3)
        self.passes = 0
        self._begin(t0, self.p0, self.R0)

    @property
    def end(self) -> float:
        """When the mission ends (backend s; ``inf`` until known)."""
        last = self._pass
        return last.end if self.passes == self.mission.repeat or last.refused else math.inf

    @property
    def refused(self) -> str:
        """Why a move of the mission was refused (empty: none was)."""
        return self._pass.refused

    def follow(self, drift: np.ndarray) -> None:
        """The vehicle's displacement since the mission started (m, NED), taken by the next pass
        when the mission is anchored to the vehicle (real-time)."""
        if self.mission.anchor == "vehicle":
            self.shift[:] = drift

    def _begin(self, t: float, p: np.ndarray, R: np.ndarray) -> None:
        self._pass = Pass(self.mission.steps, t, self.p0 + self.shift, self.R0, p, R,
                          self.limits)
        self.passes += 1

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        last = self._pass
        if t >= last.end and self.passes != self.mission.repeat and not last.refused:
            self._begin(last.end, last.final.p0, last.final.R0)
        return self._pass.sample(t, out)


class TargetMove:
    """``move`` (on its own clock from 0) from backend time ``t0`` (s), then its target held;
    ``end`` is the backend time it ends."""

    def __init__(self, t0: float, move: ToolMove):
        self.t0, self.move, self.end = t0, move, t0 + move.duration
        self.final = Hold(move.p1.copy(), move.R1.copy())

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        if t >= self.end:
            return self.final.sample(t, out)
        return self.move.sample(t - self.t0, out)


@dataclass(frozen=True)
class Shifted:
    """``traj`` with its time origin at ``t0``: ``sample(t) = traj.sample(t - t0)``."""

    traj: Trajectory
    t0: float

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        return self.traj.sample(t - self.t0, out)


def move_to(t0: float, start: ToolReference, p1: np.ndarray, R1: np.ndarray,
            limits: ToolLimits, duration: float = 0.0) -> TargetMove:
    """A jerk-limited move from the reference state ``start`` (pose, velocities and
    accelerations at ``t0``, NED: a new target taken over from the present motion) to
    ``(p1, R1)`` within ``limits``, lasting at least ``duration`` s, then holding the target.
    Raises :class:`~uvmsd.trajectory.MotionError` when it cannot be computed."""
    return TargetMove(t0, ToolMove(0.0, start, p1, R1, limits, duration))
