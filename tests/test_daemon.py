"""The daemon's tick in lock-step (no clock, no thread): every mode transition, the watchdogs,
the safe actions, the stop sequence, and torques within limits whatever the inputs."""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uvmsd.backend import JointMeasurement, Measurements, VehicleMeasurement
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.daemon import TRANSITIONS, DaemonTick, Flag, Mode, ModeMachine, make_backend
from uvmsd.daemon.mission import Passes, load_mission, mission_names
from uvmsd.daemon.safety import clamp_torque, safe_torque
from uvmsd.errors import ConfigError

T0 = 1000.0  # backend clock at the first tick (s)


def _loop(cfg, **changes):
    return dataclasses.replace(cfg.loop, **changes)


class Rig:
    """A DaemonTick against the simulated ODIN in lock-step; ``mutate(meas, t)`` tampers with
    the measurements (copies) before the tick sees them."""

    def __init__(self, cfg, model, plan=None, loop=None, **kw):
        self.model = model
        self.backend = make_backend(cfg, model, None, load_mission("demo"))
        self.backend.activate()
        self.tick = DaemonTick(model, cfg.control, loop or cfg.loop, plan, **kw)
        self.dt = self.tick.dt
        self.i, self.t = 0, T0
        self.mutate = None
        self.cmd = None

    def run(self, n=1, until=None, limit=5000):
        for _ in range(limit if until else n):
            meas = self.backend.read(self.t, self.dt)
            if self.mutate is not None:
                meas = self.mutate(_copy(meas), self.t)
            self.cmd = self.tick.tick(self.i, self.t, meas)
            self.backend.write(self.t, self.dt, self.cmd)
            self.i += 1
            self.t += self.dt
            if until is not None and until(self.tick):
                return self.cmd
        assert until is None, "condition never met"
        return self.cmd

    def to_hold(self):
        self.run(until=lambda k: k.mode is Mode.HOLD)
        self.run(5)
        return self


def _started(cfg, model, start: str, ticks: int) -> Rig:
    """A rig in HOLD, or (``start`` TRACK) ``ticks`` into a 5 cm move of the tool."""
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    if start == "TRACK":
        k.command({"kind": "target", "p": (k.ref.p + 0.05).tolist(), "R": k.ref.R.tolist()})
        rig.run(ticks)
        assert k.mode is Mode.TRACK
    return rig


def _copy(m: Measurements) -> Measurements:
    v, j = m.vehicle, m.joints
    return Measurements(
        m.t,
        VehicleMeasurement(v.eta.copy(), v.nu.copy(), v.attitude_stamp, v.position_stamp,
                           v.resets),
        JointMeasurement(j.q.copy(), j.qdot.copy(), j.tau.copy(), j.stamp.copy()),
    )


# ---------------------------------------------------------------- the state machine


# the diagram of uvmsd.daemon.modes, written out here (not read from TRANSITIONS)
ALLOWED = {
    ("STARTUP", "WAIT_INPUTS"), ("STARTUP", "FAULT"), ("STARTUP", "STOPPING"),
    ("WAIT_INPUTS", "HOLD"), ("WAIT_INPUTS", "FAULT"), ("WAIT_INPUTS", "STOPPING"),
    ("HOLD", "TRACK"), ("HOLD", "FAULT"), ("HOLD", "STOPPING"),
    ("TRACK", "HOLD"), ("TRACK", "FAULT"), ("TRACK", "STOPPING"),
    ("FAULT", "HOLD"), ("FAULT", "STOPPING"),
}


def test_transition_table_refuses_everything_else():
    """Each of the 36 (from, to) pairs: the 14 of the diagram are taken, the rest refused and
    counted, and a refused one leaves the mode, its time and the history as they were."""
    assert {(a.name, b.name) for a in Mode for b in TRANSITIONS[a]} == ALLOWED
    for a in Mode:
        for b in Mode:
            m = ModeMachine()
            m.mode, m.since = a, 1.0
            allowed = (a.name, b.name) in ALLOWED
            assert m.go(b, 2.0, "test") is allowed
            assert m.mode is (b if allowed else a)
            assert m.since == (2.0 if allowed else 1.0) and m.refused == (0 if allowed else 1)
            assert m.history == ([(2.0, a, b, "test")] if allowed else [])


