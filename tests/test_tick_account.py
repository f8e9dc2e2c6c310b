"""The daemon's tick keeps an exact account of what it did: each fault, vehicle reset, refusal
and aborted move counted every time (not only the first), each event and mode change told at
the tick's own time with its reason, and the paths between the modes that only the counters
and events show: a plan that starts at once or homes first, homing given up after
``HOMING_TRIES``, a target taken in the joint hold, a stop during a joint move, the vehicle's
wrench ramped out with the arm's torque (issue 11: the tick's mutants)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests.test_motion import DT, T0, Rig, _kinds
from uvmsd.control.types import StateEstimate, ToolReference
from uvmsd.daemon import Flag, Mode
from uvmsd.daemon.mission import Passes, load_mission
from uvmsd.daemon.tick import HOMING_TRIES, _still
from uvmsd.trajectory import JointHold, JointMove, JointReference


def _told(k) -> None:
    """Every event and mode change at a tick's time (a float within the run) with its reason."""
    for t, kind, payload in k.events:
        assert isinstance(t, float) and T0 <= t <= k.t, (kind, t)
        if kind in ("mode", "fault", "plan_refused", "move_aborted", "joint_hold",
                    "command_refused"):
            assert isinstance(payload["reason"], str) and payload["reason"], (kind, payload)
    for t, _, _, reason in k.modes.history:
        assert isinstance(t, float) and isinstance(reason, str) and reason
    assert k.modes.refused == 0  # no transition the diagram does not have was tried
    assert k.homings == _kinds(k).count("joint_move")


def _payloads(k, kind):
    return [(t, f) for t, e, f in k.events if e == kind]


def _plan(cfg):
    mission = load_mission("demo")
    return lambda t0, p0, R0: Passes(mission, t0, p0, R0, cfg.loop.motion)


def _stale_joint(switch):
    def mutate(meas, t):
        if switch["on"]:
            meas.joints.stamp[1] = t - 1.0
        return meas
    return mutate


def _degraded(cfg):
    """The vehicle position stale: DEGRADED."""
    def stale_position(meas, t):
        meas.vehicle.position_stamp = t - 2 * cfg.loop.watchdog.vehicle_timeout_s
        return meas
    return stale_position


def _p_controlled(cfg):
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, K_v=(50.0,) * 6,
                                                                K_vd=(20.0,) * 6))


def test_still_is_strictly_below_each_threshold():
    """|qdot| < 0.05 rad/s, |v| < 0.02 m/s, |w| < 0.05 rad/s (``_still``), each bound exclusive."""
    def est(qdot=0.0, v=0.0, w=0.0):
        nu = np.array([v, 0.0, 0.0, 0.0, 0.0, w])
        return StateEstimate(np.zeros(6), nu, np.zeros(6), np.array([0.0, qdot, 0, 0, 0, 0]))

    assert _still(est())
    for name, limit in (("qdot", 0.05), ("v", 0.02), ("w", 0.05)):
        assert _still(est(**{name: 0.99 * limit})), name
        assert _still(est(**{name: -0.99 * limit})), name
        assert not _still(est(**{name: limit})), name
        assert not _still(est(**{name: -1.5 * limit})), name


def test_every_fault_is_counted_and_told_at_its_tick(cfg, model):
    switch = {"on": False}
    rig = Rig(cfg, model, mutate=_stale_joint(switch)).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    times = []
    for n in (1, 2):
        switch["on"] = True
        rig.run(until=lambda k: k.mode is Mode.FAULT)
        times.append(k.t)
        assert k.faults == n and k.modes.since == k.t
        switch["on"] = False
        rig.run(3)
        k.command({"kind": "mode", "mode": "hold"})
        rig.run(until=lambda k: k.mode is Mode.HOLD)
    faults = _payloads(k, "fault")
    assert [t for t, _ in faults] == times
    assert all("joint state stale" in f["reason"] for _, f in faults)
    to_fault = [(t, f["reason"]) for t, f in _payloads(k, "mode") if f["to"] == "FAULT"]
    assert to_fault == [(t, f["reason"]) for t, f in faults]
    _told(k)


def _vehicle_resets():
    """A ``Rig`` mutation reporting ``resets["n"]`` as the driver's count of vehicle resets."""
    resets = {"n": 0}

    def mutate(meas, t):
        meas.vehicle.resets = resets["n"]
        return meas

    return resets, mutate


def test_every_vehicle_reset_is_counted_and_a_move_is_held_each_time(cfg, model):
    resets, mutate = _vehicle_resets()
    rig = Rig(cfg, model, mutate=mutate).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    for n in (1, 2):
        k.command({"kind": "target", "p": (k.ref.p + 0.03).tolist(), "R": k.ref.R.tolist()})
        rig.run(50)
        assert k.mode is Mode.TRACK
        resets["n"] = n
        rig.run(1)
        assert k.vehicle_resets == n and k.mode is Mode.HOLD and k.modes.since == k.t
        assert _payloads(k, "vehicle_reset")[-1] == (k.t, {"resets": n})
        rig.run(20)
    held = [f["reason"] for _, f in _payloads(k, "mode") if f["from"] == "TRACK"]
    assert held == ["vehicle estimate reset"] * 2
    _told(k)


def test_every_refused_command_is_counted_with_the_mode_it_met(cfg, model):
    switch = {"on": False}
    rig = Rig(cfg, model, mutate=_stale_joint(switch)).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "mode", "mode": "track"})  # no plan
    rig.run(1)
    k.command({"kind": "mode", "mode": "posture", "name": "nowhere"})
    rig.run(1)
    switch["on"] = True
    rig.run(until=lambda k: k.mode is Mode.FAULT)
    k.command({"kind": "mode", "mode": "home"})
    rig.run(1)
    assert k.refused_commands == 3
    assert [f["mode"] for _, f in _payloads(k, "command_refused")] == ["HOLD", "HOLD", "FAULT"]
    _told(k)


