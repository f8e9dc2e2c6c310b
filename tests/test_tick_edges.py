"""Edges of the daemon's tick that `make mutate` showed untested: a non-finite reference met by
the one-call fast tick (fresh inputs, no slow task due), the joint brake's budget where a
joint has little or no torque left, a homing retry that finds the arm at its posture, the
end of a homing move at a singular posture with and without a plan, a velocity estimate gone
non-finite, a reset whose move back inside the limits ruckig refuses, a vehicle reset while
stopping or after a homing move, the tick count, a fresh tick's status, the command and event
queues' bounds, inputs ready late.
Socket-free, lock-step."""

from __future__ import annotations

import numpy as np

from tests.test_motion import Rig, faulted_beyond_a_limit
from tests.test_tick_account import _Broken, _vehicle_resets
from uvmsd.daemon import Flag, Mode


def test_a_non_finite_reference_on_a_one_call_tick_sends_the_safe_action_at_once(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == 1)  # the next tick is a fast one
    assert k.step.fusable and not k.joints
    k.path = _Broken(k.path, "p")
    safe_ticks = k.safe_ticks
    rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "non-finite reference"
    assert k.safe_ticks == safe_ticks + 1 and k.flags & Flag.SAFE_ACTION
    assert k.flags & Flag.NON_FINITE and not k.flags & Flag.DEGRADED
    assert np.isfinite(rig.cmd.tau_m).all()


def _brake(cfg, model, h_star, M_star, qdot):
    from types import SimpleNamespace

    from uvmsd.control.types import StateEstimate

    k = Rig(cfg, model).tick
    est = StateEstimate(np.zeros(6), np.zeros(6), np.zeros(model.n), np.asarray(qdot, float))
    return k._brake(1.0, est, SimpleNamespace(h_star=np.asarray(h_star, float),
                                              M_star=np.asarray(M_star, float)))


def test_a_joint_whose_static_torque_exceeds_its_limit_brakes_every_joint_gently(cfg, model):
    """No torque left on one moving joint (``|h*| > tau_max``): its budget is zero, so every
    joint brakes at the gentlest ``BRAKE_MIN`` (1 rad/s^2), not what a floor would allow."""
    from uvmsd.daemon.tick import BRAKE_MIN

    h = np.zeros(model.n)
    h[2] = 1.5 * model.tau_max[2]
    M = np.diag(np.linspace(0.05, 0.5, model.n)) + 0.01  # coupled
    b = _brake(cfg, model, h, M, np.full(model.n, 0.5))
    np.testing.assert_array_equal(np.abs(b.a), np.full(model.n, BRAKE_MIN))


def test_a_joint_with_little_torque_left_scales_the_others_down_with_it(cfg, model):
    """Decoupled joints, one with torque for only half of ``BRAKE_MIN``: its deceleration is
    first raised to ``BRAKE_MIN``, which it cannot afford, so all are scaled by the 0.5 it
    can (then the floor brings it back to ``BRAKE_MIN``); the others from their own share."""
    from uvmsd.daemon.tick import BRAKE_MAX, BRAKE_MIN

    share = cfg.loop.joint_hold.brake_share
    M = np.diag(np.full(model.n, 0.1))
    h = np.zeros(model.n)
    h[0] = model.tau_max[0] - 0.5 * BRAKE_MIN * 0.1 / share  # budget: 0.5 BRAKE_MIN M_00
    b = _brake(cfg, model, h, M, np.full(model.n, 0.5))
    own = np.clip(share * (model.tau_max - np.abs(h)) / 0.1, BRAKE_MIN, BRAKE_MAX)
    want = np.maximum(0.5 * own, BRAKE_MIN)
    np.testing.assert_allclose(np.abs(b.a), want, rtol=1e-12)
    assert np.abs(b.a)[1:].max() < BRAKE_MAX  # the scale-down acted on the others


def test_a_homing_retry_that_finds_the_arm_at_the_posture_begins_the_plan_there(cfg, model):
    """A homing move aborted; by the time the arm is still for the retry it is at the start
    posture (here: the posture moved to where it stopped): the retry begins the plan from the
    tool pose there (TRACK), no second joint move."""
    from tests.test_tick_account import _homing_always_aborted

    rig = _homing_always_aborted(cfg, model)
    k = rig.tick
    rig.run(until=lambda k: k.aborted_moves == 1, limit=20000)
    assert k._then == "retry"
    rig.run(until=lambda k: float(np.abs(k.step.estimate.qdot).max()) < 0.2, limit=20000)
    k.postures["home"] = k.joint_path.sample(rig.t, k.jref).q.copy()  # where the hold stops it
    rig.run(until=lambda k: k.mode is Mode.TRACK, limit=20000)
    assert k.motion == "tool_move" and k.aborted_moves == 1 and k.refused_plans == 0
    assert [kind for _, kind, _ in k.events].count("joint_move") == 1