def test_startup_wait_inputs_hold(cfg, model):
    rig = Rig(cfg, model)
    rig.run(1)
    k = rig.tick
    assert k.mode is Mode.WAIT_INPUTS  # STARTUP -> WAIT_INPUTS on the first tick
    assert k.flags & Flag.SAFE_ACTION  # nothing but the safe action before the inputs
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    rig.run(1)
    # HOLD holds the tool where it was when the inputs came
    assert np.linalg.norm(k.ref.p - k.step.data.p_e) < 2e-3
    assert not k.flags & Flag.SAFE_ACTION
    assert [h[2] for h in k.modes.history] == [Mode.WAIT_INPUTS, Mode.HOLD]


def test_wait_inputs_faults_when_no_vehicle_arrives(cfg, model):
    loop = _loop(cfg, watchdog=dataclasses.replace(cfg.loop.watchdog, inputs_timeout_s=0.05))
    rig = Rig(cfg, model, loop=loop)

    def no_vehicle(m, t):
        m.vehicle.attitude_stamp = m.vehicle.position_stamp = math.nan
        return m

    rig.mutate = no_vehicle
    rig.run(until=lambda k: k.mode is not Mode.WAIT_INPUTS and k.ticks > 1, limit=200)
    assert rig.tick.mode is Mode.FAULT
    assert "inputs" in rig.tick.fault_reason
    assert rig.tick.flags & Flag.SAFE_ACTION


def test_hold_track_on_target_then_hold_when_done(cfg, model):
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    target = k.ref.p + np.array([0.0, 0.0, -0.03])
    k.command({"kind": "target", "p": target.tolist(), "R": k.ref.R.tolist(), "duration": 0.3})
    rig.run(1)
    assert k.mode is Mode.TRACK
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    assert np.allclose(k.ref.p, target)  # the reference ends on the target and holds it
    assert k.modes.reason == "trajectory done"
    rig.run(200)
    assert k.mode is Mode.HOLD and k.ee_error < 0.02


def test_track_to_hold_on_hold_command_and_back_with_a_plan(cfg, model):
    mission = load_mission("demo")
    plan = lambda t0, p0, R0: Passes(mission, t0, p0, R0, cfg.loop.motion)  # noqa: E731
    rig = Rig(cfg, model, plan=plan)
    rig.run(until=lambda k: k.mode is Mode.TRACK)  # the plan starts once the inputs are ready
    k = rig.tick
    rig.run(700)  # past the first hold: moving
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(1)
    assert k.mode is Mode.HOLD
    p = k.ref.p.copy()
    rig.run(20)
    assert np.allclose(k.ref.p, p)  # frozen where the reference was
    k.command({"kind": "mode", "mode": "track"})
    rig.run(1)
    assert k.mode is Mode.TRACK


def test_a_plan_is_refused_while_a_joint_lies_at_its_limit(cfg, model):
    # an arm that fell before the daemon took it over: the mission (relative to the tool pose)
    # would start at the limit; HOLD instead, with the reason, until the arm is clear of it
    mission = load_mission("demo")
    plan = lambda t0, p0, R0: Passes(mission, t0, p0, R0, cfg.loop.motion)  # noqa: E731
    rig = Rig(cfg, model, plan=plan)
    margin = cfg.control.joint_position_margin

    def fallen(meas, t):
        meas.joints.q[2] = model.q_min[2] + 0.5 * margin
        return meas
    rig.mutate = fallen
    rig.to_hold()
    k = rig.tick
    rig.run(200)
    assert k.mode is Mode.HOLD
    refused = [f for _, kind, f in k.events if kind == "plan_refused"]
    assert len(refused) == 1 and "joints [2]" in refused[0]["reason"]
    k.command({"kind": "mode", "mode": "track"})  # still there: refused again
    rig.run(1)
    assert k.mode is Mode.HOLD
    assert [kind for _, kind, _ in k.events][-2:] == ["plan_refused", "command_refused"]
    rig.mutate = None  # the arm is clear of its limits: the operator starts the mission
    rig.run(1)
    k.command({"kind": "mode", "mode": "track"})
    rig.run(1)
    assert k.mode is Mode.TRACK


def test_commands_refused_where_they_make_no_sense(cfg, model):
    rig = Rig(cfg, model)
    rig.run(1)
    k = rig.tick
    k.command({"kind": "target", "p": [0, 0, 0], "R": np.eye(3).tolist(), "duration": 1.0})
    rig.run(1)
    assert k.mode is Mode.WAIT_INPUTS and k.refused_commands == 1
    rig.to_hold()
    k.command({"kind": "mode", "mode": "track"})  # no plan to track
    rig.run(1)
    assert k.mode is Mode.HOLD and k.refused_commands == 2
    assert any(kind == "command_refused" for _, kind, _ in k.events)