def _at_rest_until_track(rig, qdot: float):
    """The measured joint velocities zero (joint 2 at ``qdot``) until TRACK: the arm at its
    start posture at rest, or moving, as the plan starts (the sim's arm sags at start)."""
    def mutate(meas, t):
        if rig.tick.mode is not Mode.TRACK:
            meas.joints.qdot[:] = 0.0
            meas.joints.qdot[2] = qdot
        return meas
    return mutate


def test_a_plan_at_its_start_posture_starts_at_once(cfg, model):
    rig = Rig(cfg, model, plan=_plan(cfg), start_posture="home")
    rig.mutate = _at_rest_until_track(rig, 0.0)
    k = rig.tick
    rig.run(until=lambda k: k.mode is Mode.TRACK)
    assert k.motion == "tool_move" and k.homings == 0 and "joint_move" not in _kinds(k)
    eta0 = k.step.estimate.eta[:3].copy()
    rig.run(until=lambda k: k.path.passes == 2)  # the second pass, where the vehicle drifted
    np.testing.assert_allclose(k.path.shift, k.step.vehicle()[0][:3] - eta0, atol=1e-3)
    assert k.faults == 0 and 0.0 < np.abs(k.path.shift).max() < 0.2
    _told(k)


def test_a_plan_whose_arm_is_at_the_posture_but_moving_homes_first(cfg, model):
    """A joint at 0.06 rad/s (``MOVING`` is 0.05) as the plan starts: the arm is falling."""
    rig = Rig(cfg, model, plan=_plan(cfg), start_posture="home")
    rig.mutate = _at_rest_until_track(rig, 0.06)
    rig.run(until=lambda k: k.mode is Mode.TRACK)
    assert rig.tick.motion == "joint_move" and rig.tick.homings == 1
    _told(rig.tick)


def test_a_plan_whose_start_posture_is_unknown_is_refused_where_the_arm_is(cfg, model):
    rig = Rig(cfg, model, plan=_plan(cfg), start_posture="nowhere")
    k = rig.tick
    rig.run(until=lambda k: k.refused_plans)
    rig.run(1)
    assert k.mode is Mode.HOLD and k.refused_plans == 1
    (t, f), = _payloads(k, "plan_refused")
    assert t == k.modes.history[-1][0] and "unknown posture 'nowhere'" in f["reason"]
    np.testing.assert_allclose(f["q"], k.step.estimate.q, atol=0.01)
    _told(k)


def _homing_always_aborted(cfg, model, **kw):
    """A plan whose homing move is aborted every time: ``abort_joint_error`` 0.1 mrad, so the
    first ticks of each move exceed it."""
    motion = dataclasses.replace(cfg.loop.motion, abort_joint_error=1e-4)
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, motion=motion))
    q0 = np.array(cfg.postures["home"]) + 0.3
    return Rig(cfg, model, q0=q0, plan=_plan(cfg), start_posture="home", **kw)


def test_homing_is_tried_three_times_then_given_up_and_a_track_command_tries_three_more(
        cfg, model):
    rig = _homing_always_aborted(cfg, model)
    k = rig.tick
    rig.run(until=lambda k: k.refused_plans == 1, limit=20000)
    assert k.aborted_moves == HOMING_TRIES == 3 and _kinds(k).count("joint_move") == 3
    assert k.mode is Mode.HOLD and k.hold_kind == "joint" and not k.failed
    assert k.hold_reason.startswith("move aborted: joint error")
    (t, f), = _payloads(k, "plan_refused")
    assert t == k.t and f"aborted {HOMING_TRIES} times: joint error" in f["reason"]
    np.testing.assert_array_equal(f["q"], k.step.estimate.q)
    rig.run(100)
    k.command({"kind": "mode", "mode": "track"})
    rig.run(until=lambda k: k.refused_plans == 2, limit=20000)
    assert k.aborted_moves == 6 and _kinds(k).count("joint_move") == 6
    _told(k)


def test_a_scenario_run_whose_homing_keeps_failing_ends_failed_after_the_last_try(cfg, model):
    rig = _homing_always_aborted(cfg, model, exit_when_done=True)
    k = rig.tick
    rig.run(until=lambda k: k.aborted_moves == 1, limit=20000)
    assert not k.failed and k.mode is not Mode.STOPPING  # tried again
    rig.run(until=lambda k: k.aborted_moves == HOMING_TRIES, limit=20000)
    assert k.failed is True
    rig.run(1)
    assert k.mode is Mode.STOPPING and k.stop_reason.startswith("move aborted: joint error")
    _told(k)


def test_a_stop_while_a_homing_retry_waits_never_moves_the_arm_again(cfg, model):
    rig = _homing_always_aborted(cfg, model)
    k = rig.tick
    rig.run(until=lambda k: k.aborted_moves == 1, limit=20000)
    k.request_stop("SIGTERM")
    rig.run(until=lambda k: k.finished, limit=20000)
    assert _kinds(k).count("joint_move") == 1 and k.motion == "joint_hold"
    _told(k)


def test_a_stop_during_a_joint_move_holds_the_joints_where_the_reference_is(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "mode", "mode": "stow"})
    rig.run(400)
    move = k.joint_path
    assert isinstance(move, JointMove)
    q_ref = move.sample(rig.t, JointReference.zeros(model.n)).q.copy()  # at the stop's tick
    k.request_stop("SIGTERM")
    rig.run(1)
    assert isinstance(k.joint_path, JointHold)
    np.testing.assert_array_equal(k.joint_path.q, q_ref)
    assert _payloads(k, "mode")[-1][1] == {"from": "TRACK", "to": "STOPPING", "reason": "SIGTERM"}
    rig.run(int(cfg.loop.stop.hold_s / DT) - 2)
    # the arm was moving: the joint hold stops it within 0.039 rad of the reference (measured)
    assert k.mode is Mode.STOPPING and np.abs(k.step.estimate.q - q_ref).max() < 0.1
    _told(k)