def test_a_plan_after_homing_to_a_singular_posture_is_refused_in_time(cfg, model):
    """The start posture singular (the tool Jacobian's sigma_min ~1e-5, within the joint
    limits): the homing move gets there (TRACK), then the plan is refused into a joint hold
    where the arm is (HOLD), the change of mode told at that tick's time."""
    from tests.test_tick_account import _plan, _told

    posture = np.array(cfg.postures["home"], float)
    posture[[1, 2, 4]] = 1.5, -0.5, -0.75
    rig = Rig(cfg, model, plan=_plan(cfg), start_posture="home")
    k = rig.tick
    k.postures["home"] = posture
    rig.run(until=lambda k: k.refused_plans == 1, limit=20000)
    assert k.mode is Mode.HOLD and k.hold_kind == "joint" and k.homings == 1
    t, old, new, reason = k.modes.history[-1]
    assert (t, old, new) == (k.t, Mode.TRACK, Mode.HOLD) and reason.startswith("joint hold: ")
    _told(k)


def test_homing_without_a_plan_to_a_singular_posture_ends_in_a_joint_hold_in_time(cfg, model):
    """No plan: the end of the homing move settles the arm; at a singular posture that is the
    joint hold (not the tool hold), the change of mode to HOLD told at that tick's time."""
    from tests.test_tick_account import _told

    posture = np.array(cfg.postures["home"], float)
    posture[[1, 2, 4]] = 1.5, -0.5, -0.75  # sigma_min ~1e-5, as above
    rig = Rig(cfg, model, start_posture="home")
    k = rig.tick
    k.postures["home"] = posture
    rig.run(until=lambda k: k.homings == 1 and k.mode is Mode.HOLD, limit=20000)
    assert k.hold_kind == "joint" and k.refused_plans == 0
    assert [kind for _, kind, _ in k.events].count("posture_reached") == 1
    assert [p["then"] for _, kind, p in k.events if kind == "joint_move"] == ["hold"]
    t, old, new, reason = k.modes.history[-1]
    assert (t, old, new) == (k.t, Mode.TRACK, Mode.HOLD) and reason.startswith("joint hold: ")
    _told(k)


class _NanVelocity:
    """The step's estimator with a defect: its velocity estimate reads NaN (its position
    estimate and everything else as the real one's)."""

    def __init__(self, estimator):
        self._estimator = estimator

    def __getattr__(self, name):
        return getattr(self._estimator, name)

    @property
    def nu(self):
        return np.full(6, np.nan)


def test_a_non_finite_velocity_estimate_with_a_finite_position_faults(cfg, model):
    """The daemon's check of the estimate covers ``nu`` as well as ``eta``: a velocity
    estimate gone non-finite (a defect; the estimator rejects non-finite messages) faults
    at that tick with the safe action, on the one-call fast tick."""
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == 1)
    assert k.step.fusable and not k.joints
    k.step.estimator = _NanVelocity(k.step.estimator)
    assert np.isfinite(k.step.estimator.eta).all()
    rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "non-finite vehicle estimate"
    assert k.flags & Flag.NON_FINITE and k.flags & Flag.SAFE_ACTION
    assert np.isfinite(rig.cmd.tau_m).all()


def test_a_reset_whose_move_back_inside_the_limits_is_refused_keeps_the_brake(cfg, model,
                                                                             monkeypatch):
    """A fault reset finds a joint beyond its limit, and the move back inside cannot be
    computed (ruckig refuses it: here every joint move is refused): the tick does not raise;
    the arm stays in the reset's brake to rest, in HOLD."""
    import uvmsd.daemon.tick as tick_module
    from uvmsd.trajectory import JointBrake, JointMove, MotionError

    class Refused(JointMove):
        def __init__(self, *args, **kwargs):
            raise MotionError("refused (test)")

    rig = faulted_beyond_a_limit(cfg, model)
    k = rig.tick
    monkeypatch.setattr(tick_module, "JointMove", Refused)
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(200)
    assert k.mode is Mode.HOLD and k.hold_kind == "joint" and k.hold_reason == "fault reset"
    assert isinstance(k.joint_path, JointBrake) and k.faults == 1


def test_a_vehicle_reset_while_stopping_holds_the_tool_where_it_is_and_goes_on_stopping(
        cfg, model):
    """The vehicle's estimate jumps during the stop's hold: the tool is held where it is
    now (not at the old frame's point), the mode stays STOPPING (no transition the diagram
    refuses: STOPPING -> HOLD was tried before) and the stop finishes."""
    resets, mutate = _vehicle_resets()
    rig = Rig(cfg, model, mutate=mutate).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    k.request_stop("test")
    rig.run(2)
    assert k.mode is Mode.STOPPING
    resets["n"] = 1
    rig.run(1)
    assert k.vehicle_resets == 1 and k.mode is Mode.STOPPING and k.modes.refused == 0
    np.testing.assert_array_equal(k.path.p0, k.step.data.p_e)
    rig.run(until=lambda k: k.finished, limit=5000)
    assert k.modes.refused == 0 and k.faults == 0


