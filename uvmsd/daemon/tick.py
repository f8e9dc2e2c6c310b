"""The daemon's tick: modes, watchdogs, reference and safety around the shared control step.

:class:`DaemonTick` has no clock and no thread: ``tick(i, t, meas)`` takes the fast tick's index
``i`` (deadlines since start; the slow task runs when ``i // k`` changes, so a skipped tick does
not shift its phase), the backend time ``t`` (s) and the measurements, and returns the command
to write. The executive (:mod:`uvmsd.daemon.executive`) calls it on the control thread; tests
call it in lock-step with made-up measurements. Real-time: it never raises for bad inputs and
never sends a torque beyond ``model.tau_max`` or a non-finite one.

Other threads talk to it only through :meth:`command` (parses a shore command into a typed
value and checks a target's reachability off the control thread, then a bounded deque) and
:meth:`request_stop` (one attribute), and read its counters and ``events``.

Two ways of controlling the arm: the tool (the controller of ``control:`` on a tool reference:
a hold, a ruckig move, a mission, a scenario) and the joints (:mod:`uvmsd.control.joint_hold`:
a joint hold, or a ruckig joint move to a posture). HOLD is a tool hold or a joint hold
(``hold_kind``), TRACK a tool trajectory or a joint move (``motion``). The joint hold is used
where a tool hold is unsafe: near a joint limit or a singularity, right after a fault reset,
after an aborted move; the tool hold takes over only when the arm is clear. A plan whose start
posture the arm is away from is preceded by a joint move there (homing).
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ..backend import Command, Measurements
from ..config.loop import LoopConfig
from ..control.joint_hold import JointHoldLaw, arm_clear
from ..control.reach import Reach
from ..control.settings import ControlSettings
from ..control.step import ControlStep, finite
from ..control.types import ControlOutput, StateEstimate, ToolReference
from ..model import ModelData, UvmsModel
from ..trajectory import (
    Hold,
    JointBrake,
    JointHold,
    JointLimits,
    JointMove,
    JointReference,
    MotionError,
    ToolLimits,
    ToolMove,
    at_rest,
)
from .commands import ModeCommand, ShoreCommand, TargetCommand, parse_command, refusal
from .mission import Trajectory, move_to
from .modes import Flag, Mode, ModeMachine
from .safety import clamp_torque, safe_gains, safe_torque

REJOIN_M = 0.1  # m: a held vehicle position replaced by a fresh one this far off ...
REJOIN_RAD = 0.1  # rad: ... or a held attitude: a vehicle reset (the reference re-anchored)
HOMING_TRIES = 3  # joint moves to a plan's start posture before the plan is given up
BRAKE_MIN = 1.0  # rad/s^2: the slowest braking of a joint found moving (see _brake) ...
BRAKE_MAX = 20.0  # ... and the hardest: a light joint stopped within a tick or two only jerks
MOVING = 0.05  # rad/s: a joint this fast as a plan starts is falling (caught by the joint move)

Plan = Callable[[float, np.ndarray, np.ndarray], Any]
"""``plan(t0, p0, R0)`` -> a trajectory with ``sample`` and ``end`` (s) starting at backend
time ``t0`` from the tool pose ``(p0, R0)`` (NED): a mission, a scenario reference."""


def _still(est: StateEstimate) -> bool:
    """The arm and the vehicle at rest: |qdot| < 0.05 rad/s, |v| < 0.02 m/s, |w| < 0.05 rad/s."""
    nu = est.nu
    return (float(np.abs(est.qdot).max()) < 0.05 and float(nu[:3] @ nu[:3]) < 0.02**2
            and float(nu[3:] @ nu[3:]) < 0.05**2)


class DaemonTick:
    """Modes, watchdogs, reference, safety and metrics of the daemon (see the module doc).

    ``plan`` is tracked as soon as the inputs are ready (and again on a ``track`` command);
    ``exit_when_done`` stops the daemon when it ends or a move of it is aborted;
    ``stop_after`` (s since the first tick) stops it then. ``postures`` (name -> joint angles,
    rad) are the targets of the ``home``, ``stow`` and ``posture`` commands; ``start_posture``
    names where a plan starts (homed there first when the arm is away from it; without a plan,
    the arm is moved there at start).
    """

    def __init__(
        self,
        model: UvmsModel,
        settings: ControlSettings,
        loop: LoopConfig,
        plan: Plan | None = None,
        exit_when_done: bool = False,
        stop_after: float | None = None,
        postures: dict[str, np.ndarray] | None = None,
        start_posture: str = "",
    ):
        n = model.n
        self.model, self.loop, self.settings = model, loop, settings
        self.dt = 1.0 / loop.fast_rate_hz
        self.slow_every = loop.slow_every
        self.step = ControlStep(model, settings)
        self.modes = ModeMachine()
        self.plan, self.exit_when_done, self.stop_after = plan, exit_when_done, stop_after
        self.postures = {k: np.array(v, float) for k, v in (postures or {}).items()}
        self.start_posture = start_posture
        motion = loop.motion
        self.tool_limits = ToolLimits.of(motion)
        self.joint_limits = JointLimits(motion.joint_speed * model.qdot_max,
                                        np.full(n, motion.joint_acceleration),
                                        np.full(n, motion.joint_jerk))
        jh = loop.joint_hold
        self.joint_law = JointHoldLaw(model, settings, jh.stiffness, jh.damping)
        self._reach = Reach(model)  # the supervisor thread's (command checks)
        self.ref = ToolReference()
        self._ref_next = ToolReference()
        self.path: Trajectory = Hold(np.zeros(3), np.eye(3))
        self._plan_origin = np.zeros(3)  # the vehicle position as the plan began (m, NED)
        self.joints = False  # True: the joint-space law is in control
        self.joint_path: JointHold | JointBrake | JointMove = JointHold(np.zeros(n))
        self.jref = JointReference.zeros(n)
        self._then = ""  # what follows the joint move: "plan" or "hold"
        self._retries = 0  # homing moves aborted in a row: retried from the joint hold
        self.hold_reason = ""
        self.joint_error = math.nan
        self.tau = np.zeros(n)
        self.tau_v = np.zeros(6)
        self._safe = np.zeros(n)
        self.K_safe = safe_gains(model, loop.safe_damping, self.dt)  # N m s/rad per joint
        self._age = np.zeros(n)
        self._joint_age = math.nan  # s: the oldest joint state's age at this tick
        self._fresh = np.zeros(n, bool)
        self.cmd = Command(self.tau, None)
        self.commands: deque[ShoreCommand] = deque(maxlen=16)
        self.events: deque[tuple[float, str, dict]] = deque(maxlen=1024)
        self.meas: Measurements | None = None
        self.flags = Flag.NONE
        self.finished = False
        self.stop_reason = ""
        self.failed = False  # the run ended because it could not go on (exit 1)
        self.fault_reason = ""
        self.mode_before_stop = Mode.STARTUP
        self._stop_request: str | None = None
        self._stop_control = False
        self._stop_safe = False
        self._capture = False
        self._capture_joints = False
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
        self.torque_saturated_ticks = 0
        self.refused_commands = 0
        self.refused_plans = 0
        self.aborted_moves = 0
        self.homings = 0
        self.vehicle_resets = 0
        self.ee_error = math.nan
        self.ee_sq_sum = 0.0
        self.ee_count = 0
        self.ee_max = 0.0
        self.drift = math.nan
        self.drift_max = 0.0
        self.stop_s = math.nan  # backend time from STOPPING to the safe action (s)
        self._warm_planners()

    def _warm_planners(self) -> None:
        """Plan one tool move and one joint move, discarded: the planners' first calls cost
        ~0.4 ms more than the next (ruckig's and numpy's first-call set-up), paid here rather
        than on the control thread at the first move."""
        n = self.model.n
        ToolMove(0.0, at_rest(np.zeros(3), np.eye(3)), np.array([0.01, 0.0, 0.0]), np.eye(3),
                 self.tool_limits)
        JointMove(0.0, np.zeros(n), np.zeros(n), np.zeros(n), np.full(n, 0.01),
                  self.joint_limits)

    # ------------------------------------------------------------------ other threads

    def command(self, raw: Any) -> None:
        """Parse a validated shore command (any thread; not real-time: a target's reachability
        is checked here, ~0.2-5 ms) and queue it for the control thread, or refuse it with a
        ``command_refused`` event. ``raw`` is ``{"kind": "target", "p", "R", "duration"}`` or
        ``{"kind": "mode", "mode": "hold" | "track" | "stop" | "home" | "stow" | "posture",
        "name"}``, each with an optional ``id``."""
        cmd = parse_command(raw)
        if isinstance(cmd, str):
            self._refuse(self.t, raw, cmd)
            return
        if isinstance(cmd, ModeCommand) and cmd.mode == "stop":
            self.request_stop(str(raw.get("reason", "stop command")))
            return
        if isinstance(cmd, TargetCommand):
            est = self.step.estimate
            if est is None:
                self._refuse(self.t, raw, "no state estimate yet")
                return
            eta, q = np.array(est.eta), np.array(est.q)
            q_goal, why = self._reach.solve(eta, q, cmd.p, cmd.R,
                                            self.settings.joint_position_margin)
            if q_goal is None:
                self._refuse(self.t, raw, f"target {why}")
                return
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
    def hold_kind(self) -> str:
        """Which hold is active in HOLD: ``"joint"`` or ``"tool"`` (``""`` otherwise)."""
        if self.modes.mode is not Mode.HOLD:
            return ""
        return "joint" if self.joints else "tool"

    @property
    def motion(self) -> str:
        """What the arm follows: ``joint_hold``, ``joint_move``, ``tool_hold`` or ``tool_move``
        (a target, mission or scenario)."""
        if self.joints:
            return "joint_move" if isinstance(self.joint_path, JointMove) else "joint_hold"
        return "tool_hold" if isinstance(self.path, Hold) else "tool_move"

    @property
    def ee_rms(self) -> float:
        """RMS tool error (m) against the daemon's own reference, over the ticks under tool
        control."""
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
        self._joint_age = float(self._age.max())  # nan (a nan stamp) compares False: stale
        joints_fresh = self._joint_age <= w.joint_timeout_ticks * self.dt
        joints_finite = finite(joints.q, joints.qdot)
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
            if controlled and self.modes.mode is Mode.TRACK:
                self._progress(t)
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
        joint_age = self._joint_age
        block = i // self.slow_every
        slow = block != self._last_slow
        if not (degraded or self.joints or self._capture) and step.fusable \
                and meas.vehicle.resets == self._vehicle_resets:
            # nothing to decide between the estimate, the model and the tasks: one call
            return self._control_fused(t, meas, joint_age, block, slow)
        est = step.state(t, meas, joint_age, self._stale_position, self._stale_attitude)
        step.estimate = est
        if not self._estimate_ok(t, est.eta, est.nu):
            return False
        resets = meas.vehicle.resets
        rejoin = step.rejoin_step
        if resets != self._vehicle_resets or rejoin[0] > REJOIN_M or rejoin[1] > REJOIN_RAD:
            # the estimate jumped: the driver saw a reset, or a part held while it was stale
            # (DEGRADED) came back far from where it was held
            self._vehicle_resets = resets
            if not self._capture:
                self._vehicle_reset(t)
        data = step.evaluate(est)
        if self._capture:  # entering HOLD
            self._on_capture(t, est, data)
        self._last_slow = block
        if slow and not self.joints and self.modes.mode is not Mode.STOPPING:
            self._arm_not_clear(t, est.q)
        if self.joints:
            return self._control_joints(t, est, data)
        return self._control_tool(t, est, data, slow, degraded)

    def _control_fused(self, t: float, meas: Measurements, joint_age: float, block: int,
                       slow: bool) -> bool:
        """A tick of the tool-space controller in one compiled call, the slow task too when
        ``slow`` (real-time): the checks of :meth:`_control` come after it, a fault or an arm
        that is not clear discarding its output (a slow tick in pieces cost 1.8x a fused
        one, and at 1 kHz the slow ticks are the compute p99)."""
        step = self.step
        ref = self._reference(t)
        if ref is None:
            return False
        out = step.fused(t, meas, ref, slow, joint_age)
        eta = step.estimator.eta
        if not self._estimate_ok(t, eta, step.estimator.nu):
            return False
        self._last_slow = block
        if slow and self.modes.mode is not Mode.STOPPING \
                and self._arm_not_clear(t, meas.joints.q):
            return self._control_joints(t, step.estimate, step.data)
        return self._tool_output(t, out, ref, eta, step.data, slow)

    def _arm_not_clear(self, t: float, q: np.ndarray) -> bool:
        """The slow tick's check of the arm at the tick's joint angles ``q`` (rad) and model:
        near a joint limit or a singularity, the joint hold (braking first) takes over; True
        when it has."""
        data = self.step.data
        why = arm_clear(self.model, data, q, 0.5 * self.settings.joint_position_margin,
                        0.5 * self.loop.joint_hold.min_sigma)
        if why:  # a tool hold or move would fight a limit or a singularity
            self._joint_hold(t, self._brake(t, self.step.estimate, data),
                             f"arm not clear: {why}", "joint_hold")
        return bool(why)

    def _estimate_ok(self, t: float, eta: np.ndarray, nu: np.ndarray) -> bool:
        """False after the fault of a non-finite vehicle message (the estimator rejected one
        this tick) or a non-finite estimate ``(eta, nu)`` (real-time)."""
        rejected = self.step.estimator.rejected
        if rejected != self._rejected:
            self._rejected = rejected
            self.flags |= Flag.NON_FINITE
            return self._fault(t, "non-finite vehicle measurement")
        if not finite(eta, nu):
            self.flags |= Flag.NON_FINITE
            return self._fault(t, "non-finite vehicle estimate")
        return True

    def _reference(self, t: float) -> ToolReference | None:
        """The tool reference at ``t``, or None after the fault of a non-finite one."""
        ref = self.path.sample(t, self.ref)
        if not finite(ref.p, ref.R, ref.v, ref.a):
            self.flags |= Flag.NON_FINITE
            self._fault(t, "non-finite reference")
            return None
        return ref

    def _control_tool(self, t: float, est: StateEstimate, data: ModelData, slow: bool,
                      degraded: bool) -> bool:
        """The tool-space controller on the tool reference (real-time)."""
        ref = self._reference(t)
        if ref is None:
            return False
        out = self.step.control(t, est, ref, slow, degraded)
        return self._tool_output(t, out, ref, est.eta, data, slow)

    def _tool_output(self, t: float, out: ControlOutput, ref: ToolReference, eta: np.ndarray,
                     data: ModelData, slow: bool) -> bool:
        """The tool-space controller's output to the command, the tracking error against
        ``ref`` and the abort check (real-time); ``eta`` is the tick's vehicle estimate."""
        step = self.step
        if out.fault:
            self.flags |= Flag.CONTROLLER_FAULT
            return self._fault(t, f"controller: {step.law.last_fault}")
        if slow and getattr(step.law, "gate_changed", False):  # Eq. 57's gate switched u_slow
            self.events.append((t, "u_slow_gate", {
                "active": bool(out.u_slow_active),
                "margin_m_per_rad": float(step.law.coupling.sigma_min)}))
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
        if out.torque_saturated:
            self.torque_saturated_ticks += 1
        d = data.p_e - ref.p
        e = math.sqrt(float(d @ d))
        self.ee_error = e
        self.ee_sq_sum += e * e
        self.ee_count += 1
        if e > self.ee_max:
            self.ee_max = e
        self._drift(eta)
        if (e > self.loop.motion.abort_error and self.modes.mode is Mode.TRACK):
            self._abort(t, step.estimate, data, f"tool error {1e3 * e:.0f} mm beyond "
                        "loop.motion.abort_error")
        return True

    def _control_joints(self, t: float, est: StateEstimate, data: ModelData) -> bool:
        """The joint-space law on the joint reference (real-time); the tool reference shown
        in telemetry is the tool's own pose."""
        jr = self.joint_path.sample(t, self.jref)
        out = self.step.joint_control(est, self.joint_law, jr.q, jr.qdot, jr.qddot)
        if out.fault:
            self.flags |= Flag.CONTROLLER_FAULT
            return self._fault(t, "joint hold: non-finite torque")
        clamp_torque(out.tau_m, self.model.tau_max, self.tau)  # finite: else the fault above
        if self.settings.passive:
            self.cmd.tau_v = None
        else:
            self.tau_v[:] = 0.0
            self.cmd.tau_v = self.tau_v
        if out.saturated:
            self.flags |= Flag.SATURATED
            self.saturated_ticks += 1
            self.torque_saturated_ticks += 1
        err = float(np.abs(jr.q - est.q).max())
        self.joint_error = err
        self.ref.p[:] = data.p_e
        self.ref.R[:] = data.R_e
        self.ee_error = math.nan  # no tool reference under the joint law
        self._drift(est.eta)
        if self._then == "retry" and _still(est):  # a homing move aborted: once more
            self._then = ""
            self._start_plan(t, est, data)
        elif err > self.loop.motion.abort_joint_error and isinstance(self.joint_path, JointMove):
            j = int(np.argmax(np.abs(jr.q - est.q)))
            self._abort(t, est, data, f"joint error {err:.2f} rad (joint {j}: {est.q[j]:.2f}, "
                        f"reference {jr.q[j]:.2f}) beyond loop.motion.abort_joint_error")
        return True

    def _drift(self, eta: np.ndarray) -> None:
        d = eta[:3] - self.eta_start[:3]
        self.drift = math.sqrt(float(d @ d))
        if self.drift > self.drift_max:
            self.drift_max = self.drift

    def _progress(self, t: float) -> None:
        """TRACK: a joint move or a tool trajectory that has ended (not real-time critical
        at that one tick: a plan may be built)."""
        if self.joints:
            if t < self.joint_path.end:
                return
            est, data = self.step.estimate, self.step.data
            if (self._then == "plan" and t < self.joint_path.end + self.loop.motion.settle_s
                    and not _still(est)):
                return  # the joints held at the posture until the arm and the vehicle settle
            then, self._then = self._then, ""
            self.events.append((t, "posture_reached", {"q": est.q.tolist()}))
            if then == "plan" and self.plan is not None:
                self._begin_plan(t, data.p_e, data.R_e, est.q)
            else:
                self._settle(t, est, data, "posture reached")
            return
        follow = getattr(self.path, "follow", None)
        if follow is not None:  # a mission anchored to the vehicle takes its drift per pass
            follow(self.step.vehicle()[0][:3] - self._plan_origin)
        if t >= getattr(self.path, "end", math.inf):
            self._go(Mode.HOLD, t, "trajectory done")
            refused = getattr(self.path, "refused", "")  # a mission's move ruckig refused
            if refused:
                self._refuse_plan(t, self.step.estimate.q, f"mission {refused}")
            if self.exit_when_done:
                self.request_stop("trajectory done")

    def _settle(self, t: float, est: StateEstimate, data: ModelData, reason: str) -> None:
        """Hold where the arm is: the tool hold when the arm is clear, else the joint hold;
        HOLD from TRACK (a capture is in HOLD already, or in STOPPING, which it leaves alone)."""
        why = arm_clear(self.model, data, est.q, self.settings.joint_position_margin,
                        self.loop.joint_hold.min_sigma)
        if why:
            self._joint_hold(t, JointHold(self._joint_start(est)[0]), why)
        else:
            self._tool_hold(data.p_e, data.R_e)
        if self.modes.mode is Mode.TRACK:
            self._go(Mode.HOLD, t, reason)

    def _on_capture(self, t: float, est: StateEstimate, data: ModelData) -> None:
        """Entering HOLD (inputs ready, a fault reset, a vehicle reset): where to hold, and
        the plan or the start posture."""
        self._capture = False
        self.eta_start[:] = est.eta
        self.step.restart()
        if self._capture_joints:  # a fault reset: the joint hold where the arm lies
            self._capture_joints = False
            m = self.model
            inside = np.minimum(np.maximum(est.q, m.q_min), m.q_max)
            self._joint_hold(t, self._brake(t, est, data), "fault reset")
            if np.any(inside != est.q):  # beyond a limit: moved back inside, held there
                with contextlib.suppress(MotionError):
                    self.joint_path = JointMove(t, est.q, est.qdot, np.zeros(m.n), inside,
                                                self.joint_limits)
            return
        if self.joints and isinstance(self.joint_path, JointMove):
            return  # a vehicle reset during a joint move: joint references do not move
        self._settle(t, est, data, "hold")
        if self._plan_on_capture:
            self._plan_on_capture = False
            if self.plan is not None:
                self._start_plan(t, est, data)
            elif self.start_posture:
                self._move_to_posture(t, est, self.start_posture, "hold")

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
            safe_torque(self.loop.safe_action, q.qdot, self._fresh_joints(), self.K_safe,
                        self.model.tau_max, self._safe)
            self.tau *= 1.0 - s
            self.tau += s * self._safe
            if self.cmd.tau_v is not None:
                self.tau_v *= 1.0 - s
        return True

    def _fresh_joints(self) -> np.ndarray:
        """Which joints' states are fresh at this tick (the safe action damps only those; a nan
        age is stale)."""
        timeout = self.loop.watchdog.joint_timeout_ticks * self.dt
        return np.less_equal(self._age, timeout, out=self._fresh)

    def _safe_action(self) -> None:
        meas = self.meas
        qdot = meas.joints.qdot if meas is not None else self._safe
        safe_torque(self.loop.safe_action, qdot, self._fresh_joints(), self.K_safe,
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
        command restarts it). A joint hold or move is not in the NED frame: it goes on."""
        self.vehicle_resets += 1
        self.events.append((t, "vehicle_reset", {"resets": self._vehicle_resets}))
        if self.joints:
            return
        self._capture = True
        self._plan_on_capture = False
        if self.modes.mode is Mode.TRACK:
            self._go(Mode.HOLD, t, "vehicle estimate reset")

    def _tool_hold(self, p: np.ndarray, R: np.ndarray) -> None:
        self._tool_path(Hold(p.copy(), R.copy()))

    def _tool_path(self, path: Trajectory) -> None:
        """The tool-space law on ``path`` (taking over from the joint law: restarted)."""
        if self.joints:
            self.step.restart()
        self.joints = False
        self.hold_reason = ""
        self.path = path

    def _joint_hold(self, t: float, hold: JointHold | JointBrake, reason: str,
                    event: str = "") -> None:
        """The joint hold on ``hold`` (a fixed posture, or a brake to rest from where the
        joints are at ``t``); HOLD (from TRACK). ``event`` names the event to emit, if any."""
        self.joints = True
        self.joint_path = hold
        self._then = ""
        self.hold_reason = reason
        if event:
            q = hold.sample(t, JointReference.zeros(self.model.n)).q
            self.events.append((t, event, {"reason": reason, "q": q.tolist()}))
        if self.modes.mode is Mode.TRACK:
            self._go(Mode.HOLD, t, f"joint hold: {reason}")

    def _brake(self, t: float, est: StateEstimate, data: ModelData) -> JointBrake:
        """Brake the joints from ``est`` (``data`` evaluated there; not real-time critical: at
        a transition): each at ``brake_share`` of the torque the model's ``h*`` leaves it,
        through ``M*``'s diagonal (Eq. 53), within ``BRAKE_MIN``..``BRAKE_MAX`` rad/s^2, then
        all scaled down together until ``M*`` times the decelerations of all the moving
        joints at once (the coupling: a light elbow stopped hard pulls on the shoulder) stays
        within those shares. From the measured velocities within ``qdot_max``: a reading beyond
        it is no motion to plan a stop from (the light wrist chattering at +-10 rad/s under the
        safe action at 250 Hz gave a 2.5 rad brake in a random direction)."""
        m = self.model
        qdot = np.clip(est.qdot, -m.qdot_max, m.qdot_max)
        budget = self.loop.joint_hold.brake_share * np.maximum(m.tau_max - np.abs(data.h_star),
                                                               0.0)
        a = np.clip(budget / np.diag(data.M_star), BRAKE_MIN, BRAKE_MAX)
        demand = np.abs(data.M_star @ (np.sign(qdot) * a))
        over = demand > budget
        if over.any():
            a *= float(np.min(budget[over] / demand[over]))
        return JointBrake(t, est.q, qdot, np.maximum(a, BRAKE_MIN))

    def _abort(self, t: float, est: StateEstimate, data: ModelData, reason: str) -> None:
        """A move tracked too badly: stop into the joint hold where the arm is. A homing move
        (a plan waiting for it) is tried again from there once the arm is still, up to
        ``HOMING_TRIES`` times: an arm falling as the daemon takes it over may outrun the
        first one."""
        self.aborted_moves += 1
        homing = self._then == "plan"
        retry = homing and self._retries < HOMING_TRIES - 1
        self._joint_hold(t, self._brake(t, est, data), f"move aborted: {reason}",
                         "move_aborted")
        if self.exit_when_done and not retry:  # a scenario run cannot go on: end it, failed
            self.failed = True
            self.request_stop(f"move aborted: {reason}")
        if retry:
            self._retries += 1
            self._then = "retry"
        elif homing:
            self._retries = 0
            self._refuse_plan(t, est.q, f"the joint move to {self.start_posture!r} was aborted "
                              f"{HOMING_TRIES} times: {reason}")

    def _joint_start(self, est: StateEstimate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where a joint move starts: the joint reference when the joints are controlled (no
        jump in velocity), else the measured joints at rest acceleration. The acceleration is
        clipped into the move's limits: a brake's (up to ``BRAKE_MAX``) as the start state gave
        ruckig a 1,863 s homing move where 2.8 s do."""
        if self.joints:
            jr = self.joint_path.sample(self.t, self.jref)
            a = self.joint_limits.acceleration
            return jr.q.copy(), jr.qdot.copy(), np.clip(jr.qddot, -a, a)
        return est.q.copy(), est.qdot.copy(), np.zeros(self.model.n)

    def _move_to_posture(self, t: float, est: StateEstimate, name: str, then: str) -> str:
        """A joint move to the posture ``name`` then ``then`` ("plan" or "hold"); TRACK.
        Returns why it cannot be made, or ``""``."""
        q1 = self.postures.get(name)
        if q1 is None:
            known = ", ".join(sorted(self.postures)) or "none configured"
            return f"unknown posture {name!r} (postures: {known})"
        m, margin = self.model, self.settings.joint_position_margin
        if len(q1) != m.n:
            return f"posture {name!r} has {len(q1)} joint angles, the arm {m.n} joints"
        out = np.flatnonzero((q1 < m.q_min + margin) | (q1 > m.q_max - margin))
        if out.size:
            return f"posture {name!r} outside the joint limits (joints {out.tolist()})"
        try:
            move = JointMove(t, *self._joint_start(est), q1, self.joint_limits)
        except MotionError as e:
            return f"joint move to {name!r}: {e}"
        self.joints = True
        self.joint_path = move
        self._then = then
        self.hold_reason = ""
        self.homings += 1
        self.events.append((t, "joint_move", {"posture": name, "then": then,
                                              "duration_s": round(move.duration, 3),
                                              "from": est.q.tolist()}))
        if self.modes.mode is not Mode.TRACK:
            self._go(Mode.TRACK, t, f"joint move to {name}")
        return ""

    def _start_plan(self, t: float, est: StateEstimate, data: ModelData) -> bool:
        """Start the plan: first a joint move to its start posture when the arm is away from
        it or moving (taken over from its present velocity), else the plan from the tool pose
        where it is. Refused (HOLD, ``plan_refused``)
        only when that move cannot be made, or, without a start posture, when the arm is not
        clear of its limits (a plan is relative to the tool pose: from there it would run into
        them)."""
        name = self.start_posture
        if name:
            q1 = self.postures.get(name)
            near = q1 is not None and len(q1) == len(est.q) and float(
                np.abs(q1 - est.q).max()) <= self.loop.motion.posture_tolerance
            moving = float(np.abs(est.qdot).max()) >= MOVING  # a limp arm still falling
            if not near or moving:
                why = self._move_to_posture(t, est, name, "plan")
                if why:
                    return self._refuse_plan(t, est.q, why)
                return True
        return self._begin_plan(t, data.p_e, data.R_e, est.q)

    def _begin_plan(self, t: float, p: np.ndarray, R: np.ndarray, q: np.ndarray) -> bool:
        """The plan from the tool pose ``(p, R)`` (NED), the arm at ``q``."""
        data = self.step.data
        why = arm_clear(self.model, data, q, self.settings.joint_position_margin,
                        self.loop.joint_hold.min_sigma)
        if why:
            self._joint_hold(t, JointHold(q), why)
            return self._refuse_plan(t, q, f"{why} (control.joint_position_margin)")
        self._retries = 0
        self._tool_path(self.plan(t, p.copy(), R.copy()))
        self._plan_origin[:] = self.step.estimate.eta[:3]
        if self.modes.mode is Mode.TRACK:
            self.events.append((t, "plan", {"reason": "after the joint move"}))
        else:
            self._go(Mode.TRACK, t, "plan")
        return True

    def _refuse_plan(self, t: float, q: np.ndarray, reason: str) -> bool:
        """Count and tell a refused plan (the daemon is in HOLD by then: every path here
        either starts from HOLD or has entered the joint hold)."""
        self.refused_plans += 1
        self.events.append((t, "plan_refused", {"reason": reason, "q": np.asarray(q).tolist()}))
        return False

    def _begin_stop(self, t: float, reason: str) -> None:
        mode = self.modes.mode
        self.mode_before_stop = mode
        self.stop_reason = reason
        self._stop_control = mode is Mode.HOLD or mode is Mode.TRACK
        if self._stop_control:
            if self.joints:  # held where the reference is: no homing retry, no plan after it
                self.joint_path = JointHold(self.joint_path.sample(t, self.jref).q)
                self._then = ""
            else:
                self._tool_hold(self.ref.p, self.ref.R)
        self._go(Mode.STOPPING, t, reason)

    def _refuse(self, t: float, raw: Any, reason: str) -> None:
        self.refused_commands += 1
        self.events.append((t, "command_refused", refusal(raw, reason,
                                                          mode=self.modes.mode.name)))

    def _handle(self, cmd: ShoreCommand, t: float, inputs_ok: bool) -> None:
        """A typed command from the supervisor (not real-time critical: allocates)."""
        mode = self.modes.mode
        why = self._apply(cmd, t, mode, inputs_ok)
        if why:
            self._refuse(t, cmd.raw, why)

    def _apply(self, cmd: ShoreCommand, t: float, mode: Mode, inputs_ok: bool) -> str:
        """Carry out ``cmd``; ``""`` or why it was refused."""
        est, data = self.step.estimate, self.step.data
        controlled = mode in (Mode.HOLD, Mode.TRACK) and est is not None
        if isinstance(cmd, TargetCommand):
            if not controlled:
                return f"no target in {mode.name}"
            return self._target(cmd, t, est, data)
        if cmd.mode == "hold":
            if mode is Mode.FAULT:
                if not inputs_ok:
                    return "inputs not healthy: the fault stays latched"
                self._capture = self._capture_joints = True
                self._go(Mode.HOLD, t, "fault reset (hold command)")
                return ""
            if not controlled:
                return f"no hold in {mode.name}"
            if self.joints:
                if mode is Mode.TRACK:  # stop the joint move where its reference is
                    here = JointHold(self.joint_path.sample(t, self.jref).q)
                    self._joint_hold(t, here, "hold command")
                    return ""
                why = arm_clear(self.model, data, est.q, self.settings.joint_position_margin,
                                self.loop.joint_hold.min_sigma)
                if why:
                    return f"joint hold kept: {why}"
                self._tool_hold(data.p_e, data.R_e)
                self.events.append((t, "tool_hold", {"reason": "hold command, arm clear"}))
                return ""
            if mode is Mode.TRACK:
                self._tool_hold(self.ref.p, self.ref.R)
                self._go(Mode.HOLD, t, "hold command")
            return ""
        if cmd.mode == "track":
            if mode is not Mode.HOLD or self.plan is None or est is None:
                return "track: no plan" if self.plan is None else f"no track in {mode.name}"
            ok = self._start_plan(t, est, data)
            return "" if ok else "track: the plan was refused (see plan_refused)"
        # home, stow, posture
        if not controlled:
            return f"no posture move in {mode.name}"
        return self._move_to_posture(t, est, cmd.name, "hold")

    def _target(self, cmd: TargetCommand, t: float, est: StateEstimate, data: ModelData) -> str:
        """A tool move to the target, taken over from the present motion."""
        if self.joints:
            why = arm_clear(self.model, data, est.q, self.settings.joint_position_margin,
                            self.loop.joint_hold.min_sigma)
            if why:
                return f"target: joint hold kept: {why}"
            start = at_rest(data.p_e, data.R_e)
            twist = data.J_e @ self.step.mu
            start.v[:], start.w[:] = twist[:3], twist[3:]
        else:
            start = self.path.sample(t, self._ref_next)
            start = ToolReference(start.p.copy(), start.R.copy(), start.v.copy(),
                                  start.w.copy(), start.a.copy(), start.alpha.copy())
        try:
            path = move_to(t, start, cmd.p, cmd.R, self.tool_limits, cmd.duration)
        except MotionError as e:
            return f"target: {e}"
        self._tool_path(path)
        if self.modes.mode is not Mode.TRACK:
            self._go(Mode.TRACK, t, "target command")
        return ""

    # ------------------------------------------------------------------ telemetry

    def fill(self, rec: Any, wake_us: float, compute_us: float) -> None:
        """Write this tick into a telemetry record of :func:`uvmsd.telemetry.state_dtype`."""
        rec["t"] = self.t
        rec["mode"] = int(self.modes.mode)
        rec["flags"] = int(self.flags)
        vehicle, data, meas = self.step.vehicle(), self.step.data, self.meas
        if vehicle is not None:
            rec["eta"], rec["nu"] = vehicle
        if meas is not None:
            rec["q"] = meas.joints.q
            rec["qdot"] = meas.joints.qdot
        rec["tau_m"] = self.tau
        rec["tau_v"] = self.tau_v  # zeros for a passive vehicle: nothing ever writes it
        rec["p_e"] = data.p_e
        rec["R_e"] = data.R_e.reshape(9)
        rec["p_d"] = self.ref.p
        rec["R_d"] = self.ref.R.reshape(9)
        rec["ee_error"] = self.ee_error
        rec["u_slow"] = self.step.law.u_slow
        rec["wake_us"] = wake_us
        rec["compute_us"] = compute_us