def test_the_stop_ramp_takes_the_vehicle_wrench_out_with_the_arm_torque(cfg, model):
    """P-controlled vehicle: during the hold the thrusters get the controller's wrench, then
    ``(1 - s)`` of it over the ramp, then zero; no tick of it DEGRADED (the vehicle is fresh)."""
    rig = Rig(_p_controlled(cfg), model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "target", "p": (k.ref.p + 0.05).tolist(), "R": k.ref.R.tolist()})
    rig.run(150)
    law, seen = k.step.law, {}
    update_fast, output = law.update_fast, law.output

    def seen_tau_v(out):
        seen["tau_v"] = out.tau_v.copy()
        return out

    law.update_fast = lambda t, est, ref, data: seen_tau_v(update_fast(t, est, ref, data))
    law.output = lambda: seen_tau_v(output())
    k.request_stop("SIGTERM")
    stop, ramped = cfg.loop.stop, []
    while True:
        seen.clear()
        cmd = rig.run(1).tick.cmd
        assert k.mode is Mode.STOPPING and not k.flags & Flag.DEGRADED
        if k.finished:
            np.testing.assert_array_equal(cmd.tau_v, 0.0)
            break
        s = min(max((k.t - k.modes.since - stop.hold_s) / stop.ramp_s, 0.0), 1.0)
        np.testing.assert_allclose(cmd.tau_v, (1.0 - s) * seen["tau_v"], rtol=0, atol=1e-12)
        if 0.0 < s < 1.0:
            ramped.append(float(np.abs(seen["tau_v"]).max()))
    # every tick of the ramp checked, on a wrench that is there (0.62 N m peak measured)
    assert len(ramped) >= 0.9 * stop.ramp_s / DT and max(ramped) > 0.2


def _fault_reset(rig, sag_ticks: int = 0) -> None:
    """A joint stale (FAULT), ``sag_ticks`` of the safe action, then the operator's reset."""
    switch = {"on": True}
    rig.mutate = _stale_joint(switch)
    k = rig.tick
    rig.run(until=lambda k: k.mode is Mode.FAULT)
    rig.run(sag_ticks)
    switch["on"] = False
    rig.run(3)
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(1)
    assert k.hold_kind == "joint" and k.hold_reason == "fault reset"


def test_a_target_in_the_joint_hold_starts_from_the_measured_tool_motion(cfg, model):
    """The arm clear in the joint hold of a fault reset: a target is taken from the tool's
    measured pose and twist (``J_e mu``) over its commanded duration."""
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    _fault_reset(rig)
    rig.run(200)
    data = k.step.data
    p0, twist = data.p_e.copy(), data.J_e @ k.step.mu
    k.command({"kind": "target", "p": (p0 + [0.0, 0.0, 0.03]).tolist(),
               "R": data.R_e.tolist(), "duration": 4.0})
    t_cmd = rig.t
    rig.run(1)
    assert k.mode is Mode.TRACK and k.motion == "tool_move" and not k.joints
    start = k.path.sample(t_cmd, ToolReference())
    np.testing.assert_allclose(start.p, p0, atol=1e-12)
    np.testing.assert_allclose(np.r_[start.v, start.w], twist, atol=1e-12)
    assert abs(twist).max() > 1e-6  # the arm still settles: a twist to take over
    assert k.path.end == pytest.approx(t_cmd + 4.0, abs=DT)
    assert _payloads(k, "mode")[-1][1]["reason"] == "target command"
    _told(k)


def test_a_target_is_refused_while_the_joint_hold_keeps_an_arm_at_its_limits(cfg, model):
    """The wrist inside its limit margin: the joint hold; a target whose posture is clear (the
    reach check passes) is refused by the tick while the arm is where it is."""
    import pinocchio as pin

    from uvmsd.model.dynamics import configuration

    q0 = np.array(cfg.postures["home"])
    q0[4] = model.q_max[4] - 0.5 * cfg.control.joint_position_margin
    rig = Rig(cfg, model, q0=q0).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    assert k.hold_kind == "joint" and k.hold_reason.startswith("joints [4] within 0.2 rad")
    data = pin.Data(model.rigid)  # the tool at home, the vehicle where it is
    pin.framesForwardKinematics(model.rigid, data,
                                configuration(k.step.estimate.eta, cfg.postures["home"]))
    home = data.oMf[model.tool_frame]
    raw = {"kind": "target", "p": home.translation.tolist(), "R": home.rotation.tolist(),
           "id": 5}
    k.command(raw)
    rig.run(1)
    assert k.hold_kind == "joint" and k.refused_commands == 1
    refused = _refusals(k)[-1]
    assert "target: joint hold kept" in refused["reason"]
    assert refused["id"] == 5 and refused["command"] == raw
    _told(k)


def test_a_new_target_takes_the_turning_move_over_in_every_derivative(cfg, model):
    """Mid-way through a move that turns the tool, a new target: its reference at that tick is
    the old one in pose, velocities and accelerations, angular acceleration included."""
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    c, s = np.cos(0.4), np.sin(0.4)
    turned = k.ref.R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    k.command({"kind": "target", "p": (k.ref.p + 0.05).tolist(), "R": turned.tolist()})
    rig.run(300)
    old = k.path.sample(rig.t, ToolReference())
    old = [x.copy() for x in (old.p, old.R, old.v, old.w, old.a, old.alpha)]
    assert np.abs(old[5]).max() > 1e-4  # rad/s^2: mid-turn
    k.command({"kind": "target", "p": (k.ref.p - 0.05).tolist(), "R": k.ref.R.tolist()})
    t_cmd = rig.t
    rig.run(1)
    new = k.path.sample(t_cmd, ToolReference())
    for a, b in zip(old, (new.p, new.R, new.v, new.w, new.a, new.alpha), strict=True):
        np.testing.assert_allclose(b, a, atol=1e-9)
    _told(k)


