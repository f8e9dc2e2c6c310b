"""Scripted sequences of tool motions (`config/missions/*.yaml`) and the daemon's trajectories.

A mission is strict YAML (the config engine: unknown keys are errors with file:line)::

    purpose: what it shows
    posture: home               # optional: the start posture (config postures:), homed first
    initial: {q: [...]}         # optional, simulated plant only: where the arm starts (rad)
    repeat: 1                   # times through the steps (0 = until stopped)
    steps:
      - {kind: move, offset: [0, 0, -0.1], rotation: [0, 0, 0], duration: 0}
      - {kind: hold, duration: 2.0}

``offset`` (m, NED) and ``rotation`` (rotation vector, rad, NED axes) are relative to the tool
pose when the mission starts (absolute within the mission, not incremental). A move is a
jerk-limited :class:`~uvmsd.trajectory.ToolMove` (ruckig) from rest to rest within
``loop.motion``, lasting at least ``duration`` s. Trajectories here are pure functions of the
backend time (s).
"""

from __future__ import annotations

import bisect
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
from ..trajectory import Hold, ToolLimits, ToolMove, at_rest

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
    steps: tuple[Step, ...] = param(min_items=1)
    name: str = param("", yaml=False)


def mission_names() -> list[str]:
    """The missions shipped in ``config/missions``."""
    return shipped_names(MISSION_DIR)


def load_mission(name_or_path: str, cfg: Any = None) -> Mission:
    """A shipped mission by name, or a mission file by path; with ``cfg`` (the Config it will
    run with) also checked against its plant (ConfigError with file:line)."""
    return load_named(Mission, MISSION_DIR, name_or_path, "mission", cfg)


class Sequence:
    """Trajectories one after another from ``t0``: ``first`` is one pass of ``(start, traj)``
    segments (start times relative to the pass, the trajectories' own clocks too) lasting
    ``first_s``; then ``repeat`` (the passes after the first, which start from the first's end
    pose) lasting ``repeat_s`` each, ``passes - 1`` times (``passes = 0``: forever). After the
    end the final pose is held. ``end`` is the backend time (s) it ends (``inf`` = never).
    Sampling is O(log segments), building is O(steps): nothing unrolled."""

    def __init__(self, t0: float, first: list[tuple[float, Trajectory]], first_s: float,
                 repeat: list[tuple[float, Trajectory]], repeat_s: float, passes: int,
                 final: tuple[np.ndarray, np.ndarray]):
        self.t0 = t0
        self.first, self.first_s = ([s for s, _ in first], [tr for _, tr in first]), first_s
        self.repeat, self.repeat_s = ([s for s, _ in repeat], [tr for _, tr in repeat]), repeat_s
        self.passes = passes
        if passes == 0:
            self.end = math.inf
        else:
            self.end = t0 + first_s + (passes - 1) * repeat_s
        self._final = Hold(final[0], final[1])

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        if t >= self.end:
            return self._final.sample(t, out)
        tl = t - self.t0
        starts, trajs = self.first
        if tl >= self.first_s and self.repeat_s > 0:
            tl = (tl - self.first_s) % self.repeat_s
            starts, trajs = self.repeat
        k = max(bisect.bisect_right(starts, tl) - 1, 0)
        return trajs[k].sample(tl, out)


def _pass(mission: Mission, p0: np.ndarray, R0: np.ndarray, p: np.ndarray, R: np.ndarray,
          limits: ToolLimits) -> tuple[list[tuple[float, Trajectory]], float, np.ndarray,
                                       np.ndarray]:
    """One pass through the steps from the pose ``(p, R)``; offsets relative to ``(p0, R0)``;
    times relative to the pass start."""
    segments: list[tuple[float, Trajectory]] = []
    t = 0.0
    for step in mission.steps:
        if step.kind == "hold":
            segments.append((t, Hold(p.copy(), R.copy())))
            t += step.duration
            continue
        p1 = p0 + step.offset
        R1 = so3_exp(np.asarray(step.rotation)) @ R0
        move = ToolMove(t, at_rest(p, R), p1, R1, limits, step.duration)
        segments.append((t, move))
        t += move.duration
        p, R = p1.copy(), R1.copy()
    return segments, t, p, R


@dataclass(frozen=True)
class Shifted:
    """``traj`` with its time origin at ``t0``: ``sample(t) = traj.sample(t - t0)``."""

    traj: Trajectory
    t0: float

    def sample(self, t: float, out: ToolReference) -> ToolReference:
        """The reference at time ``t`` (s)."""
        return self.traj.sample(t - self.t0, out)


def mission_trajectory(
    mission: Mission, t0: float, p0: np.ndarray, R0: np.ndarray, limits: ToolLimits
) -> Sequence:
    """The mission as a trajectory starting at ``t0`` (s) from the tool pose ``(p0, R0)``
    (NED); cheap enough to build on the control thread (two passes, whatever ``repeat``; a
    few microseconds of ruckig per move)."""
    p0, R0 = np.array(p0, float), np.array(R0, float)
    first, first_s, p1, R1 = _pass(mission, p0, R0, p0, R0, limits)
    repeat, repeat_s, p2, R2 = _pass(mission, p0, R0, p1, R1, limits)
    final = (p1, R1) if mission.repeat == 1 else (p2, R2)
    return Sequence(t0, first, first_s, repeat, repeat_s, mission.repeat, final)


def move_to(t0: float, start: ToolReference, p1: np.ndarray, R1: np.ndarray,
            limits: ToolLimits, duration: float = 0.0) -> Sequence:
    """A jerk-limited move from the reference state ``start`` (pose, velocities and
    accelerations at ``t0``, NED: a new target taken over from the present motion) to
    ``(p1, R1)`` within ``limits``, lasting at least ``duration`` s, then holding the target.
    Raises :class:`~uvmsd.trajectory.MotionError` when it cannot be computed."""
    move = ToolMove(0.0, start, p1, R1, limits, duration)
    return Sequence(t0, [(0.0, move)], move.duration, [], 0.0, 1,
                    (move.p1.copy(), move.R1.copy()))