# ---------------------------------------------------------------- watchdogs and faults


def _stale_joint(j: int, ticks: int):
    def mutate(m, t):
        m.joints.stamp[j] = t - ticks * 0.002
        return m

    return mutate


@pytest.mark.parametrize("start", ["HOLD", "TRACK"])
def test_stale_joint_faults_with_damping_on_fresh_joints(cfg, model, start):
    rig = _started(cfg, model, start, 50)
    k = rig.tick
    n = cfg.loop.watchdog.joint_timeout_ticks
    rig.mutate = _stale_joint(2, n)  # exactly at the limit: still fresh
    rig.run(1)
    assert k.mode is Mode[start]
    rig.mutate = _stale_joint(2, n + 1)
    cmd = rig.run(1)
    assert k.mode is Mode.FAULT and "stale" in k.fault_reason
    assert k.flags & Flag.JOINT_STALE and k.flags & Flag.SAFE_ACTION
    qdot = k.meas.joints.qdot
    expected = np.clip(-k.K_safe * qdot, -model.tau_max, model.tau_max)
    expected[2] = 0.0  # a stale velocity must not become a constant push
    assert np.allclose(cmd.tau_m, expected)


@pytest.mark.parametrize("hz", [250.0, 500.0])
def test_the_damping_safe_action_brings_the_light_wrist_to_rest_without_chatter(cfg, model, hz):
    """FAULT (one joint stale) with the wrist roll spun to 8 rad/s: its safe-action damping is
    bounded by its inertia and the period, so it slows to rest without changing sign more
    than a few times. Measured: 3 (250 Hz) and 7 (500 Hz) sign changes, peak 0.5-0.9 N m,
    |qdot| <= 0.05 rad/s over the last 0.25 s; one K = 2 N m s/rad for every joint gave 83
    sign changes at +-20 N m and 31 rad/s at 250 Hz, 55 sign changes at 500 Hz."""
    c = dataclasses.replace(cfg, loop=_loop(cfg, fast_rate_hz=hz))
    rig = Rig(c, model).to_hold()
    k = rig.tick
    assert k.K_safe[5] < 0.5 * cfg.loop.safe_damping  # the wrist's bound is what acts
    np.testing.assert_array_equal(k.K_safe[1:3], cfg.loop.safe_damping)  # heavy joints: K
    rig.mutate = _stale_joint(2, 10**6)
    rig.run(until=lambda k: k.mode is Mode.FAULT)
    rig.backend.plant.mu[6 + 5] = 8.0
    taus, qdots = [], []
    for _ in range(int(0.5 * hz)):
        taus.append(rig.run(1).tau_m[5])
        qdots.append(rig.backend.truth().qdot[5])
    assert k.mode is Mode.FAULT
    assert np.count_nonzero(np.diff(np.sign(taus))) <= 15
    assert np.max(np.abs(taus)) <= 2.0
    assert np.max(np.abs(qdots[len(qdots) // 2:])) <= 0.15


def test_zero_torque_safe_action(cfg, model):
    rig = Rig(cfg, model, loop=_loop(cfg, safe_action="zero")).to_hold()
    rig.mutate = _stale_joint(0, 100)
    cmd = rig.run(1)
    assert rig.tick.mode is Mode.FAULT
    assert np.all(cmd.tau_m == 0.0)


@pytest.mark.parametrize("where", ["q", "qdot", "eta", "nu", "inf"])
def test_non_finite_input_faults(cfg, model, where):
    rig = Rig(cfg, model).to_hold()

    def poison(m, t):
        if where in ("q", "qdot"):
            getattr(m.joints, where)[1] = math.nan
        elif where == "inf":
            m.joints.q[0] = math.inf
        else:  # a fresh vehicle message carrying NaN
            getattr(m.vehicle, where)[2] = math.nan
            m.vehicle.attitude_stamp = m.vehicle.position_stamp = t
        return m

    rig.mutate = poison
    cmd = rig.run(1)
    k = rig.tick
    assert k.mode is Mode.FAULT and k.flags & Flag.NON_FINITE
    assert np.isfinite(cmd.tau_m).all() and np.all(np.abs(cmd.tau_m) <= model.tau_max)


@pytest.mark.parametrize("phase", [0, 1])  # a slow tick (a tick in pieces), a fast one (one call)
def test_a_finite_message_that_overflows_the_estimate_faults_with_that_reason(cfg, model, phase):
    """A finite but absurd velocity (1.5e308 m/s) makes the estimator's prediction overflow:
    FAULT "non-finite vehicle estimate" (not a controller fault) on slow and fast ticks."""
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == phase)

    def absurd(m, t):
        m.vehicle.nu[0] = 1.5e308
        m.vehicle.attitude_stamp = m.vehicle.position_stamp = t
        return m

    rig.mutate = absurd
    cmd = rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "non-finite vehicle estimate"
    assert [(t, e) for t, e, _ in k.events][-1] == (k.t, "fault")  # told at this tick
    assert np.isfinite(cmd.tau_m).all() and np.all(np.abs(cmd.tau_m) <= model.tau_max)


def test_hold_entered_on_a_fast_tick_holds_the_tool_at_once(cfg, model):
    """The tick that enters HOLD (a fast tick, not a slow one) anchors the hold where the tool
    is: no tick from there on is far off or saturated (measured: 3.0 mm at most, 0 saturated;
    an anchor delayed to the next slow tick tracks the old origin for up to 9 ticks)."""
    for offset in range(1, 3):
        rig = Rig(cfg, model)
        while True:
            rig.run(1)
            if rig.tick.mode is Mode.WAIT_INPUTS and rig.i % cfg.loop.slow_every == offset - 1:
                break
        rig.run(until=lambda k: k.mode is Mode.HOLD)
        rig.run(20)
        k = rig.tick
        assert k.ee_max < 0.01 and k.torque_saturated_ticks == 0, (offset, k.ee_max)


def test_a_fault_reset_within_one_slow_period_still_captures_the_joint_hold(cfg, model):
    """A one-tick fault (a joint stale) reset by ``hold`` at the next tick, both inside one slow
    period (the reset's tick is a fast one): the reset enters the joint hold at once."""
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == 1)
    rig.mutate = _stale_joint(2, 10**6)
    rig.run(1)
    assert k.mode is Mode.FAULT
    rig.mutate = None
    k.command({"kind": "mode", "mode": "hold", "id": 1})
    rig.run(1)
    assert k.mode is Mode.HOLD and k.hold_kind == "joint" and k.hold_reason == "fault reset"


def test_the_slow_task_and_the_arm_check_run_every_slow_every_ticks(cfg, model):
    """Over 100 ticks in HOLD the slow task runs once every ``loop.slow_every`` ticks, and a
    joint limit that closes in on the arm is seen by the next slow tick: the joint hold."""
    rig = Rig(cfg, model).to_hold()
    k, slow, in_one_call = rig.tick, [], []
    update_slow, fused = k.step.law.update_slow, k.step.fused
    k.step.law.update_slow = lambda *a: (slow.append(rig.i), update_slow(*a))[1]

    def counted(t, meas, ref, slow_task, joint_age=0.0):  # a slow tick in one call
        if slow_task:
            slow.append(rig.i)
            in_one_call.append(rig.i)
        return fused(t, meas, ref, slow_task, joint_age)

    k.step.fused = counted
    rig.run(100)
    assert len(slow) in (100 // cfg.loop.slow_every, 100 // cfg.loop.slow_every + 1)
    assert set(np.diff(slow)) == {cfg.loop.slow_every}
    assert in_one_call == slow  # fresh inputs: each slow tick one compiled call
    q_max = model.q_max.copy()
    q_max[0] = k.meas.joints.q[0] + 0.01  # joint 0 now within the margin of its upper limit
    k.model = dataclasses.replace(model, q_max=q_max)
    rig.run(cfg.loop.slow_every)
    assert k.hold_kind == "joint" and "arm not clear" in k.hold_reason


@pytest.mark.parametrize("share, joint_hold", [(0.75, False), (0.25, True)])
def test_the_slow_arm_check_takes_half_the_margin_and_its_tick_is_the_joint_hold_s(
        cfg, model, share, joint_hold):
    """The slow tick's arm check (a one-call tick) trips at half ``joint_position_margin``
    from a limit, not beyond: a joint at 0.75 of the margin is clear, at 0.25 it is not, and the
    tick that trips is the joint hold's already (no tool error), with a ``joint_hold`` event."""
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    rig.run(cfg.loop.slow_every)
    margin = k.settings.joint_position_margin
    q_max = model.q_max.copy()
    q_max[1] = k.meas.joints.q[1] + share * margin
    k.model = dataclasses.replace(model, q_max=q_max)
    k.events.clear()
    if not joint_hold:
        rig.run(2 * cfg.loop.slow_every)
        assert not k.joints and k.hold_kind == "tool"
        return
    rig.run(until=lambda k: k.joints, limit=cfg.loop.slow_every)
    assert math.isnan(k.ee_error)  # the tripping tick ran the joint law already
    (event,) = [e for e in k.events if e[1] == "joint_hold"]
    assert "arm not clear: joints [1]" in event[2]["reason"]


@pytest.mark.parametrize("scale, joint_hold", [(1 / 0.75, False), (1 / 0.25, True)])
def test_the_slow_arm_check_takes_half_the_least_singular_value(cfg, model, scale, joint_hold):
    """The arm check's singularity bound is half ``loop.joint_hold.min_sigma``: with min_sigma
    4/3 of the arm's smallest singular value it is clear, with 4 times it the joint hold."""
    from uvmsd.model import _core

    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    rig.run(cfg.loop.slow_every)
    sigma = _core.sigma_min(k.step.data.J_e[:, 6:])
    k.loop = dataclasses.replace(k.loop, joint_hold=dataclasses.replace(
        k.loop.joint_hold, min_sigma=scale * sigma))
    rig.run(2 * cfg.loop.slow_every)
    assert k.joints is joint_hold
    if joint_hold:
        assert "near a singularity" in k.hold_reason


def test_a_gate_switch_on_a_later_slow_tick_is_an_event(cfg, model, monkeypatch):
    """A slow tick in one compiled call reports Eq. 57's gate switching as the ticks in pieces
    do (the capture's): the event comes from the tick where the law says it switched."""
    from uvmsd.control.two_time_scale import TwoTimeScaleController

    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    rig.run(cfg.loop.slow_every)
    switched: list[int] = []
    monkeypatch.setattr(TwoTimeScaleController, "gate_changed", property(
        lambda law: rig.i == switched[0] if switched else False))
    monkeypatch.setattr(TwoTimeScaleController, "coupling", property(
        lambda law: types.SimpleNamespace(sigma_min=0.25)))
    rig.run(until=lambda _: rig.i % cfg.loop.slow_every == 0, limit=cfg.loop.slow_every)
    switched.append(rig.i)  # the next tick is a slow one
    k.events.clear()
    rig.run(1)
    (event,) = [e for e in k.events if e[1] == "u_slow_gate"]
    assert event[2]["margin_m_per_rad"] == 0.25


def test_fault_is_latched_until_a_hold_command_with_healthy_inputs(cfg, model):
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    rig.mutate = _stale_joint(0, 100)
    rig.run(1)
    assert k.mode is Mode.FAULT
    k.command({"kind": "mode", "mode": "hold"})  # refused: the joint is still stale
    rig.run(1)
    assert k.mode is Mode.FAULT
    rig.mutate = None
    rig.run(50)
    assert k.mode is Mode.FAULT  # latched
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(2)
    assert k.mode is Mode.HOLD and k.faults == 1
    assert np.linalg.norm(k.ref.p - k.step.data.p_e) < 5e-3  # re-captured where the tool is


def test_stale_vehicle_degrades_and_recovers(cfg, model):
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    rig.run(100)
    timeout = cfg.loop.watchdog.vehicle_timeout_s
    seen = []

    def stale(m, t):
        m.vehicle.position_stamp = t - 2 * timeout
        m.vehicle.eta[:3] += 0.5  # an old position: not to be used
        m.vehicle.eta[5] += 0.1  # the attitude is fresh: followed
        seen.append(m.vehicle.eta.copy())
        return m

    rig.mutate = stale
    rig.run(1)
    held = k.step.estimate.eta[:3].copy()
    rig.run(29)
    assert k.mode is Mode.HOLD and k.flags & Flag.DEGRADED
    assert np.all(k.step.law.u_slow == 0.0)  # u_slow off
    est = k.step.estimate
    assert np.all(est.nu[:3] == 0.0) and np.all(est.eta[:3] == held)  # position held
    assert np.linalg.norm(held - (seen[-1][:3] - 0.5)) < 0.01
    assert abs(est.eta[5] - seen[-1][5]) < 1e-3  # attitude from the measurement
    assert k.degraded_ticks == 30

    def stale_attitude(m, t):
        m.vehicle.attitude_stamp = t - 2 * timeout
        return m

    rig.mutate = stale_attitude
    rig.run(30)
    assert k.flags & Flag.DEGRADED and np.all(k.step.estimate.nu[3:] == 0.0)
    assert k.mode is Mode.HOLD and k.degraded_ticks == 60
    rig.mutate = None
    rig.run(80)  # the next messages arrive
    assert not k.flags & Flag.DEGRADED and k.mode is Mode.HOLD
    assert k.vehicle_resets == 0  # back about where it was held: no reset


def test_a_held_position_that_comes_back_far_off_is_a_vehicle_reset(cfg, model):
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    timeout = cfg.loop.watchdog.vehicle_timeout_s

    def stale(m, t):
        m.vehicle.position_stamp = t - 2 * timeout
        return m

    rig.mutate = stale
    rig.run(20)
    assert k.flags & Flag.DEGRADED and k.vehicle_resets == 0
    p = k.ref.p.copy()
    shift = np.array([0.3, 0.0, 0.0])  # m: the vehicle drifted while its position was stale

    def drifted(m, t):
        m.vehicle.eta[:3] += shift
        m.vehicle.position_stamp = t
        return m

    rig.mutate = drifted
    rig.run(1)
    assert k.vehicle_resets == 1 and not k.flags & Flag.DEGRADED
    assert np.linalg.norm(k.ref.p - (p + shift)) < 0.05  # held where the tool now is
    rig.run(100)
    assert k.mode is Mode.HOLD and k.ee_error < 0.02 and k.vehicle_resets == 1


def test_vehicle_estimate_reset_holds_the_tool_where_it_now_is(cfg, model):
    mission = load_mission("demo")
    plan = lambda t0, p0, R0: Passes(mission, t0, p0, R0, cfg.loop.motion)  # noqa: E731
    rig = Rig(cfg, model, plan=plan)
    rig.run(until=lambda k: k.mode is Mode.TRACK)
    k = rig.tick
    rig.run(700)  # moving
    p_before = k.ref.p.copy()
    jump = np.array([3.0, -2.0, 0.5])  # m: the autopilot's EKF restarted elsewhere

    def reset(m, t):
        m.vehicle.eta[:3] += jump
        m.vehicle.position_stamp = m.vehicle.attitude_stamp = t  # arrives as a new message
        m.vehicle.resets = 1
        return m

    rig.mutate = reset
    rig.run(1)
    assert k.mode is Mode.HOLD and k.modes.reason == "vehicle estimate reset"
    assert k.vehicle_resets == 1
    assert any(kind == "vehicle_reset" for _, kind, _ in k.events)
    # the reference moved with the frame: the arm is not thrown 3.6 m towards the old point
    assert np.linalg.norm(k.ref.p - (p_before + jump)) < 0.05
    rig.run(200)
    assert k.mode is Mode.HOLD and k.ee_error < 0.02 and k.vehicle_resets == 1
    assert np.all(np.abs(k.tau) <= model.tau_max)


# ---------------------------------------------------------------- stopping


@pytest.mark.parametrize("start", ["HOLD", "TRACK"])
def test_stop_holds_then_ramps_to_the_safe_action_within_half_a_second(cfg, model, start):
    rig = _started(cfg, model, start, 100)
    k = rig.tick
    k.request_stop("SIGTERM")
    rig.run(1)
    assert k.mode is Mode.STOPPING and k.mode_before_stop is Mode[start]
    p = k.ref.p.copy()
    taus = []
    while not k.finished:
        taus.append(rig.run(1).tau_m.copy())
        assert len(taus) <= 0.5 / rig.dt + 1
    assert np.allclose(k.ref.p, p)  # held, not tracking any more
    assert k.stop_s <= 0.5 + rig.dt
    assert k.flags & Flag.SAFE_ACTION
    qdot = k.meas.joints.qdot
    safe = np.clip(-k.K_safe * qdot, -model.tau_max, model.tau_max)
    assert np.allclose(taus[-1], safe)
    assert np.all(np.abs(np.array(taus)) <= model.tau_max + 1e-12)


@pytest.mark.parametrize("start", ["WAIT_INPUTS", "FAULT"])
def test_stop_without_control_is_immediate(cfg, model, start):
    rig = Rig(cfg, model)
    rig.run(1)
    if start == "FAULT":
        rig.to_hold()
        rig.mutate = _stale_joint(0, 100)
        rig.run(1)
    assert rig.tick.mode is Mode[start]
    rig.tick.command({"kind": "mode", "mode": "stop"})
    rig.run(1)
    assert rig.tick.mode is Mode.STOPPING and rig.tick.finished
    assert rig.tick.flags & Flag.SAFE_ACTION


def test_stop_after_duration_and_when_a_scenario_plan_ends(cfg, model):
    rig = Rig(cfg, model, stop_after=0.2)
    rig.run(until=lambda k: k.mode is Mode.STOPPING)
    assert rig.tick.stop_reason == "duration"
    assert abs(rig.t - T0 - 0.2) < 3 * rig.dt
    from uvmsd.daemon.mission import move_to
    from uvmsd.trajectory import at_rest

    plan = lambda t0, p0, R0: move_to(t0, at_rest(p0, R0), p0 + 0.01, R0, cfg.loop.motion)  # noqa: E731,E501
    rig = Rig(cfg, model, plan=plan, exit_when_done=True)
    rig.run(until=lambda k: k.finished)
    assert rig.tick.stop_reason == "trajectory done"


def test_fault_while_stopping_finishes_with_the_safe_action(cfg, model):
    rig = Rig(cfg, model).to_hold()
    rig.tick.request_stop("SIGINT")
    rig.run(2)
    rig.mutate = _stale_joint(1, 100)
    rig.run(1)
    assert rig.tick.mode is Mode.STOPPING and rig.tick.flags & Flag.SAFE_ACTION
    rig.run(1)
    assert rig.tick.finished


# ---------------------------------------------------------------- torque limits, always

_floats = st.one_of(
    st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 1e300, -1e300, math.nan, math.inf]),
)