def _refusals(k):
    return [f for _, f in _payloads(k, "command_refused")]


def test_each_command_in_each_mode_does_what_it_says_and_tells_it(cfg, model):
    """The shore commands through HOLD, TRACK (tool and joint moves), the joint hold and
    FAULT: the transitions, the holds they leave and the events (with the raw command of a
    refused one), and a fault reset that does not start the plan again."""
    switch = {"on": False}
    rig = Rig(cfg, model, plan=_plan(cfg), mutate=_stale_joint(switch))
    k = rig.tick
    rig.run(until=lambda k: k.mode is Mode.TRACK)  # the plan, from where the arm is
    rig.run(50)
    assert k.drift == pytest.approx(  # m: the vehicle's drift from where the hold began
        float(np.linalg.norm(k.step.vehicle()[0][:3] - k.eta_start[:3])), rel=1e-9)
    assert 0.0 < k.drift < 0.02 and np.linalg.norm(k.eta_start[:3]) > 0.001  # 6 and 3.6 mm
    bad = {"kind": "mode", "mode": "fly", "id": 7}
    k.command(bad)
    assert _refusals(k)[-1]["command"] == bad and _payloads(k, "command_refused")[-1][0] == k.t
    assert "'fly'" in _refusals(k)[-1]["reason"]
    k.command({"kind": "mode", "mode": "track"})
    rig.run(1)
    assert _refusals(k)[-1]["reason"] == "no track in TRACK"
    k.command({"kind": "mode", "mode": "hold"})  # a tool move: held where its reference is
    ref = k.path.sample(rig.t, ToolReference()).p.copy()
    rig.run(1)
    assert k.mode is Mode.HOLD and k.hold_kind == "tool"
    np.testing.assert_array_equal(k.path.p0, ref)
    assert _payloads(k, "mode")[-1][1]["reason"] == "hold command"
    k.command({"kind": "mode", "mode": "hold"})  # HOLD already: nothing to do
    rig.run(1)
    assert k.mode is Mode.HOLD and k.refused_commands == 2
    k.command({"kind": "mode", "mode": "stow"})
    q_from = k.step.estimate.q.tolist()
    rig.run(1)
    move = _payloads(k, "joint_move")[-1][1]
    assert k.motion == "joint_move" and move == {
        "posture": "stow", "then": "hold", "duration_s": round(k.joint_path.duration, 3),
        "from": q_from}
    assert move["duration_s"] != round(k.joint_path.duration, 4)
    rig.run(300)
    q_ref = k.joint_path.sample(rig.t, JointReference.zeros(model.n)).q.copy()
    k.command({"kind": "mode", "mode": "hold"})  # a joint move: held where its reference is
    rig.run(1)
    assert k.hold_kind == "joint" and k.hold_reason == "hold command"
    np.testing.assert_array_equal(k.joint_path.q, q_ref)
    rig.run(200)
    p_e = k.step.data.p_e.copy()
    k.command({"kind": "mode", "mode": "hold"})  # the joint hold, the arm clear: tool hold
    rig.run(1)
    assert k.hold_kind == "tool" and _payloads(k, "tool_hold")[-1][1] == {
        "reason": "hold command, arm clear"} and k.hold_reason == ""
    np.testing.assert_array_equal(k.path.p0, p_e)
    switch["on"] = True
    rig.run(until=lambda k: k.mode is Mode.FAULT)
    k.command({"kind": "mode", "mode": "hold"})  # the joint still stale
    rig.run(1)
    assert k.mode is Mode.FAULT
    assert _refusals(k)[-1]["reason"] == "inputs not healthy: the fault stays latched"
    switch["on"] = False
    rig.run(3)
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(1)
    assert k.mode is Mode.HOLD and k.hold_reason == "fault reset"
    assert _payloads(k, "mode")[-1][1]["reason"] == "fault reset (hold command)"
    rig.run(500)
    assert k.mode is Mode.HOLD and k.motion == "joint_hold"  # the plan is not started again
    k.command({"kind": "mode", "mode": "track"})
    rig.run(1)
    assert k.mode is Mode.TRACK and k.refused_commands == 3
    _told(k)


def test_track_without_a_plan_is_refused_as_such(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "mode", "mode": "track"})
    rig.run(1)
    assert _refusals(k)[-1]["reason"] == "track: no plan"
    _told(k)


def test_a_plan_from_an_arm_at_its_limits_is_refused_into_the_joint_hold(cfg, model):
    """No start posture: the plan starts from the tool pose, refused while the arm is not
    clear (the joint hold keeps it)."""
    q0 = np.array(cfg.postures["home"])
    q0[4] = model.q_max[4] - 0.5 * cfg.control.joint_position_margin
    rig = Rig(cfg, model, q0=q0, plan=_plan(cfg))
    k = rig.tick
    rig.run(until=lambda k: k.refused_plans)
    rig.run(1)
    (t, f), = _payloads(k, "plan_refused")
    assert "(control.joint_position_margin)" in f["reason"] and k.hold_kind == "joint"
    assert t == k.modes.history[-1][0] and f["reason"].startswith(k.hold_reason)
    np.testing.assert_allclose(f["q"], k.step.estimate.q, atol=0.01)
    _told(k)


