"""The daemon's tick: modes, watchdogs, reference and safety around the shared control step.

:class:`DaemonTick` has no clock and no thread: ``tick(i, t, meas)`` takes the fast tick's index
``i`` (deadlines since start; the slow task runs when ``i // k`` changes, so a skipped tick does
not shift its phase), the backend time ``t`` (s) and the measurements, and returns the command
to write. The executive (:mod:`uvmsd.daemon.executive`) calls it on the control thread; tests
call it in lock-step with made-up measurements. Real-time: it never raises for bad inputs and
never sends a torque beyond ``model.tau_max`` or a non-finite one.

Other threads talk to it only through :meth:`command` (a bounded deque) and
:meth:`request_stop` (one attribute), and read its counters and ``events``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ..backend import Command, Measurements
from ..config.loop import LoopConfig
from ..control.settings import ControlSettings
from ..control.types import ToolReference
from ..model import UvmsModel
from ..trajectory import Hold
from .mission import Trajectory, move_to
from .modes import Flag, Mode, ModeMachine
from .safety import clamp_torque, safe_torque
from .step import ControlStep, finite

REJOIN_M = 0.1  # m: a held vehicle position replaced by a fresh one this far off ...
REJOIN_RAD = 0.1  # rad: ... or a held attitude: a vehicle reset (the reference re-anchored)

Plan = Callable[[float, np.ndarray, np.ndarray], Any]
"""``plan(t0, p0, R0)`` -> a trajectory with ``sample`` and ``end`` (s) starting at backend
time ``t0`` from the tool pose ``(p0, R0)`` (NED): a mission, a scenario reference."""


class DaemonTick:
    """Modes, watchdogs, reference, safety and metrics of the daemon (see the module doc).

    ``plan`` is tracked as soon as the inputs are ready (and again on a ``track`` command);
    ``exit_when_done`` stops the daemon when it ends; ``stop_after`` (s since the first tick)
    stops it then.
    """

    def __init__(
        self,
        model: UvmsModel,
        settings: ControlSettings,
        loop: LoopConfig,
        plan: Plan | None = None,
        exit_when_done: bool = False,
        stop_after: float | None = None,
    ):
        n = model.n
        self.model, self.loop, self.settings = model, loop, settings
        self.dt = 1.0 / loop.fast_rate_hz
        self.slow_every = loop.slow_every
        self.step = ControlStep(model, settings)
        self.modes = ModeMachine()
        self.plan, self.exit_when_done, self.stop_after = plan, exit_when_done, stop_after
        self.ref = ToolReference()
        self.path: Trajectory = Hold(np.zeros(3), np.eye(3))
        self.path_end = math.inf
        self.tau = np.zeros(n)
        self.tau_v = np.zeros(6)
        self._safe = np.zeros(n)
        self._fresh = np.zeros(n, bool)
        self._age = np.zeros(n)
        self.cmd = Command(self.tau, None)
        self.commands: deque[dict] = deque(maxlen=16)
        self.events: deque[tuple[float, str, dict]] = deque(maxlen=1024)
        self.meas: Measurements | None = None
        self.flags = Flag.NONE
        self.finished = False
        self.stop_reason = ""
        self.fault_reason = ""
        self.mode_before_stop = Mode.STARTUP
        self._stop_request: str | None = None
        self._stop_control = False
        self._stop_safe = False
        self._capture = False
        self._plan_on_capture = True
        self._last_slow = -1
        self._rejected = 0
        self._vehicle_resets = 0
        self._stale_position = self._stale_attitude = True
        self.t_start = math.nan
        self.t = math.nan
        self.eta_start = np.zeros(6)
        # metrics (read by other threads; plain numbers)
        self.ticks = 0
        self.faults = 0
        self.degraded_ticks = 0
        self.safe_ticks = 0
        self.saturated_ticks = 0
        self.refused_commands = 0
        self.vehicle_resets = 0
        self.ee_error = math.nan
        self.ee_sq_sum = 0.0
        self.ee_count = 0
        self.ee_max = 0.0
        self.drift = math.nan
        self.drift_max = 0.0
        self.stop_s = math.nan  # backend time from STOPPING to the safe action (s)

    # ------------------------------------------------------------------ other threads

    def command(self, cmd: dict) -> None:
        """Queue a validated command (any thread): ``{"kind": "target", "p", "R",
        "duration"}`` or ``{"kind": "mode", "mode": "hold" | "track" | "stop"}``."""
        if cmd.get("kind") == "mode" and cmd.get("mode") == "stop":
            self.request_stop(str(cmd.get("reason", "stop command")))
        else:
            self.commands.append(cmd)

    def request_stop(self, reason: str) -> None:
        """Begin STOPPING at the next tick (any thread, signal handlers included)."""
        if self._stop_request is None:
            self._stop_request = reason

    @property
    def mode(self) -> Mode:
        """The current mode."""
        return self.modes.mode

    @property
    def ee_rms(self) -> float:
        """RMS tool error (m) against the daemon's own reference, over the controlled ticks."""
        return math.sqrt(self.ee_sq_sum / self.ee_count) if self.ee_count else math.nan

    # ------------------------------------------------------------------ the tick

    def tick(self, i: int, t: float, meas: Measurements) -> Command:
        """One fast tick at backend time ``t`` (s): the command to write (real-time)."""
        self.ticks += 1
        self.t, self.meas = t, meas
        if math.isnan(self.t_start):
            self.t_start = t
        w = self.loop.watchdog
        joints, vehicle = meas.joints, meas.vehicle
        np.subtract(t, joints.stamp, out=self._age)
        np.less_equal(self._age, w.joint_timeout_ticks * self.dt, out=self._fresh)  # nan: stale
        joints_fresh = bool(self._fresh.all())
        joints_finite = finite(joints.q) and finite(joints.qdot)
        # nan stamps (never) compare False: stale
        self._stale_attitude = not t - vehicle.attitude_stamp <= w.vehicle_timeout_s
        self._stale_position = not t - vehicle.position_stamp <= w.vehicle_timeout_s
        vehicle_fresh = not (self._stale_attitude or self._stale_position)
        inputs_ok = joints_fresh and joints_finite and vehicle_fresh
        self.flags = Flag.NONE
        if self.stop_after is not None and t - self.t_start >= self.stop_after:
            self.request_stop("duration")
        if self.commands:
            self._handle(self.commands.popleft(), t, inputs_ok)
        if self._stop_request is not None and self.modes.mode is not Mode.STOPPING:
            self._begin_stop(t, self._stop_request)

        mode = self.modes.mode
        if mode is Mode.STARTUP:
            self._go(Mode.WAIT_INPUTS, t, "backend active")
            mode = Mode.WAIT_INPUTS
        if mode is Mode.WAIT_INPUTS:
            if inputs_ok:
                self._capture = True
                self._go(Mode.HOLD, t, "inputs ready")
                mode = Mode.HOLD
            elif t - self.modes.since > w.inputs_timeout_s:
                self._fault(t, "no inputs within loop.watchdog.inputs_timeout_s")
                mode = Mode.FAULT

        controlled = False
        if mode is Mode.HOLD or mode is Mode.TRACK:
            controlled = self._control(i, t, meas, joints_fresh, joints_finite, vehicle_fresh)
            if controlled and self.modes.mode is Mode.TRACK and t >= self.path_end:
                self._go(Mode.HOLD, t, "trajectory done")
                if self.exit_when_done:
                    self.request_stop("trajectory done")
        elif mode is Mode.STOPPING:
            controlled = self._stopping(i, t, meas, joints_fresh, joints_finite, vehicle_fresh)
        if not controlled:
            self._safe_action()
        return self.cmd

    # ------------------------------------------------------------------ parts

    def _control(self, i: int, t: float, meas: Measurements, joints_fresh: bool,
                 joints_finite: bool, vehicle_fresh: bool) -> bool:
        """Estimate, reference, controller, clamp; False (after a fault) when unsafe."""
        if not joints_fresh:
            self.flags |= Flag.JOINT_STALE
            return self._fault(t, "joint state stale (loop.watchdog.joint_timeout_ticks)")
        if not joints_finite:
            self.flags |= Flag.NON_FINITE
            return self._fault(t, "non-finite joint state")
        degraded = not vehicle_fresh
        if degraded:
            self.flags |= Flag.DEGRADED
            self.degraded_ticks += 1
        step = self.step
        joint_age = float(self._age.max())
        est = step.state(t, meas, joint_age, self._stale_position, self._stale_attitude)
        step.estimate = est
        if step.estimator.rejected != self._rejected:
            self._rejected = step.estimator.rejected
            self.flags |= Flag.NON_FINITE
            return self._fault(t, "non-finite vehicle measurement")
        if not (finite(est.eta) and finite(est.nu)):
            self.flags |= Flag.NON_FINITE
            return self._fault(t, "non-finite vehicle estimate")
        resets = meas.vehicle.resets
        rejoin = step.rejoin_step
        if resets != self._vehicle_resets or rejoin[0] > REJOIN_M or rejoin[1] > REJOIN_RAD:
            # the estimate jumped: the driver saw a reset, or a part held while it was stale
            # (DEGRADED) came back far from where it was held
            self._vehicle_resets = resets
            if not self._capture:
                self._vehicle_reset(t)
        data = step.evaluate(est)
        if self._capture:  # entering HOLD: hold the tool where it is
            self._capture = False
            self.eta_start[:] = est.eta
            self._hold_at(data.p_e, data.R_e)
            step.restart()
            if self.plan is not None and self._plan_on_capture:
                self._plan_on_capture = False
                self._start_plan(t, data.p_e, data.R_e, est.q)
        ref = self.path.sample(t, self.ref)
        if not (finite(ref.p) and finite(ref.R) and finite(ref.v) and finite(ref.a)):
            self.flags |= Flag.NON_FINITE
            return self._fault(t, "non-finite reference")
        block = i // self.slow_every
        slow = block != self._last_slow
        self._last_slow = block
        out = step.control(t, est, ref, slow, degraded)
        if out.fault:
            self.flags |= Flag.CONTROLLER_FAULT
            return self._fault(t, f"controller: {step.law.last_fault}")
        if not clamp_torque(out.tau_m, self.model.tau_max, self.tau):
            self.flags |= Flag.NON_FINITE
            return self._fault(t, "non-finite torque")
        if out.tau_v is None:
            self.cmd.tau_v = None
        else:
            np.copyto(self.tau_v, out.tau_v)
            if not finite(self.tau_v):
                self.tau_v[:] = 0.0
            self.cmd.tau_v = self.tau_v
        if out.saturated:
            self.flags |= Flag.SATURATED
            self.saturated_ticks += 1
        d = data.p_e - ref.p
        e = math.sqrt(float(d @ d))
        self.ee_error = e
        self.ee_sq_sum += e * e
        self.ee_count += 1
        if e > self.ee_max:
            self.ee_max = e
        d = est.eta[:3] - self.eta_start[:3]
        self.drift = math.sqrt(float(d @ d))
        if self.drift > self.drift_max:
            self.drift_max = self.drift
        return True

    def _stopping(self, i: int, t: float, meas: Measurements, joints_fresh: bool,
                  joints_finite: bool, vehicle_fresh: bool) -> bool:
        """Hold, then blend the torque to the safe action, then finish (real-time)."""
        stop = self.loop.stop
        elapsed = t - self.modes.since
        if not self._stop_control or self._stop_safe or elapsed >= stop.hold_s + stop.ramp_s:
            self.finished = True
            self.stop_s = elapsed
            return False
        if not self._control(i, t, meas, joints_fresh, joints_finite, vehicle_fresh):
            return False
        if elapsed > stop.hold_s:
            s = min((elapsed - stop.hold_s) / max(stop.ramp_s, 1e-9), 1.0)
            q = meas.joints
            safe_torque(self.loop.safe_action, q.qdot, self._fresh, self.loop.safe_damping,
                        self.model.tau_max, self._safe)
            self.tau *= 1.0 - s
            self.tau += s * self._safe
            if self.cmd.tau_v is not None:
                self.tau_v *= 1.0 - s
        return True

    def _safe_action(self) -> None:
        meas = self.meas
        qdot = meas.joints.qdot if meas is not None else self._safe
        safe_torque(self.loop.safe_action, qdot, self._fresh, self.loop.safe_damping,
                    self.model.tau_max, self.tau)
        if self.settings.passive:
            self.cmd.tau_v = None
        else:
            self.tau_v[:] = 0.0
            self.cmd.tau_v = self.tau_v
        self.flags |= Flag.SAFE_ACTION
        self.safe_ticks += 1

    def safe_command(self) -> Command:
        """The safe action as a command (any thread, for an abort): zero vehicle wrench."""
        self._safe_action()
        return self.cmd

    def _go(self, mode: Mode, t: float, reason: str) -> bool:
        before = self.modes.mode
        ok = self.modes.go(mode, t, reason)
        if ok:
            self.events.append((t, "mode", {"from": before.name, "to": mode.name,
                                            "reason": reason}))
        return ok

    def _fault(self, t: float, reason: str) -> bool:
        """Enter FAULT (latched); while STOPPING, finish with the safe action. Returns False."""
        if self.modes.mode is Mode.STOPPING:
            self._stop_safe = True
            self.fault_reason = reason
            return False
        if self.modes.mode is not Mode.FAULT and self._go(Mode.FAULT, t, reason):
            self.faults += 1
            self.fault_reason = reason
            self.events.append((t, "fault", {"reason": reason}))
        return False

    def _vehicle_reset(self, t: float) -> None:
        """The vehicle's estimate jumped (autopilot reboot, EKF reset, a long-stale position
        replaced): a NED reference of the old frame would throw the arm at a point that moved
        with it, so hold the tool where it is now; a mission is not resumed (a ``track``
        command restarts it)."""
        self.vehicle_resets += 1
        self._capture = True
        self._plan_on_capture = False
        self.events.append((t, "vehicle_reset", {"resets": self._vehicle_resets}))
        if self.modes.mode is Mode.TRACK:
            self._go(Mode.HOLD, t, "vehicle estimate reset")

    def _hold_at(self, p: np.ndarray, R: np.ndarray) -> None:
        self.path = Hold(np.array(p, float), np.array(R, float))
        self.path_end = math.inf

    def _start_plan(self, t: float, p: np.ndarray, R: np.ndarray, q: np.ndarray) -> bool:
        """Start the plan (mission or scenario) from the tool pose ``(p, R)``, unless a joint
        ``q`` lies within the soft-limit margin of its limit: a mission is relative to where
        the tool is, so from there it would run into the limit (an arm that fell before the
        daemon took it over); then stay in HOLD with a ``plan_refused`` event."""
        m, margin = self.model, self.settings.joint_position_margin
        near = np.flatnonzero((q - m.q_min < margin) | (m.q_max - q < margin))
        if near.size:
            self.events.append((t, "plan_refused", {
                "reason": f"joints {near.tolist()} within {margin:g} rad of their limits "
                          "(control.joint_position_margin)", "q": q.tolist()}))
            return False
        self.path = self.plan(t, p.copy(), R.copy())
        self.path_end = float(getattr(self.path, "end", math.inf))
        return self._go(Mode.TRACK, t, "plan")

    def _begin_stop(self, t: float, reason: str) -> None:
        mode = self.modes.mode
        self.mode_before_stop = mode
        self.stop_reason = reason
        self._stop_control = mode is Mode.HOLD or mode is Mode.TRACK
        if self._stop_control:
            self._hold_at(self.ref.p, self.ref.R)
        self._go(Mode.STOPPING, t, reason)

    def _handle(self, cmd: dict, t: float, inputs_ok: bool) -> None:
        """A command from the supervisor (not real-time critical: allocates)."""
        mode = self.modes.mode
        kind = cmd.get("kind")
        ok = False
        if kind == "target" and mode in (Mode.HOLD, Mode.TRACK):
            p = np.asarray(cmd.get("p"), float).reshape(3)
            R = np.asarray(cmd.get("R"), float).reshape(3, 3)
            if finite(p) and finite(R):
                self.path = move_to(t, self.ref.p.copy(), self.ref.R.copy(), p, R,
                                    self.loop.motion, float(cmd.get("duration", 0.0)))
                self.path_end = self.path.end
                ok = mode is Mode.TRACK or self._go(Mode.TRACK, t, "target command")
        elif kind == "mode" and cmd.get("mode") == "hold":
            if mode is Mode.TRACK:
                self._hold_at(self.ref.p, self.ref.R)
                ok = self._go(Mode.HOLD, t, "hold command")
            elif mode is Mode.FAULT and inputs_ok:
                self._capture = True
                self._plan_on_capture = False
                ok = self._go(Mode.HOLD, t, "fault reset (hold command)")
            else:
                ok = mode is Mode.HOLD
        elif (kind == "mode" and cmd.get("mode") == "track" and mode is Mode.HOLD
              and self.plan is not None):
            est = self.step.estimate
            ok = est is not None and self._start_plan(t, self.ref.p, self.ref.R, est.q)
        if not ok:
            self.refused_commands += 1
            self.events.append((t, "command_refused", {"command": repr(cmd)[:200],
                                                       "mode": mode.name}))

    # ------------------------------------------------------------------ telemetry

    def fill(self, rec: Any, wake_us: float, compute_us: float) -> None:
        """Write this tick into a telemetry record of :func:`uvmsd.telemetry.state_dtype`."""
        rec["t"] = self.t
        rec["mode"] = int(self.modes.mode)
        rec["flags"] = int(self.flags)
        est, data, meas = self.step.estimate, self.step.data, self.meas
        if est is not None:
            rec["eta"] = est.eta
            rec["nu"] = est.nu
        if meas is not None:
            rec["q"] = meas.joints.q
            rec["qdot"] = meas.joints.qdot
        rec["tau_m"] = self.tau
        rec["tau_v"] = self.tau_v if self.cmd.tau_v is not None else 0.0
        rec["p_e"] = data.p_e
        rec["R_e"] = data.R_e.reshape(9)
        rec["p_d"] = self.ref.p
        rec["R_d"] = self.ref.R.reshape(9)
        rec["ee_error"] = self.ee_error
        rec["u_slow"] = self.step.law.u_slow
        rec["wake_us"] = wake_us
        rec["compute_us"] = compute_us
