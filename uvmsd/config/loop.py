"""The `loop` section of the config: the cyclic executive, real-time set-up, watchdogs, safety.

Consumed by the daemon (:mod:`uvmsd.daemon`); `uvmsd sim` (lock-step) uses only the rates.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Literal

from uvmsd.config.engine import Issue, Section, param, section


@section
class RealtimeConfig(Section):
    """Real-time set-up of the control thread; every step is optional and, when the OS refuses
    it, reported (not fatal)."""

    priority: int = param(
        80, ge=0, le=99, doc="SCHED_FIFO priority of the control thread only (0 = normal policy)"
    )
    helper_priority: int = param(
        0, ge=0, le=99, doc="SCHED_FIFO priority of the daemon's other threads (supervisor, "
        "drivers), below the control thread's: one holding the GIL is not preempted by other "
        "processes while the control thread waits for it (0, or priority 0: normal policy; "
        "opt-in, see docs/daemon.md)"
    )
    lock_memory: bool = param(True, doc="mlockall(MCL_CURRENT | MCL_FUTURE) after start-up")
    cpus: tuple[int, ...] = param((), doc="CPU affinity of the control thread (empty = any)")
    gc_freeze: bool = param(
        True, doc="gc.freeze() after start-up and the cyclic GC off while the loop runs"
    )
    spin_us: float = param(
        300.0, ge=0, le=5000, unit="us",
        doc="sleep until this long before each deadline, then spin (0 = sleep only)",
    )
    timer_slack_ns: int = param(
        1, ge=0, doc="prctl(PR_SET_TIMERSLACK) of the control thread (0 = leave the default)"
    )
    switch_interval_us: float = param(
        0.0, ge=0, le=100000, unit="us",
        doc="sys.setswitchinterval for the process (0 = leave Python's 5 ms default)",
    )

    def validate(self) -> Iterator[Issue]:
        if self.priority > 0 and self.helper_priority >= self.priority:
            yield Issue(("helper_priority",), f"below priority ({self.priority})",
                        str(self.helper_priority))


@section
class WatchdogConfig(Section):
    """Input watchdogs (ages against the backend clock)."""

    joint_timeout_ticks: int = param(
        5, ge=1, doc="a joint state older than this many fast ticks -> FAULT"
    )
    vehicle_timeout_s: float = param(
        1.0, gt=0, unit="s",
        doc="attitude or position older than this -> DEGRADED (u_slow off, vehicle static) "
        "until fresh again (ArduSub position can come at only ~3 Hz)",
    )
    inputs_timeout_s: float = param(
        10.0, gt=0, unit="s", doc="WAIT_INPUTS longer than this -> FAULT"
    )


@section
class StopConfig(Section):
    """SIGTERM/SIGINT or a stop command: hold the reference, ramp to the safe action, exit."""

    hold_s: float = param(0.2, ge=0, unit="s", doc="hold the tool where it is (reference frozen)")
    ramp_s: float = param(0.2, ge=0, unit="s", doc="then blend the torque to the safe action")

    def validate(self) -> Iterator[Issue]:
        if self.hold_s + self.ramp_s > 0.5:
            yield Issue(("ramp_s",), "hold_s + ramp_s <= 0.5 s",
                        f"{self.hold_s + self.ramp_s:g} s")


@section
class MotionLimits(Section):
    """Limits of every commanded motion (ruckig, :mod:`uvmsd.trajectory`): tool moves (a
    ``target`` command, a mission's legs) bound the norms of the tool's linear and angular
    velocity, acceleration and jerk; joint-space moves (homing, ``home``, ``stow``, a posture)
    bound each joint. A move whose tracking error passes its abort bound stops into the joint
    hold."""

    max_speed: float = param(0.1, gt=0, unit="m/s", doc="peak tool speed")
    max_acceleration: float = param(0.25, gt=0, unit="m/s^2", doc="peak tool acceleration")
    max_jerk: float = param(1.0, gt=0, unit="m/s^3", doc="peak tool jerk")
    max_angular_speed: float = param(0.5, gt=0, unit="rad/s", doc="peak tool angular speed")
    max_angular_acceleration: float = param(
        1.0, gt=0, unit="rad/s^2", doc="peak tool angular acceleration"
    )
    max_angular_jerk: float = param(4.0, gt=0, unit="rad/s^3", doc="peak tool angular jerk")
    joint_speed: float = param(
        0.25, gt=0, le=1, doc="joint moves: peak speed as a share of each joint's max_velocity"
    )
    joint_acceleration: float = param(1.0, gt=0, unit="rad/s^2", doc="joint moves, per joint")
    joint_jerk: float = param(5.0, gt=0, unit="rad/s^3", doc="joint moves, per joint")
    abort_error: float = param(
        0.1, gt=0, unit="m", doc="a tool move (target, mission, scenario) whose tool error "
        "passes this stops into the joint hold"
    )
    abort_joint_error: float = param(
        0.3, gt=0, unit="rad", doc="a joint move whose joint error passes this stops into the "
        "joint hold"
    )
    settle_s: float = param(
        3.0, ge=0, unit="s", doc="after a joint move to a plan's start posture, hold the joints "
        "at most this long until the arm (|qdot| < 0.05 rad/s) and the vehicle (|v| < 0.02 m/s, "
        "|w| < 0.05 rad/s) are still, then start the plan"
    )
    posture_tolerance: float = param(
        0.05, gt=0, unit="rad", doc="a plan starts without homing when every joint is this "
        "close to its start posture"
    )


@section
class JointHoldConfig(Section):
    """The joint-space hold and joint moves (:mod:`uvmsd.control.joint_hold`): PD on the joints
    through the partially linearized arm (Eq. 53), gravity and buoyancy compensated, the
    vehicle's reaction fed forward. Used where a tool hold is unsafe (near a joint limit or a
    singularity, after a fault reset, after an aborted move) and for joint moves."""

    stiffness: float = param(25.0, gt=0, unit="1/s^2", doc="K_q of q_ddot = K_q e + D_q e_dot")
    damping: float = param(10.0, gt=0, unit="1/s", doc="D_q (critical: 2 sqrt(K_q))")
    min_sigma: float = param(
        0.02, ge=0, doc="the arm is clear of a singularity when the smallest singular value of "
        "the tool Jacobian's arm columns is above this (m or rad per rad)"
    )
    brake_share: float = param(
        0.5, gt=0, le=1, doc="a joint found moving (fault reset, aborted move, arm not clear) "
        "is braked to rest at the deceleration this share of its torque beyond the model's "
        "h* gives it (through M*, coupling included), then held where it stopped"
    )


@section
class LoopConfig(Section):
    """Multirate cyclic executive: fast manipulator task, slow vehicle task every k-th tick."""

    fast_rate_hz: float = param(500.0, ge=1, le=1000, unit="Hz")
    slow_rate_hz: float = param(50.0, gt=0, unit="Hz")
    realtime: RealtimeConfig = param(factory=RealtimeConfig)
    watchdog: WatchdogConfig = param(factory=WatchdogConfig)
    safe_action: Literal["damping", "zero"] = param(
        "damping", doc="on FAULT and at exit: joint damping only (tau = -K qdot, clipped) or zero "
        "torque"
    )
    safe_damping: float = param(
        2.0, ge=0, unit="N m s/rad",
        doc="K of the damping safe action (per joint at most 0.25 x its least inertia / period)",
    )
    stop: StopConfig = param(factory=StopConfig)
    motion: MotionLimits = param(factory=MotionLimits)
    joint_hold: JointHoldConfig = param(factory=JointHoldConfig)
    mission: str = param(
        "", doc="a mission of config/missions (name or file) to track after start-up ('' = hold)"
    )
    stats_window_s: float = param(
        10.0, gt=0, le=600, unit="s", doc="window of the timing percentiles in the status"
    )
    status_rate_hz: float = param(
        4.0, gt=0, le=50, unit="Hz",
        doc="status line rate (commands and events are passed on every 20 ms)",
    )

    @property
    def slow_every(self) -> int:
        """Fast ticks per slow tick, k = fast_rate_hz / slow_rate_hz."""
        return round(self.fast_rate_hz / self.slow_rate_hz)

    def validate(self) -> Iterator[Issue]:
        ratio = self.fast_rate_hz / self.slow_rate_hz
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            yield Issue(
                ("slow_rate_hz",),
                f"fast_rate_hz ({self.fast_rate_hz:g}) divided by an integer >= 1",
                f"{self.slow_rate_hz:g} (ratio {ratio:.4g})",
            )