def test_a_plan_that_began_restores_the_homing_tries(cfg, model):
    """One homing move aborted, the plan began on the retry; later, from the stow posture, a
    ``track`` homes again and every move of it is aborted: it still gets all three tries."""
    def mutate(meas, t):
        if rig.tick.motion == "joint_move" and rig.tick.aborted_moves == 0:
            meas.joints.q[1] += 0.4  # the first homing move only
        return meas

    q0 = np.array(cfg.postures["home"]) + 0.3
    rig = Rig(cfg, model, q0=q0, plan=_plan(cfg), start_posture="home", mutate=mutate)
    k = rig.tick
    rig.run(until=lambda k: k.motion == "tool_move", limit=20000)
    assert k.aborted_moves == 1
    assert "beyond loop.motion.abort_joint_error" in _payloads(k, "move_aborted")[0][1]["reason"]
    assert "(joint 1: " in _payloads(k, "move_aborted")[0][1]["reason"]  # the one 0.4 rad off
    k.command({"kind": "mode", "mode": "stow"})
    rig.run(until=lambda k: k.mode is Mode.HOLD, limit=20000)  # at stow
    motion = dataclasses.replace(cfg.loop.motion, abort_joint_error=1e-4)
    k.loop = dataclasses.replace(cfg.loop, motion=motion)  # every joint move aborted now
    k.command({"kind": "mode", "mode": "track"})
    rig.run(1)
    assert k.motion == "joint_move" and k.refused_commands == 0  # homing: the track taken
    rig.run(until=lambda k: k.refused_plans, limit=20000)
    assert k.aborted_moves == 1 + HOMING_TRIES
    _told(k)


def test_a_fault_while_stopping_ends_the_stop_at_once_with_its_reason(cfg, model):
    switch = {"on": False}
    rig = Rig(cfg, model, mutate=_stale_joint(switch)).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.request_stop("SIGTERM")
    rig.run(10)
    assert k.mode is Mode.STOPPING and not k.finished
    switch["on"] = True
    rig.run(until=lambda k: k.finished)
    assert k.mode is Mode.STOPPING and k.faults == 0 and k.stop_s < cfg.loop.stop.hold_s
    assert k.fault_reason.startswith("joint state stale")
    assert k.flags & Flag.SAFE_ACTION
    _told(k)


@pytest.mark.parametrize("raw, reason", [({}, "stop command"), ({"reason": "shore"}, "shore")])
def test_a_stop_command_stops_with_its_reason(cfg, model, raw, reason):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "mode", "mode": "stop", **raw})
    rig.run(1)
    assert k.mode is Mode.STOPPING and k.stop_reason == reason
    _told(k)


def test_a_fault_reset_before_the_first_hold_never_starts_the_plan_later(cfg, model):
    """No joint state at start: FAULT after ``inputs_timeout_s``; the operator's reset, the
    tool hold, then a vehicle reset re-anchors the hold: the plan waits for ``track``."""
    switch = {"on": True}
    rig = Rig(cfg, model, plan=_plan(cfg), mutate=_stale_joint(switch))
    k = rig.tick
    rig.run(until=lambda k: k.mode is Mode.FAULT, limit=20000)
    assert k.fault_reason.startswith("no inputs")
    switch["on"] = False
    rig.run(3)
    _reset_then_tool_hold(rig)
    resets, rig.mutate = _vehicle_resets()
    rig.run(5)
    resets["n"] = 1
    rig.run(200)
    assert k.vehicle_resets == 1 and k.mode is Mode.HOLD and k.motion == "tool_hold"
    _told(k)


def _reset_then_tool_hold(rig) -> None:
    """The operator's reset (the joint hold where the arm sagged), then ``home``: the tool hold."""
    k = rig.tick
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(300)
    assert k.hold_kind == "joint" and k.hold_reason == "fault reset"
    k.command({"kind": "mode", "mode": "home"})
    rig.run(1)
    rig.run(until=lambda k: k.mode is Mode.HOLD, limit=20000)
    assert k.hold_kind == "tool"


def test_targets_refused_before_the_tick_tell_why_and_when(cfg, model):
    rig = Rig(cfg, model)
    k = rig.tick
    raw = {"kind": "target", "p": [0.0, 0.0, 0.0], "R": np.eye(3).tolist(), "id": 1}
    k.command(raw)  # before the first tick: no estimate, no time yet
    (t, f), = _payloads(k, "command_refused")
    assert np.isnan(t) and f == {"id": 1, "reason": "no state estimate yet", "command": raw,
                                 "mode": "STARTUP"}
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    k.events.clear()
    far = k.ref.p + np.array([0.6, 0.6, 0.6])
    k.command({"kind": "target", "p": far.tolist(), "R": k.ref.R.tolist(), "id": 2})
    (t, f), = _payloads(k, "command_refused")
    assert t == k.t and f["id"] == 2 and f["reason"].startswith("target not reachable")
    _told(k)


def test_posture_moves_are_refused_outside_the_margin_and_taken_at_its_edge(cfg, model):
    """A posture by less than ``joint_position_margin`` inside a limit (either end) or of the
    wrong length is refused with the joints; one exactly at the margin is taken."""
    margin = cfg.control.joint_position_margin
    home = np.array(cfg.postures["home"])
    high, low, edge = home.copy(), home.copy(), home.copy()
    high[4] = model.q_max[4] - 0.5 * margin
    low[1] = model.q_min[1] + 0.5 * margin
    edge[4] = model.q_max[4] - margin
    edge[1] = model.q_min[1] + margin
    postures = {"home": home, "high": high, "low": low, "edge": edge, "short": home[:5]}
    rig = Rig(cfg, model)
    rig.tick.postures = postures
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    for name, why in (("high", "outside the joint limits (joints [4])"),
                      ("low", "outside the joint limits (joints [1])"),
                      ("short", "has 5 joint angles, the arm 6 joints")):
        k.command({"kind": "mode", "mode": "posture", "name": name})
        rig.run(1)
        assert _refusals(k)[-1]["reason"] == f"posture {name!r} {why}"
    k.command({"kind": "mode", "mode": "posture", "name": "nowhere"})
    rig.run(1)
    assert _refusals(k)[-1]["reason"] == (
        "unknown posture 'nowhere' (postures: edge, high, home, low, short)")
    assert k.mode is Mode.HOLD and k.refused_commands == 4
    k.command({"kind": "mode", "mode": "posture", "name": "edge"})
    rig.run(1)
    assert k.motion == "joint_move" and k.hold_reason == ""
    _told(k)