@pytest.fixture(scope="module")
def fuzz_rig(cfg, model):
    return Rig(cfg, model).to_hold()


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    q=st.lists(_floats, min_size=6, max_size=6),
    qdot=st.lists(_floats, min_size=6, max_size=6),
    eta=st.lists(_floats, min_size=6, max_size=6),
    nu=st.lists(_floats, min_size=6, max_size=6),
    joint_age=st.sampled_from([0.0, 0.004, 1.0, math.nan]),
    vehicle_age=st.sampled_from([0.0, 0.5, 5.0, math.nan]),
    reset=st.booleans(),
)
def test_commanded_torque_never_exceeds_limits(fuzz_rig, model, q, qdot, eta, nu, joint_age,
                                               vehicle_age, reset):
    rig, tau_max = fuzz_rig, model.tau_max
    k = rig.tick
    if reset:
        k.command({"kind": "mode", "mode": "hold"})
    t = rig.t
    meas = Measurements(
        t, VehicleMeasurement(np.array(eta), np.array(nu), t - vehicle_age, t - vehicle_age),
        JointMeasurement(np.array(q), np.array(qdot), np.zeros(6), np.full(6, t - joint_age)),
    )
    for _ in range(2):
        cmd = k.tick(rig.i, rig.t, meas)
        rig.i += 1
        rig.t += rig.dt
        assert np.isfinite(cmd.tau_m).all()
        assert np.all(np.abs(cmd.tau_m) <= tau_max)
        assert cmd.tau_v is None or np.isfinite(cmd.tau_v).all()