def test_the_tick_count_is_the_ticks_run(cfg, model):
    """``ticks`` (the status's count) is one per call, through STARTUP, WAIT_INPUTS and HOLD;
    a tick started on inputs already fresh passes STARTUP and WAIT_INPUTS in its first call."""
    from uvmsd.config.postures import postures
    from uvmsd.daemon import DaemonTick

    rig = Rig(cfg, model).run(137)
    assert rig.tick.ticks == 137 and rig.tick.mode is Mode.HOLD
    rig.tick = DaemonTick(model, cfg.control, cfg.loop, None, postures=postures(cfg))
    rig.run(1)
    assert rig.tick.mode is Mode.HOLD and rig.tick.ticks == 1
    assert [(old, new) for _, old, new, _ in rig.tick.modes.history] == [
        (Mode.STARTUP, Mode.WAIT_INPUTS), (Mode.WAIT_INPUTS, Mode.HOLD)]


def test_a_vehicle_reset_after_a_homing_move_holds_the_tool_where_it_is(cfg, model):
    """Homing done and the tool held (the finished joint move still the last joint path): a
    vehicle reset holds the tool at its pose in the new estimate's frame."""
    from uvmsd.trajectory import JointMove

    resets, mutate = _vehicle_resets()
    rig = Rig(cfg, model, start_posture="home", mutate=mutate)
    k = rig.tick
    rig.run(until=lambda k: k.homings == 1 and k.motion == "tool_hold", limit=20000)
    rig.run(50)
    assert isinstance(k.joint_path, JointMove) and not k.joints
    resets["n"] = 1
    rig.run(1)
    assert k.vehicle_resets == 1 and k.mode is Mode.HOLD and k.motion == "tool_hold"
    np.testing.assert_array_equal(k.path.p0, k.step.data.p_e)
    np.testing.assert_array_equal(k.path.R0, k.step.data.R_e)


def test_a_fresh_tick_reports_nothing_happened(cfg, model):
    """Before its first call a tick's status is well-formed: STARTUP, counters zero, figures
    NaN (nothing measured), reasons empty strings, flags clear, not finished, no joint law."""
    import math

    from uvmsd.config.postures import postures
    from uvmsd.daemon import DaemonTick

    k = DaemonTick(model, cfg.control, cfg.loop, None, postures=postures(cfg))
    assert k.mode is Mode.STARTUP and k.flags == Flag.NONE and k.motion == "tool_hold"
    assert k.joints is False and k.finished is False and k.failed is False
    for name in ("hold_reason", "fault_reason", "stop_reason", "hold_kind"):
        assert getattr(k, name) == "", name
    for name in ("ticks", "faults", "degraded_ticks", "safe_ticks", "saturated_ticks",
                 "torque_saturated_ticks", "refused_commands", "refused_plans",
                 "aborted_moves", "homings", "vehicle_resets", "ee_count"):
        assert getattr(k, name) == 0 and isinstance(getattr(k, name), int), name
    for name in ("ee_sq_sum", "ee_max", "drift_max"):
        assert getattr(k, name) == 0.0, name
    for name in ("ee_error", "drift", "joint_error", "stop_s", "ee_rms", "t"):
        assert math.isnan(getattr(k, name)), name
    assert k.cmd.tau_v is None and not np.any(k.cmd.tau_m)
    assert k.postures["home"].dtype == float


def test_a_command_flood_keeps_the_newest_commands_and_events_within_their_bounds(cfg, model):
    """The queues the supervisor thread fills are bounded (a flood cannot grow the tick's
    memory): 16 commands, the newest kept; 1,024 events, the newest kept."""
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    for i in range(40):
        k.command({"kind": "mode", "mode": "hold", "id": i})
    assert len(k.commands) == 16 and [c.id for c in k.commands] == list(range(24, 40))
    for i in range(2000):
        k.command({"kind": "mode", "mode": "nonsense", "id": i})
    assert len(k.events) == 1024 and k.refused_commands == 2000
    assert k.events[-1][1] == "command_refused" and k.events[0][2]["id"] == 2000 - 1024


def test_inputs_ready_late_still_run_the_slow_task_at_the_capture(cfg, model):
    """The vehicle state stale for the first 14 ticks: HOLD is entered in the second block
    of ``slow_every`` ticks, and that capture tick runs the slow task at once (the task's
    smallest singular value known, not the restart's zero)."""
    rig = None

    def mutate(meas, t):
        if rig.i < 14:
            meas.vehicle.attitude_stamp = t - 10.0
        return meas

    rig = Rig(cfg, model, mutate=mutate)
    k = rig.tick
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    assert (rig.i - 1) // cfg.loop.slow_every == 1  # the capture's block
    assert k.step.law.task_sigma_min > 0.05  # 0.12 at the home posture