def test_a_posture_command_with_no_postures_configured_says_so(cfg, model):
    rig = Rig(cfg, model)
    rig.tick.postures = {}
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    rig.tick.command({"kind": "mode", "mode": "home"})
    rig.run(1)
    assert _refusals(rig.tick)[-1]["reason"] == "unknown posture 'home' (postures: none configured)"


def _forced(rig, still: bool):
    """After a joint move ends, the arm and the vehicle measured still (or a joint at
    0.06 rad/s): what ``_still`` decides on."""
    def mutate(meas, t):
        k = rig.tick
        if k.joints and isinstance(k.joint_path, JointMove) and t >= k.joint_path.end:
            meas.joints.qdot[:] = 0.0 if still else 0.06
            if still:
                meas.vehicle.nu[:] = 0.0
        return meas
    return mutate


@pytest.mark.parametrize("still", [True, False])
def test_after_homing_the_plan_waits_for_a_still_arm_at_most_settle_s(cfg, model, still):
    q0 = np.array(cfg.postures["home"]) + 0.3
    rig = Rig(cfg, model, q0=q0, plan=_plan(cfg), start_posture="home")
    rig.mutate = _forced(rig, still)
    k = rig.tick
    rig.run(until=lambda k: k.motion == "joint_move")
    end = k.joint_path.end
    rig.run(until=lambda k: k.motion == "tool_move", limit=20000)
    t_plan = _payloads(k, "plan")[-1][0]
    wait = 0.0 if still else cfg.loop.motion.settle_s
    assert end + wait <= t_plan < end + wait + 2 * DT + 0.02  # the estimate's lag: a tick or so
    _told(k)


@pytest.mark.parametrize("still", [True, False])
def test_a_posture_move_then_hold_holds_at_once_even_with_a_plan(cfg, model, still):
    """``stow`` (then hold) does not wait for the arm to settle, nor start the plan."""
    rig = Rig(cfg, model, plan=_plan(cfg))
    rig.mutate = _forced(rig, still)
    k = rig.tick
    rig.run(until=lambda k: k.mode is Mode.TRACK)
    k.command({"kind": "mode", "mode": "stow"})
    rig.run(until=lambda k: k.motion == "joint_move")
    end = k.joint_path.end
    rig.run(until=lambda k: k.mode is Mode.HOLD, limit=20000)
    assert end <= k.t < end + DT and _payloads(k, "posture_reached")[-1][0] == k.t
    assert _payloads(k, "mode")[-1][1]["reason"] == "posture reached"
    rig.run(200)
    assert k.mode is Mode.HOLD and _kinds(k).count("plan") == 0
    _told(k)


def test_a_target_move_ends_in_hold_when_done(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "target", "p": (k.ref.p + 0.02).tolist(), "R": k.ref.R.tolist()})
    rig.run(until=lambda k: k.mode is Mode.TRACK)
    end = k.path.end
    rig.run(until=lambda k: k.mode is Mode.HOLD, limit=20000)
    assert end <= k.t < end + DT and _payloads(k, "mode")[-1][1]["reason"] == "trajectory done"
    _told(k)


def test_a_home_command_right_after_a_reset_brake_is_a_move_of_seconds(cfg, model):
    """The reset brakes a falling arm (up to 20 rad/s^2 per joint); ``home`` the next tick
    starts from the brake within the move's acceleration: a move of seconds."""
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    _fault_reset(rig, sag_ticks=300)  # the safe action: the arm sags
    ref = k.joint_path.sample(rig.t, JointReference.zeros(model.n))
    assert np.abs(ref.qddot).max() > 2 * cfg.loop.motion.joint_acceleration  # braking hard
    k.command({"kind": "mode", "mode": "home"})
    rig.run(1)
    assert k.motion == "joint_move" and k.joint_path.duration < 10.0
    _told(k)


@pytest.mark.parametrize("last", [0, 1])  # the last tick a slow one (in pieces), a fast one
def test_the_tick_estimate_carries_the_joint_age(cfg, model, last):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    def late(meas, t):
        meas.joints.stamp[:] = t - np.linspace(0.0, 0.0015, model.n)  # up to 1.5 ms old
        return meas

    rig.mutate = late
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == last + 1)
    assert k.step.estimate.joint_age == pytest.approx(0.0015, abs=1e-12)



def test_a_non_finite_joint_reference_faults_the_joint_hold_and_keeps_the_other_flags(cfg, model):
    """A corrupt joint reference under the joint law: FAULT "joint hold: non-finite torque" at
    that tick, the safe action, and the tick's other flags (here DEGRADED) kept."""
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "mode", "mode": "stow"})
    rig.run(100)
    k.command({"kind": "mode", "mode": "hold"})  # a joint move: the joint hold
    rig.run(1)
    assert k.hold_kind == "joint"
    k.joint_path = JointHold(np.full(model.n, np.nan))

    rig.mutate = _degraded(cfg)  # DEGRADED
    rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "joint hold: non-finite torque"
    assert k.flags & Flag.CONTROLLER_FAULT and k.flags & Flag.DEGRADED
    assert k.flags & Flag.SAFE_ACTION and np.isfinite(k.cmd.tau_m).all()
    assert _payloads(k, "fault")[-1] == (k.t, {"reason": "joint hold: non-finite torque"})
    _told(k)


def test_u_slow_is_held_between_slow_ticks_on_one_call_ticks(cfg, model):
    """Eq. 57's gate opened (thresholds lowered): ``u_slow`` (Eq. 58) changes at the slow
    ticks only (every ``slow_every``), held by the one-call fast ticks between them."""
    control = dataclasses.replace(cfg.control, u_slow_gate_on=0.001, u_slow_gate_off=0.0005)
    rig = Rig(dataclasses.replace(cfg, control=control), model)
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "target", "p": (k.ref.p + 0.05).tolist(), "R": k.ref.R.tolist()})
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == 0)
    changed, last = [], k.step.law.u_slow.copy()
    for _ in range(3 * cfg.loop.slow_every):
        rig.run(1)
        u = k.step.law.u_slow
        changed.append(not np.array_equal(u, last))
        last = u.copy()
    assert np.abs(last).max() > 0.01  # rad/s^2: on (0.23-0.77 measured)
    assert changed == [i % cfg.loop.slow_every == 0 for i in range(3 * cfg.loop.slow_every)]

    rig.mutate = _degraded(cfg)  # DEGRADED
    rig.run(cfg.loop.slow_every)
    assert k.flags & Flag.DEGRADED and not np.any(k.step.law.u_slow)