@given(tau=st.lists(_floats, min_size=6, max_size=6), qdot=st.lists(_floats, min_size=6,
                                                                      max_size=6))
def test_clamp_and_safe_torque_are_finite_and_limited(tau, qdot):
    tau_max = np.array([5.0, 5.0, 3.0, 3.0, 1.0, 1.0])
    out = np.zeros(6)
    ok = clamp_torque(np.array(tau), tau_max, out)
    assert ok is bool(np.isfinite(tau).all())
    assert np.isfinite(out).all() and np.all(np.abs(out) <= tau_max)
    fresh = np.array([True, False] * 3)
    safe_torque("damping", np.array(qdot), fresh, 2.0, tau_max, out)
    assert np.isfinite(out).all() and np.all(np.abs(out) <= tau_max) and np.all(out[~fresh] == 0)


# ---------------------------------------------------------------- missions


def test_shipped_missions_parse_and_run_within_limits(cfg):
    assert {"demo", "inspect"} <= set(mission_names())
    motion = cfg.loop.motion
    from uvmsd.control.types import ToolReference

    for name in mission_names():
        m = load_mission(name)
        assert m.purpose and m.steps
        path = Passes(m, 10.0, np.zeros(3), np.eye(3), motion)
        ref, end = ToolReference(), min(path.end, 60.0)
        speeds = []
        for t in np.arange(10.0, end + 1.0, 0.01):
            path.sample(t, ref)
            speeds.append(np.linalg.norm(ref.v))
            assert np.isfinite(ref.p).all()
        assert max(speeds) <= motion.max_speed * 1.001
    once = Passes(load_mission("inspect"), 0.0, np.zeros(3), np.eye(3), motion)
    for t in np.arange(0.0, 30.0, 0.01):  # each step planned as it begins
        once.sample(t, ToolReference())
    assert math.isfinite(once.end) and once.end < 30.0
    assert np.allclose(once.sample(once.end + 1, ToolReference()).p, 0.0)  # back, holding