def test_the_joint_hold_saturating_counts_every_tick_and_keeps_the_other_flags(cfg, model):
    """A joint hold 3 rad from where the arm is (P-controlled vehicle, position stale): the
    joint law saturates; each tick counted once as saturated and torque-saturated, DEGRADED
    kept; the thrusters get a zero wrench; the tool pose stands in for its reference."""
    rig = Rig(_p_controlled(cfg), model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "mode", "mode": "stow"})
    rig.run(100)
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(1)
    assert k.hold_kind == "joint"
    k.joint_path = JointHold(k.step.estimate.q + 3.0)

    rig.mutate = _degraded(cfg)  # DEGRADED
    saturated, torque_saturated = k.saturated_ticks, k.torque_saturated_ticks
    for n in (1, 2, 3):
        rig.run(1)
        assert k.flags & Flag.SATURATED and k.flags & Flag.DEGRADED
        assert k.saturated_ticks == saturated + n
        assert k.torque_saturated_ticks == torque_saturated + n
        np.testing.assert_array_equal(k.cmd.tau_v, 0.0)
        assert k.joint_error == pytest.approx(
            float(np.abs(k.joint_path.q - k.step.estimate.q).max()), abs=1e-12)
        np.testing.assert_array_equal(k.ref.R, k.step.data.R_e)
        np.testing.assert_array_equal(k.ref.p, k.step.data.p_e)
        assert np.isnan(k.ee_error)
    _told(k)


def _doctored(k, change):
    """The controller's output passed through ``change(out)`` on one-call and in-pieces ticks
    alike (a controller that misbehaves)."""
    law = k.step.law
    update_fast, output = law.update_fast, law.output
    law.update_fast = lambda t, est, ref, data: change(update_fast(t, est, ref, data))
    law.output = lambda: change(output())


class _Stray:
    """A tool move gone wrong: ``path`` (a hold somewhere else), never ending."""

    end = math.inf

    def __init__(self, path):
        self.path = path

    def sample(self, t, out):
        return self.path.sample(t, out)


class _Broken:
    """A tool path whose ``field`` is NaN at every sample."""

    def __init__(self, path, field):
        self.path, self.field = path, field

    def sample(self, t, out):
        self.path.sample(t, out)
        getattr(out, self.field)[...] = np.nan
        return out


@pytest.mark.parametrize("phase", [0, 1])  # a slow tick (in pieces), a fast one (one call)
@pytest.mark.parametrize("field", ["p", "R", "v", "a", "w"])
def test_a_non_finite_reference_field_faults_and_keeps_the_other_flags(cfg, model, field, phase):
    """NaN in any field of the reference: FAULT (the daemon's check on p, R, v, a; the
    controller's on w), at that tick, the safe action, DEGRADED kept."""
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == phase)
    k.path = _Broken(k.path, field)
    rig.mutate = _degraded(cfg)
    safe_ticks = k.safe_ticks
    rig.run(1)
    assert k.safe_ticks == safe_ticks + 1
    why = "non-finite reference" if field != "w" else "controller: "
    assert k.mode is Mode.FAULT and k.fault_reason.startswith(why)
    flag = Flag.NON_FINITE if field != "w" else Flag.CONTROLLER_FAULT
    assert k.flags & flag and k.flags & Flag.DEGRADED and k.flags & Flag.SAFE_ACTION
    assert _payloads(k, "fault")[-1] == (k.t, {"reason": k.fault_reason})
    _told(k)


@pytest.mark.parametrize("phase", [0, 1])  # a slow tick (in pieces), a fast one (one call)
def test_a_non_finite_torque_the_controller_does_not_flag_still_faults(cfg, model, phase):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(until=lambda k: rig.i % cfg.loop.slow_every == phase)

    def nan_torque(out):
        out.tau_m = np.full(model.n, np.nan)
        return out

    _doctored(k, nan_torque)
    rig.mutate = _degraded(cfg)
    rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "non-finite torque"
    assert k.flags & Flag.NON_FINITE and k.flags & Flag.DEGRADED
    assert np.isfinite(k.cmd.tau_m).all() and _payloads(k, "fault")[-1][0] == k.t
    _told(k)


def test_a_non_finite_vehicle_wrench_is_sent_as_zero(cfg, model):
    rig = Rig(_p_controlled(cfg), model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick

    def nan_wrench(out):
        out.tau_v = np.full(6, np.nan)
        return out

    _doctored(k, nan_wrench)
    rig.run(3)
    assert k.mode is Mode.HOLD
    np.testing.assert_array_equal(k.cmd.tau_v, 0.0)


def test_tool_law_saturation_counts_every_tick_and_keeps_the_other_flags(cfg, model):
    """The tool held 0.3 m from where it is (HOLD: no abort): the torque saturates."""
    from uvmsd.trajectory import Hold

    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    k.path = Hold(k.step.data.p_e + np.array([0.3, 0.0, 0.0]), k.step.data.R_e.copy())
    rig.mutate = _degraded(cfg)
    saturated, torque_saturated = k.saturated_ticks, k.torque_saturated_ticks
    for n in (1, 2, 3):
        rig.run(1)
        assert k.flags & Flag.SATURATED and k.flags & Flag.DEGRADED
        assert k.saturated_ticks == saturated + n
        assert k.torque_saturated_ticks == torque_saturated + n
    _told(k)


@pytest.mark.parametrize("controller", ["fixed_base", "two_time_scale"])
def test_the_gate_event_is_told_when_the_gate_switches_and_only_then(cfg, model, controller):
    """Eq. 57's gate opened by lowered thresholds: one ``u_slow_gate`` event as it opens, with
    the margin; a law without the gate (``fixed_base``) tells none."""
    control = dataclasses.replace(cfg.control, controller=controller, u_slow_gate_on=0.001,
                                  u_slow_gate_off=0.0005)
    rig = Rig(dataclasses.replace(cfg, control=control), model)
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    rig.run(5 * cfg.loop.slow_every)
    gate = _payloads(rig.tick, "u_slow_gate")
    if controller == "fixed_base":
        assert gate == []
    else:
        (t, f), = gate
        assert f["active"] is True and f["margin_m_per_rad"] > 0.001
    _told(rig.tick)


def test_the_tool_error_metrics_are_of_every_tick_under_tool_control(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "target", "p": (k.ref.p + 0.05).tolist(), "R": k.ref.R.tolist()})
    sq, count, peak, errors = k.ee_sq_sum, k.ee_count, k.ee_max, []
    for _ in range(300):
        rig.run(1)
        errors.append(k.ee_error)
    e = np.array(errors)
    assert k.ee_count == count + 300 and k.ee_sq_sum == pytest.approx(sq + e @ e, rel=1e-12)
    assert k.ee_max == max(peak, e.max()) and k.ee_rms == pytest.approx(
        np.sqrt(k.ee_sq_sum / k.ee_count), rel=1e-12)


def test_a_tool_move_off_by_more_than_abort_error_says_by_how_much(cfg, model):
    from uvmsd.trajectory import Hold

    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "target", "p": (k.ref.p + 0.05).tolist(), "R": k.ref.R.tolist()})
    rig.run(20)
    assert k.mode is Mode.TRACK
    far = k.step.data.p_e + np.array([0.0, 0.0, 0.2])
    k.path = _Stray(Hold(far, k.step.data.R_e.copy()))
    rig.run(1)
    mm = 1e3 * k.ee_error
    assert 150 < mm < 250 and k.mode is Mode.HOLD and k.hold_kind == "joint"
    assert _payloads(k, "move_aborted")[-1][1]["reason"] == (
        f"move aborted: tool error {mm:.0f} mm beyond loop.motion.abort_error")
    _told(k)


def test_the_safe_command_before_the_first_tick_is_zero_torque(cfg, model):
    from uvmsd.daemon import DaemonTick

    k = DaemonTick(model, cfg.control, cfg.loop)
    cmd = k.safe_command()
    np.testing.assert_array_equal(cmd.tau_m, 0.0)
    assert cmd.tau_v is None and k.flags & Flag.SAFE_ACTION


def test_a_non_finite_joint_state_faults_at_that_tick(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick

    def nan_joint(meas, t):
        meas.joints.q[2] = np.nan
        return meas

    rig.mutate = nan_joint
    rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "non-finite joint state"
    assert _payloads(k, "fault")[-1] == (k.t, {"reason": "non-finite joint state"})
    _told(k)


@pytest.mark.parametrize("what", ["limit", "singularity"])
def test_the_tool_hold_keeps_going_within_half_the_margins_and_stops_beyond(cfg, model, what):
    """The slow tick's arm check uses half of ``joint_position_margin`` and of
    ``joint_hold.min_sigma`` (a hold taken with the full margins does not chatter at their
    edge): at 0.75 of either the tool hold goes on; at 0.25 the joint hold, with its event."""
    from uvmsd.model import _core

    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    assert k.hold_kind == "tool"

    def place(share):
        if what == "limit":
            q_max = model.q_max.copy()
            q_max[0] = k.step.estimate.q[0] + share * cfg.control.joint_position_margin
            k.model = dataclasses.replace(model, q_max=q_max)
        else:
            sigma = _core.sigma_min(k.step.data.J_e[:, 6:])
            jh = dataclasses.replace(cfg.loop.joint_hold, min_sigma=sigma / share)
            k.loop = dataclasses.replace(cfg.loop, joint_hold=jh)

    place(0.75)
    rig.run(2 * cfg.loop.slow_every)
    assert k.hold_kind == "tool"
    place(0.25)
    rig.run(cfg.loop.slow_every)
    assert k.hold_kind == "joint"
    (t, f), = _payloads(k, "joint_hold")
    assert f["reason"].startswith("arm not clear: ") and f["reason"] == k.hold_reason
    _told(k)


def test_a_rejected_vehicle_message_faults_once_and_a_reset_clears_it(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)

    def nan_message(meas, t):  # a new attitude with a NaN roll, the position stale
        meas.vehicle.eta[3] = np.nan
        meas.vehicle.attitude_stamp = t
        meas.vehicle.position_stamp = t - 2 * cfg.loop.watchdog.vehicle_timeout_s
        return meas

    rig.mutate = nan_message
    rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "non-finite vehicle measurement"
    assert k.flags & Flag.NON_FINITE and k.flags & Flag.DEGRADED
    assert _payloads(k, "fault")[-1][0] == k.t
    rig.mutate = None
    rig.run(20)
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(50)
    assert k.mode is Mode.HOLD and k.faults == 1
    _told(k)


def test_an_overflowing_estimate_while_degraded_keeps_both_flags(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)

    def absurd(meas, t):  # a new attitude turning at 1.5e308 rad/s, the position stale
        meas.vehicle.nu[5] = 1.5e308
        meas.vehicle.attitude_stamp = t
        meas.vehicle.position_stamp = t - 2 * cfg.loop.watchdog.vehicle_timeout_s
        return meas

    rig.mutate = absurd
    rig.run(1)
    assert k.mode is Mode.FAULT and k.fault_reason == "non-finite vehicle estimate"
    assert k.flags & Flag.NON_FINITE and k.flags & Flag.DEGRADED