def test_mission_errors_name_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("purpose: x\nsteps:\n  - {kind: hold, duration: 0}\n  - {kind: jump}\n")
    with pytest.raises(ConfigError) as e:
        load_mission(str(bad))
    text = "\n".join(e.value.problems)
    assert "bad.yaml:3: steps[0].duration" in text and "bad.yaml:4: steps[1].kind" in text
    with pytest.raises(ConfigError):
        load_mission("no-such-mission")


def test_loop_config_checks_the_stop_time(tmp_path):
    from uvmsd.config import parse_config

    text = DEFAULT_CONFIG.read_text().replace(
        "  slow_rate_hz: 50.0", "  slow_rate_hz: 50.0\n  stop: {hold_s: 0.4, ramp_s: 0.3}", 1)
    with pytest.raises(ConfigError) as e:
        parse_config(text, "x.yaml")
    assert "loop.stop.ramp_s" in str(e.value) and "0.5" in str(e.value)


def test_the_u_slow_gate_switching_is_an_event(cfg, model):
    """Eq. 57's gate: on ODIN + Bravo (margin ~0.003 m/rad < u_slow_gate_on 0.05) u_slow stays
    off and no event is sent; with the gate open (thresholds 0) the first slow tick switches it
    on, once, with a ``u_slow_gate`` event carrying the margin."""
    def gate_events(control):
        rig = Rig(dataclasses.replace(cfg, control=control), model).to_hold()
        rig.run(100)
        return [e for e in rig.tick.events if e[1] == "u_slow_gate"]

    assert gate_events(cfg.control) == []
    (event,) = gate_events(dataclasses.replace(cfg.control, u_slow_gate_on=0.0,
                                               u_slow_gate_off=0.0))
    assert event[2]["active"] is True and 0.0 < event[2]["margin_m_per_rad"] < 0.05


# a slow tick, a fast one, DEGRADED; a fast one with the vehicle P-controlled (thrusters)
@pytest.mark.parametrize("phase, thrusters", [(0, False), (1, False), ("degraded", False),
                                              (1, True)])
def test_the_record_of_a_tick_carries_its_estimate_and_state(cfg, model, phase, thrusters):
    """``fill`` writes the tick's own vehicle estimate (eta, nu: the estimator's after a
    one-call tick, with the held parts after a DEGRADED one), joints, torques and poses."""
    from uvmsd.telemetry.encode import state_dtype

    if thrusters:
        cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, K_v=(50.0,) * 6))
    rig = Rig(cfg, model).to_hold()
    k = rig.tick
    k.command({"kind": "target", "p": (k.ref.p + 0.05).tolist(), "R": k.ref.R.tolist()})
    if phase == "degraded":  # the position stale: held, its velocity taken as zero
        rig.run(100)

        def stale_position(m, t):
            m.vehicle.position_stamp = t - 2 * cfg.loop.watchdog.vehicle_timeout_s
            return m

        rig.mutate = stale_position
        rig.run(5)
        assert k.flags & Flag.DEGRADED and np.all(k.step.estimator.nu[:3] != 0.0)
    else:
        rig.run(until=lambda k: k.mode is Mode.TRACK
                and rig.i % cfg.loop.slow_every == phase + 1)
    rec = np.zeros(1, state_dtype(model.n))[0]
    k.fill(rec, 1.0, 2.0)
    est, data = k.step.estimate, k.step.data
    np.testing.assert_array_equal(rec["eta"], est.eta)
    np.testing.assert_array_equal(rec["nu"], est.nu)
    assert np.any(rec["nu"] != 0.0) and not np.array_equal(rec["eta"], rec["nu"])
    for name, value in (("q", k.meas.joints.q), ("qdot", k.meas.joints.qdot), ("tau_m", k.tau),
                        ("p_e", data.p_e), ("R_e", data.R_e.reshape(9)), ("p_d", k.ref.p),
                        ("R_d", k.ref.R.reshape(9)), ("u_slow", k.step.law.u_slow)):
        np.testing.assert_array_equal(rec[name], value, err_msg=name)
    np.testing.assert_array_equal(rec["tau_v"], k.tau_v if thrusters else 0.0)
    assert not thrusters or np.abs(rec["tau_v"]).max() > 0.0
    assert np.abs(rec["qdot"]).max() > 0.0
    assert rec["t"] == k.t and rec["flags"] == int(k.flags) and rec["ee_error"] == k.ee_error
    assert rec["mode"] == int(Mode.TRACK) and rec["wake_us"] == 1.0 and rec["compute_us"] == 2.0
