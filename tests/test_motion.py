"""Motion an operator can trust: ruckig moves within their limits and continuous when
re-targeted, the joint-space hold and its mode transitions, homing from fallen postures, move
aborts, target reachability, typed commands, and the torque clamp over the new paths."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.backend import SimBackend, SimOptions, passive_equilibrium
from tests.test_daemon import _copy
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.config.postures import postures
from uvmsd.control.linalg import so3_exp, so3_log
from uvmsd.control.types import ToolReference
from uvmsd.daemon import DaemonTick, Mode
from uvmsd.daemon.commands import ModeCommand, TargetCommand, parse_command, refusal
from uvmsd.daemon.mission import Passes, load_mission, move_to
from uvmsd.model import build_model
from uvmsd.trajectory import (
    JointBrake,
    JointHold,
    JointLimits,
    JointMove,
    JointReference,
    MotionError,
    ToolLimits,
    ToolMove,
    angular_rates,
    at_rest,
    rotation_limits,
)

DT = 0.002
T0 = 100.0


def _samples(path, t0, t1, dt=DT):
    """p, v, a, R, w, alpha sampled every ``dt`` from ``t0`` to ``t1``."""
    ref = ToolReference()
    out = {k: [] for k in ("p", "v", "a", "R", "w", "alpha")}
    for t in np.arange(t0, t1, dt):
        path.sample(t, ref)
        for k in out:
            out[k].append(np.array(getattr(ref, k)))
    return {k: np.array(v) for k, v in out.items()}


# ---------------------------------------------------------------- the generators


def test_tool_move_is_consistent_and_within_its_limits(cfg):
    L = ToolLimits.of(cfg.loop.motion)
    start = at_rest(np.array([0.3, 0.1, 0.5]), np.eye(3))
    R1 = so3_exp(np.array([0.0, 0.4, 0.2]))
    move = ToolMove(0.0, start, start.p + [0.12, -0.05, 0.08], R1, L)
    s = _samples(move, 0.0, move.duration + 0.1, 1e-3)
    # finite differences: v = dp/dt, a = dv/dt, w from R(t + h) R(t)^T
    assert np.allclose(np.diff(s["p"], axis=0) / 1e-3, 0.5 * (s["v"][1:] + s["v"][:-1]),
                       atol=1e-4)
    assert np.allclose(np.diff(s["v"], axis=0) / 1e-3, 0.5 * (s["a"][1:] + s["a"][:-1]),
                       atol=1e-3)
    w_fd = np.array([so3_log(b @ a.T) / 1e-3 for a, b in zip(s["R"][:-1], s["R"][1:],
                                                             strict=True)])
    assert np.allclose(w_fd, 0.5 * (s["w"][1:] + s["w"][:-1]), atol=1e-3)
    speed = np.linalg.norm(s["v"], axis=1)
    acc = np.linalg.norm(s["a"], axis=1)
    jerk = np.linalg.norm(np.diff(s["a"], axis=0), axis=1) / 1e-3
    assert speed.max() <= L.speed * 1.001 and acc.max() <= L.acceleration * 1.001
    assert jerk.max() <= L.jerk * 1.01
    assert np.linalg.norm(s["w"], axis=1).max() <= L.angular_speed * 1.001
    assert np.allclose(s["p"][-1], start.p + [0.12, -0.05, 0.08], atol=1e-9)
    assert np.allclose(s["R"][-1], R1, atol=1e-9)
    assert np.allclose(s["v"][-1], 0.0) and np.allclose(s["w"][-1], 0.0)


def _path(phi, v, a, j):
    """``t -> (phi(t), phi_dot(t))``, a cubic with the derivatives ``v``, ``a``, ``j`` at 0."""
    return lambda t: (phi + v * t + a * t * t / 2 + j * t**3 / 6, v + a * t + j * t * t / 2)


def _w(path, t):
    """``w = J_l(phi) phi_dot`` on ``path`` at ``t``."""
    phi, dphi = path(t)
    return np.array(angular_rates(phi, dphi, np.zeros(3))[0])


@pytest.mark.parametrize("theta", [0.0, 3e-3, 9.9e-3, 1.01e-2, 0.3, 1.0, 2.0, 3.0])
def test_the_angular_rates_are_the_derivatives_and_the_rotation_bounds_hold(theta):
    """``w = J_l(phi) phi_dot`` is the angular velocity of ``exp(phi(t))``; its derivative is
    ``J_l phi_ddot + (dJ_l/dt) phi_dot`` (both branches: series below |phi| = 0.01, closed form
    above); and the extra terms of ``alpha`` and ``d alpha/dt`` stay within the module doc's
    bounds, which :func:`rotation_limits` subtracts from the limits ruckig gets."""
    rng = np.random.default_rng(int(theta * 1e4))
    worst_a = worst_j = 0.0
    for _ in range(200):
        phi = rng.normal(size=3)
        phi *= theta / np.linalg.norm(phi)
        v, a, j = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-1, 0.5, (3, 1))
        f = _path(phi, v, a, j)
        h = 1e-4
        R = [so3_exp(f(t)[0]) for t in (-h, 0.0, h)]
        w_fd = so3_log(R[2] @ R[0].T) / (2 * h)
        w, alpha = (np.array(x) for x in angular_rates(phi, v, a))
        Jdot_v = np.array(angular_rates(phi, v, np.zeros(3))[1])
        assert np.allclose(w, w_fd, rtol=0, atol=1e-6 * (1 + np.linalg.norm(v)))
        alpha_fd = (_w(f, h) - _w(f, -h)) / (2 * h)
        assert np.allclose(alpha, alpha_fd, rtol=0, atol=1e-5 * (1 + np.linalg.norm(v))**2)
        # the extra terms (the path's own jerk removed) against their bounds
        g = _path(phi, v, a, np.zeros(3))
        extra_j = (_w(g, h) - 2 * _w(g, 0.0) + _w(g, -h)) / h**2
        nv, na = np.linalg.norm(v), np.linalg.norm(a)
        if nv > 1e-9:
            worst_a = max(worst_a, np.linalg.norm(Jdot_v) / (nv * nv * max(theta, 1e-12) / 6))
        worst_j = max(worst_j, np.linalg.norm(extra_j)
                      / (nv * na * (1 + theta) / 2 + nv**3 * theta / 6 + 1e-12))
        # |J_l| <= 1: the speed of phi bounds w's
        assert np.linalg.norm(w) <= np.linalg.norm(v) * (1.0 + 1e-12)
    # measured: up to 0.995 (the alpha bound is sharp at small angles) and 0.79
    assert worst_a <= 1.0 + 1e-6 and worst_j <= 1.0


def test_the_angular_rates_are_continuous_where_the_series_takes_over():
    """The series (|phi| < 0.01) and the closed form agree at the switch to rounding: a wrong
    coefficient in either shows as a step there."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        axis, dphi = rng.normal(size=3), rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ddphi = rng.normal(size=3)
        below = angular_rates(axis * (0.01 - 1e-9), dphi, ddphi)
        above = angular_rates(axis * (0.01 + 1e-9), dphi, ddphi)
        for x, y in zip(below, above, strict=True):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * (1 + np.linalg.norm(dphi))**2)


def _moving_start(rng):
    """A tool state moving and turning across the next move's rotation."""
    start = at_rest(rng.uniform(-0.1, 0.1, 3), so3_exp(rng.uniform(-0.3, 0.3, 3)))
    start.v[:], start.a[:] = rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.1, 0.1, 3)
    start.w[:], start.alpha[:] = rng.uniform(-0.4, 0.4, 3), rng.uniform(-0.8, 0.8, 3)
    return start


def test_a_move_from_a_turning_start_has_the_exact_angular_acceleration(cfg):
    """From a state turning across the new rotation (so ``phi`` and ``phi_dot`` are not
    parallel and ``dJ_l/dt`` matters), ``alpha`` is the derivative of ``w`` (central
    differences), and the move's angular limits were computed for at least the largest angle
    it turns through."""
    L = ToolLimits.of(cfg.loop.motion)
    rng = np.random.default_rng(12)
    worst, overshoots = 0.0, 0
    for i in range(8):
        start = _moving_start(rng)
        phi1 = rng.uniform(-0.5, 0.5, 3)
        if i % 2:  # a small turn from a fast one across it: the profile turns past the target
            phi1 *= 0.05 / np.linalg.norm(phi1)
            start.w[:] = 0.45 * np.cross(phi1, rng.normal(size=3)) / np.linalg.norm(
                np.cross(phi1, rng.normal(size=3)))
        move = ToolMove(0.0, start, start.p + rng.uniform(-0.1, 0.1, 3),
                        so3_exp(phi1) @ start.R, L)
        h = 1e-4
        s = _samples(move, 0.0, move.duration, h)
        alpha_fd = (s["w"][2:] - s["w"][:-2]) / (2 * h)
        worst = max(worst, float(np.abs(alpha_fd - s["alpha"][1:-1]).max()))
        turned = max(np.linalg.norm(so3_log(R @ start.R.T)) for R in s["R"])
        assert move.theta >= turned * (1 - 1e-9), (move.theta, turned)
        overshoots += turned > 1.5 * np.linalg.norm(phi1)
    # measured 1.1e-4 rad/s^2 (the differences across ruckig's jerk switches); without the
    # (dJ_l/dt) phi_dot term 3.2e-3
    assert worst < 4e-4, worst
    assert overshoots >= 3, overshoots  # measured 4 of 4 small turns


def test_rotation_limits_leave_room_for_the_coupling_and_keep_half(cfg):
    L = ToolLimits.of(cfg.loop.motion)
    # even at phi = 0 the angular jerk has the term (phi_dot x phi_ddot) / 2
    v, a, j = rotation_limits(L, 0.0)
    assert (v, a) == (L.angular_speed, L.angular_acceleration) and j < L.angular_jerk
    for theta in (0.0, 0.3, 1.0, 3.0):
        v, a, j = rotation_limits(L, theta)
        assert a + v * v * theta / 6 == pytest.approx(L.angular_acceleration)
        assert j + v * a * (1 + theta) / 2 + v**3 * theta / 6 == pytest.approx(L.angular_jerk)
    fast = dataclasses.replace(L, angular_speed=8.0)
    v, a, j = rotation_limits(fast, 2.0)
    assert v < 8.0 and a >= 0.5 * L.angular_acceleration and j >= 0.5 * L.angular_jerk


def test_a_move_lasts_at_least_its_minimum_duration(cfg):
    move = ToolMove(0.0, at_rest(np.zeros(3), np.eye(3)), [0.01, 0, 0], np.eye(3),
                    cfg.loop.motion, minimum_duration=3.0)
    assert move.duration == pytest.approx(3.0)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_retargeting_on_random_targets_is_continuous(seed):
    """A new target every 0.5 s, taken over from the present state: velocity continuous, the
    acceleration changing by at most the jerk limit x the period (per tick)."""
    cfg = load_config(DEFAULT_CONFIG)
    L = ToolLimits.of(cfg.loop.motion)
    rng = np.random.default_rng(seed)
    path = move_to(0.0, at_rest(np.zeros(3), np.eye(3)), rng.uniform(-0.2, 0.2, 3),
                   so3_exp(rng.uniform(-0.3, 0.3, 3)), L)
    ref, t, prev, R_prev = ToolReference(), 0.0, None, None
    for k in range(1, 21):
        while t < 0.5 * k - 1e-9:
            path.sample(t, ref)
            state = np.concatenate((ref.v, ref.a, ref.w, ref.alpha))
            if prev is not None:
                dv = np.linalg.norm(state[:3] - prev[:3])
                da = np.linalg.norm(state[3:6] - prev[3:6])
                dw = np.linalg.norm(state[6:9] - prev[6:9])
                dalpha = np.linalg.norm(state[9:] - prev[9:])
                # continuous: bounded by the acceleration (while a re-target brakes an axis
                # that got a smaller share of the limit, the norm may reach sqrt(2) x the limit)
                assert dv <= L.acceleration * DT * 1.42
                assert da <= L.jerk * DT * 1.01 + 1e-12
                assert dw <= L.angular_acceleration * DT * 1.42
                # the angular acceleration of R(t) itself, across re-targets too
                assert dalpha <= L.angular_jerk * DT * 1.01 + 1e-12
                w_mid = so3_log(ref.R @ R_prev.T) / DT
                assert np.allclose(w_mid, 0.5 * (state[6:9] + prev[6:9]), rtol=0, atol=2e-5)
            prev, R_prev = state, np.array(ref.R)
            t += DT
        start = path.sample(t, ToolReference())
        path = move_to(t, start, rng.uniform(-0.2, 0.2, 3), so3_exp(rng.uniform(-0.3, 0.3, 3)),
                       L)


def test_joint_move_within_per_joint_limits(model):
    n = model.n
    lim = JointLimits(np.full(n, 0.5), np.full(n, 1.0), np.full(n, 5.0))
    q0 = np.linspace(-2.5, 2.5, n)
    q1 = np.linspace(1.0, -1.0, n)
    move = JointMove(0.0, q0, np.full(n, 0.3), np.zeros(n), q1, lim)
    ref = JointReference.zeros(n)
    rows = []
    for t in np.arange(0.0, move.duration + 0.1, 1e-3):
        move.sample(t, ref)
        rows.append(np.concatenate((ref.q, ref.qdot, ref.qddot)))
    rows = np.array(rows)
    assert np.abs(rows[:, n:2 * n]).max() <= 0.5 * 1.001
    assert np.abs(rows[:, 2 * n:]).max() <= 1.0 * 1.001
    assert (np.abs(np.diff(rows[:, 2 * n:], axis=0)) / 1e-3).max() <= 5.0 * 1.01
    assert np.allclose(rows[0, :n], q0) and np.allclose(rows[0, n:2 * n], 0.3)
    assert np.allclose(rows[-1, :n], q1, atol=1e-9)


def test_shipped_missions_take_the_new_limits(cfg):
    L = ToolLimits.of(cfg.loop.motion)
    path = Passes(load_mission("demo"), 0.0, np.zeros(3), np.eye(3), L)
    s = _samples(path, 0.0, 12.0)
    assert np.linalg.norm(s["v"], axis=1).max() <= L.speed * 1.001
    assert (np.linalg.norm(np.diff(s["a"], axis=0), axis=1) / DT).max() <= L.jerk * 1.01


def test_a_retarget_across_a_moving_axis_brakes_it_promptly(cfg):
    """A new target across the present motion (moving along y at full speed, target 7 cm along
    x): the moving axis keeps the share of the limits it needs to brake. With the floor share
    alone it braked at a quarter of the limit: 6.5 s and 97 mm past the start in y."""
    L = ToolLimits.of(cfg.loop.motion)
    start = at_rest(np.zeros(3), np.eye(3))
    start.v[:] = [0.0, L.speed, 0.0]
    move = ToolMove(0.0, start, np.array([0.07, 0.0, 0.0]), np.eye(3), L)
    s = _samples(move, 0.0, move.duration)
    braking = L.speed**2 / (2 * L.acceleration) + L.speed * L.acceleration / (2 * L.jerk)
    assert s["p"][:, 1].max() < 1.5 * braking  # measured 41 mm, braking at full limits 33 mm
    assert move.duration < 2.5  # measured 1.83 s
    assert np.linalg.norm(s["v"], axis=1).max() <= L.speed * 1.001


def _pass_length(mission, L) -> float:
    """How long one pass of ``mission`` lasts (s): sampled until its last step is planned."""
    path = Passes(dataclasses.replace(mission, repeat=1), 0.0, np.zeros(3), np.eye(3), L)
    ref, t = ToolReference(), 0.0
    while math.isinf(path.end):
        path.sample(t, ref)
        t += DT
    return path.end


def test_a_mission_plans_each_move_as_its_step_begins(cfg, monkeypatch):
    """A pass plans a move when its step begins, one ruckig plan per tick at most (a whole
    pass at once took ~0.7 ms on the control thread: an overrun at 1 kHz); its end is known
    once the last step is planned, and the tool is held there after it."""
    import uvmsd.daemon.mission as mission_module

    L = ToolLimits.of(cfg.loop.motion)
    planned: list[float] = []

    class Counted(ToolMove):
        def __init__(self, t0, *args, **kwargs):
            planned.append(t0)
            super().__init__(t0, *args, **kwargs)

    monkeypatch.setattr(mission_module, "ToolMove", Counted)
    demo = load_mission("demo")  # hold 1 s, then move, hold, move, hold, move, hold, move
    path = Passes(dataclasses.replace(demo, repeat=1), 5.0, np.zeros(3), np.eye(3), L)
    assert planned == [] and math.isinf(path.end)  # the first step is the 1 s hold
    ref, per_tick = ToolReference(), []
    for t in np.arange(5.0, 30.0, DT):
        before = len(planned)
        path.sample(t, ref)
        per_tick.append(len(planned) - before)
        if len(planned) == 1 and per_tick[-1]:
            assert math.isclose(t, 6.0, abs_tol=DT)  # the first move: as the hold ends
    moves = sum(s.kind == "move" for s in demo.steps)
    assert len(planned) == moves and max(per_tick) == 1
    assert math.isfinite(path.end) and path.end < 30.0 and not path.refused
    assert np.allclose(path.sample(path.end + 1.0, ref).p, 0.0) and not np.any(ref.v)


def test_a_mission_move_ruckig_refuses_ends_the_mission_holding(cfg, monkeypatch):
    """A move the planner refuses mid-pass ends the mission where the last step left the
    tool, and says which step."""
    import uvmsd.daemon.mission as mission_module

    L = ToolLimits.of(cfg.loop.motion)
    calls = []

    def refusing(t0, start, p1, R1, limits, duration=0.0):
        calls.append(t0)
        if len(calls) == 2:
            raise MotionError("ruckig: ErrorInvalidInput")
        return ToolMove(t0, start, p1, R1, limits, duration)

    monkeypatch.setattr(mission_module, "ToolMove", refusing)
    path = Passes(dataclasses.replace(load_mission("demo"), repeat=0), 0.0, np.zeros(3),
                  np.eye(3), L)
    ref = ToolReference()
    for t in np.arange(0.0, 20.0, DT):
        path.sample(t, ref)
        if math.isfinite(path.end):
            break
    assert path.refused.startswith("step 3:") and "ErrorInvalidInput" in path.refused
    assert t >= path.end and path.passes == 1
    corner = np.array([0.1, 0.0, 0.0])  # where the first move (step 1) left the tool
    assert np.allclose(path.sample(t + 5.0, ref).p, corner) and not np.any(ref.v)


@pytest.mark.parametrize("anchor", ["vehicle", "world"])
def test_a_mission_pass_follows_the_vehicle_drift(cfg, anchor):
    """Each pass of a repeating mission is anchored where the vehicle has drifted (``anchor:
    vehicle``) or fixed in NED (``world``); the reference stays continuous through the pass
    boundary, where the first move takes the drift up."""
    L = ToolLimits.of(cfg.loop.motion)
    mission = dataclasses.replace(load_mission("demo"), anchor=anchor, repeat=3)
    one = _pass_length(mission, L)
    path = Passes(mission, 0.0, np.zeros(3), np.eye(3), L)
    first = _samples(path, 0.0, one)
    drift = np.array([0.03, -0.02, 0.04])  # m: ~6 mm/s for a pass, as after homing a fallen arm
    path.follow(drift)
    second = _samples(path, one, 2 * one + 1.0)
    corner = first["p"][np.argmax(first["p"][:, 0])]  # the first corner, offset [0.1, 0, 0]
    reached = second["p"][np.argmin(np.linalg.norm(second["p"] - corner - drift, axis=1))]
    shift = drift if anchor == "vehicle" else np.zeros(3)
    assert np.allclose(reached - corner, shift, atol=1e-6)
    both = {k: np.concatenate((first[k], second[k])) for k in ("p", "v", "a")}
    assert (np.linalg.norm(np.diff(both["a"], axis=0), axis=1) / DT).max() <= L.jerk * 1.01
    assert (np.linalg.norm(np.diff(both["p"], axis=0), axis=1) / DT).max() <= L.speed * 1.01
    _samples(path, 2 * one + 1.0, 3 * one - 0.1)  # into the last step of the third pass
    assert path.passes == 3 and 2 * one < path.end < 3.5 * one  # the last pass, planned
    after = path.sample(path.end + 1.0, ToolReference())
    assert np.allclose(after.p, shift) and not np.any(after.v)  # back at the anchor, holding


# ---------------------------------------------------------------- typed commands


def test_commands_parse_into_typed_values_or_a_reason():
    cmd = parse_command({"kind": "target", "p": [1, 2, 3], "R": np.eye(3).tolist(),
                         "duration": 2, "id": 7})
    assert isinstance(cmd, TargetCommand) and cmd.id == 7 and cmd.p.shape == (3,)
    assert isinstance(parse_command({"kind": "mode", "mode": "home"}), ModeCommand)
    assert parse_command({"kind": "mode", "mode": "posture", "name": "stow"}).name == "stow"
    for bad in ({"kind": "target", "p": [1, 2], "R": np.eye(3).tolist()},
                {"kind": "target", "p": [1, 2, math.nan], "R": np.eye(3).tolist()},
                {"kind": "target", "p": [1, 2, 3], "R": (2 * np.eye(3)).tolist()},
                {"kind": "mode", "mode": "posture"}, {"kind": "mode", "mode": "fly"},
                {"kind": "jump"}, [1, 2], None):
        assert isinstance(parse_command(bad), str)
    event = refusal({"kind": "mode", "mode": "fly", "id": "a1"}, "no\nsecond line")
    assert event == {"id": "a1", "reason": "no",
                     "command": {"kind": "mode", "mode": "fly", "id": "a1"}}
    assert refusal(object(), "x")["id"] is None


# ---------------------------------------------------------------- the daemon's tick


class Rig:
    """A DaemonTick against the simulated ODIN in lock-step, started at ``q0``."""

    def __init__(self, cfg, model, q0=None, plan=None, start_posture="", mutate=None, **kw):
        q0 = np.array(cfg.postures["home"] if q0 is None else q0, float)
        eta0 = passive_equilibrium(model, q0, np.zeros(6))
        self.backend = SimBackend(model, SimOptions(plant_rate_hz=1000.0), eta0, q0)
        self.backend.activate()
        self.model = model
        self.tick = DaemonTick(model, cfg.control, cfg.loop, plan, postures=postures(cfg),
                               start_posture=start_posture, **kw)
        self.i, self.t, self.mutate = 0, T0, mutate
        self.peak = 0.0
        self.cmd = None

    def run(self, n=1, until=None, limit=20000):
        for _ in range(limit if until else n):
            meas = self.backend.read(self.t, DT)
            if self.mutate is not None:
                meas = self.mutate(_copy(meas), self.t)
            self.cmd = self.tick.tick(self.i, self.t, meas)
            tau = self.cmd.tau_m
            assert np.isfinite(tau).all() and np.all(np.abs(tau) <= self.model.tau_max)
            self.peak = max(self.peak, float(np.max(np.abs(tau) / self.model.tau_max)))
            self.backend.write(self.t, DT, self.cmd)
            self.i += 1
            self.t += DT
            if until is not None and until(self.tick):
                return self
        assert until is None, "condition never met"
        return self


def _kinds(k):
    return [kind for _, kind, _ in k.events]


def test_fault_reset_holds_the_joints_then_tool_hold_then_home(cfg, model):
    stale = {"on": False}

    def mutate(meas, t):
        if stale["on"]:
            meas.joints.stamp[1] = t - 1.0
        return meas

    rig = Rig(cfg, model, mutate=mutate).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    assert k.hold_kind == "tool"
    stale["on"] = True
    rig.run(until=lambda k: k.mode is Mode.FAULT)
    rig.run(300)  # the safe action: the arm sags
    stale["on"] = False
    rig.run(5)
    k.command({"kind": "mode", "mode": "hold"})
    rig.peak = 0.0
    rig.run(1)
    assert k.mode is Mode.HOLD and k.hold_kind == "joint" and k.hold_reason == "fault reset"
    q_stop = k.joint_path.q.copy()  # where the sagging arm is braked to rest
    rig.run(1000)
    assert np.abs(k.step.estimate.q - q_stop).max() < 0.05
    assert rig.peak < 0.8
    k.command({"kind": "mode", "mode": "hold"})  # the arm sagged into its limits: refused
    rig.run(1)
    assert k.hold_kind == "joint"
    assert "joint hold kept" in [f for _, kind, f in k.events if kind == "command_refused"][-1][
        "reason"]
    k.command({"kind": "mode", "mode": "home", "id": 3})
    rig.run(1)
    assert k.mode is Mode.TRACK and k.motion == "joint_move"
    planned = k.joint_path.duration
    t_start = rig.t
    rig.run(until=lambda k: k.mode is Mode.HOLD)
    assert rig.t - t_start <= 1.1 * planned + 0.01
    home = np.array(cfg.postures["home"])
    assert np.abs(k.step.estimate.q - home).max() < 0.03  # there at the planned time
    rig.run(500)  # then the tool hold (the arm clear) holds the tool in NED
    assert k.faults == 1 and k.hold_kind == "tool"


def test_joint_brake_reference_is_consistent_and_stops_where_it_says():
    """The braking reference: qdot and qddot are the time derivatives of q (central
    differences), each joint comes to rest after |qdot0| / a at qdot0 |qdot0| / (2 a)."""
    q0, qdot0, a = np.array([0.3, -1.0, 2.0]), np.array([1.6, -0.4, 0.0]), np.array([8, 2, 5.])
    brake = JointBrake(10.0, q0, qdot0, a)
    ref, h = JointReference.zeros(3), 1e-5
    for t in np.linspace(10.003, 10.497, 40):
        qs = [brake.sample(t + k * h, ref).q.copy() for k in (-1, 1)]
        vs = [brake.sample(t + k * h, ref).qdot.copy() for k in (-1, 1)]
        now = brake.sample(t, ref)
        stopped = t - 10.0 > np.abs(qdot0) / a + h
        assert np.allclose((qs[1] - qs[0]) / (2 * h), now.qdot, atol=1e-6)
        assert np.allclose(((vs[1] - vs[0]) / (2 * h))[stopped], 0.0)
        moving = t - 10.0 < np.abs(qdot0) / a - h
        assert np.allclose(now.qddot[moving], (-np.sign(qdot0) * a)[moving])
    end = brake.sample(20.0, ref)
    assert np.allclose(end.q, q0 + qdot0 * np.abs(qdot0) / (2 * a)) and not end.qdot.any()
    assert np.allclose(brake.q, end.q)


def test_the_brake_asks_no_joint_for_more_than_its_share_and_no_more_than_the_cap(cfg, model):
    """Over random postures and velocities (every joint moving): each deceleration within
    BRAKE_MIN..BRAKE_MAX, and ``M*`` times all of them at once (Eq. 53: the torque the brake
    asks of each joint beyond ``h*``) within ``brake_share`` of the spare torque wherever no
    deceleration sits at the BRAKE_MIN floor. Either limit alone passes the fall test above."""
    from types import SimpleNamespace

    from uvmsd.model.dynamics import ModelData, configuration, evaluate

    BRAKE_MIN, BRAKE_MAX = 1.0, 20.0  # rad/s^2, as documented (docs/motion.md)

    tick = Rig(cfg, model).tick
    data = ModelData(model)
    rng = np.random.default_rng(7)
    share = cfg.loop.joint_hold.brake_share
    capped = coupled = checked = scaled = 0
    for _ in range(300):
        q = rng.uniform(model.q_min, model.q_max)
        qdot = rng.uniform(-2.0, 2.0, model.n)
        eta = np.concatenate((rng.normal(0, 0.5, 3), rng.uniform(-0.4, 0.4, 3)))
        mu = np.concatenate((rng.normal(0, 0.2, 6), qdot))
        evaluate(model, data, configuration(eta, q), mu)
        budget = share * np.maximum(model.tau_max - np.abs(data.h_star), 0.0)
        diagonal = budget / np.diag(data.M_star)
        brake = tick._brake(0.0, SimpleNamespace(q=q, qdot=qdot), data)
        a = np.abs(brake.a)
        assert np.all(a >= BRAKE_MIN * (1 - 1e-12)) and np.all(a <= BRAKE_MAX * (1 + 1e-12))
        # one scale-down for all: each joint above the floor at the same share of its own
        ratio, free = a / np.clip(diagonal, BRAKE_MIN, BRAKE_MAX), a > BRAKE_MIN * (1 + 1e-9)
        assert np.all(ratio <= 1 + 1e-12) and (np.ptp(ratio[free]) < 1e-9 if free.any() else 1)
        scaled += bool(free.any() and ratio[free][0] < 1 - 1e-9)
        capped += bool(np.any(diagonal > BRAKE_MAX))
        demand = np.abs(data.M_star @ brake.a)
        if np.all(a > BRAKE_MIN * (1 + 1e-9)):
            checked += 1
            coupled += bool(np.any(data.M_star.diagonal() * np.minimum(diagonal, BRAKE_MAX)
                                   + np.abs(data.M_star - np.diag(data.M_star.diagonal()))
                                   @ np.minimum(diagonal, BRAKE_MAX) > budget))
            assert np.all(demand <= budget * (1 + 1e-9)), (demand / budget, a)
    # measured: the cap binds in 300 of 300 states (a light wrist), the coupling would push a
    # joint past its share in 194, the floor leaves all 300 checked, 107 are scaled down
    assert capped > 100 and coupled > 65 and checked > 100 and scaled > 35, (
        capped, coupled, checked, scaled)


def test_the_brake_plans_from_velocities_within_the_joint_limits(cfg, model):
    """A velocity reading beyond ``qdot_max`` (a light joint chattering under the safe action)
    is braked from ``qdot_max``: the planned stop lies within ``qdot_max^2 / (2 a)``, not the
    2.5 rad a 10 rad/s reading at 20 rad/s^2 would plan."""
    from types import SimpleNamespace

    from uvmsd.model.dynamics import ModelData, configuration, evaluate

    tick, data = Rig(cfg, model).tick, ModelData(model)
    q = np.array(cfg.postures["home"], float)
    qdot = np.array([0.0, 0.5, -0.5, 0.0, -10.0, 10.0])
    evaluate(model, data, configuration(np.zeros(6), q), np.concatenate((np.zeros(6), qdot)))
    brake = tick._brake(0.0, SimpleNamespace(q=q, qdot=qdot), data)
    a = np.abs(brake.a[5])
    np.testing.assert_array_equal(brake.qdot0, np.r_[qdot[:4], -model.qdot_max[4],
                                                     model.qdot_max[5]])
    assert abs(brake.q[5] - q[5]) <= model.qdot_max[5] ** 2 / (2 * a) + 1e-12 < 2.5


def test_a_fault_reset_brakes_a_falling_arm_within_its_braking_distance(cfg, model):
    """A reset that finds joints moving fast (the arm falling while the nodes were limp)
    brakes them to rest at the deceleration of ``brake_share`` of their spare torque and
    holds them where they stop, no further than that braking distance + 0.04 rad, the torque
    < 0.8 tau_max, instead of pulling them back against their momentum."""
    stale = {"on": False}

    def mutate(meas, t):
        if stale["on"]:
            meas.joints.stamp[:] = -1.0
        return meas

    rig = Rig(cfg, model, mutate=mutate).run(until=lambda k: k.mode is Mode.HOLD)
    k, plant = rig.tick, rig.backend.plant
    stale["on"] = True
    rig.run(until=lambda k: k.mode is Mode.FAULT)
    stale["on"] = False
    rig.run(5)
    qdot = np.array([0.0, 1.5, -1.5, 1.0, 0.0, 0.0])
    plant.reset(plant.eta, plant.q, plant.nu, qdot, plant.t)  # falling
    rig.run(1)
    k.command({"kind": "mode", "mode": "hold"})
    rig.peak = 0.0  # from the reset's own tick on (the brake's first, its hardest)
    rig.run(1)
    assert k.hold_reason == "fault reset" and isinstance(k.joint_path, JointBrake)
    q_reset, qdot_reset = k.joint_path.q0, k.joint_path.qdot0
    distance = np.abs(k.joint_path.q - q_reset)
    assert distance[1] < 0.3  # braked hard: a fall at 1.5 rad/s stops within 0.3 rad
    reach = np.zeros(6)
    for _ in range(1000):
        rig.run(1)
        reach = np.maximum(reach, np.abs(plant.q - q_reset))
    assert np.all(reach <= distance + 0.04), (reach, distance, qdot_reset)  # + the coupling
    assert np.abs(plant.q - k.joint_path.q).max() < 0.02 and np.abs(plant.qdot).max() < 0.02
    assert rig.peak < 0.8


def test_posture_commands_and_their_refusals(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    k.command({"kind": "mode", "mode": "posture", "name": "nowhere", "id": "x"})
    rig.run(1)
    refused = [f for _, kind, f in k.events if kind == "command_refused"]
    assert refused[-1]["id"] == "x" and "unknown posture 'nowhere'" in refused[-1]["reason"]
    assert refused[-1]["command"]["name"] == "nowhere"
    k.command({"kind": "mode", "mode": "stow"})
    rig.run(1)
    assert k.motion == "joint_move"
    rig.run(1000)
    k.command({"kind": "mode", "mode": "hold"})  # stops the move where its reference is
    rig.run(1)
    assert k.mode is Mode.HOLD and k.hold_kind == "joint"


def test_unreachable_target_is_refused_with_the_reason(cfg, model):
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    far = k.ref.p + np.array([0.6, 0.6, 0.6])  # inside a 1.5 m radius, out of the arm's reach
    k.command({"kind": "target", "p": far.tolist(), "R": k.ref.R.tolist(), "duration": 1.0,
               "id": 9})
    rig.run(1)
    assert k.mode is Mode.HOLD
    event = [f for _, kind, f in k.events if kind == "command_refused"][-1]
    assert event["id"] == 9 and "not reachable" in event["reason"]
    near = k.ref.p + np.array([0.0, 0.0, -0.05])
    k.command({"kind": "target", "p": near.tolist(), "R": k.ref.R.tolist(), "duration": 1.0})
    rig.run(1)
    assert k.mode is Mode.TRACK


@pytest.mark.parametrize("scenario_run", [False, True])
def test_a_move_tracked_too_badly_aborts_into_the_joint_hold(cfg, model, scenario_run):
    """... and a scenario run (``exit_when_done``) ends there, failed, rather than hold for
    ever."""
    bias = {"dq": 0.0}

    def mutate(meas, t):
        meas.joints.q[1] += bias["dq"]
        return meas

    rig = Rig(cfg, model, mutate=mutate, exit_when_done=scenario_run).run(
        until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    k.command({"kind": "target", "p": (k.ref.p + [0, 0, -0.05]).tolist(),
               "R": k.ref.R.tolist(), "duration": 2.0})
    rig.run(100)
    assert k.mode is Mode.TRACK
    bias["dq"] = 0.4  # the encoder slips: the tool seems 0.2 m off
    rig.run(until=lambda k: k.mode is Mode.HOLD, limit=50)
    assert k.hold_kind == "joint" and "move_aborted" in _kinds(k) and k.aborted_moves == 1
    (aborted,) = [f for _, kind, f in k.events if kind == "move_aborted"]
    np.testing.assert_allclose(aborted["q"], k.joint_path.q0)  # where the brake found the arm
    if scenario_run:
        rig.run(until=lambda k: k.finished, limit=1000)
        assert k.stop_reason.startswith("move aborted: tool error")
    else:
        rig.run(1000)
        assert k.mode is Mode.HOLD and not k.finished


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(1, 2**31 - 1))
def test_homing_from_a_fallen_posture_then_the_mission(seed):
    """The arm lies at its joint limits (it fell before the daemon took it over): homed in
    joint space, then the mission flies; no fault, no refused plan, no saturation."""
    cfg = load_config(DEFAULT_CONFIG)
    model = _MODEL.get("m") or _MODEL.setdefault("m", build_model(cfg.plant))
    rng = np.random.default_rng(seed)
    q0 = np.where(rng.random(model.n) < 0.5, model.q_min + 0.02, model.q_max - 0.02)
    mission = load_mission("demo")
    plan = lambda t0, p0, R0: Passes(mission, t0, p0, R0, cfg.loop.motion)  # noqa: E731
    rig = Rig(cfg, model, q0=q0, plan=plan, start_posture="home")
    k = rig.tick
    rig.run(until=lambda k: "posture_reached" in _kinds(k), limit=8000)
    assert k.mode is Mode.TRACK and k.motion == "tool_move"
    rig.run(1500)
    assert k.faults == 0 and k.refused_plans == 0 and k.aborted_moves == 0
    assert k.torque_saturated_ticks <= 0.01 * k.ticks
    assert k.ee_rms < 0.02


_MODEL: dict = {}


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=6,
                max_size=6),
       st.sampled_from(["joint_hold", "joint_move"]))
def test_torque_clamped_on_the_joint_paths_whatever_the_inputs(values, path):
    cfg = load_config(DEFAULT_CONFIG)
    model = _MODEL.get("m") or _MODEL.setdefault("m", build_model(cfg.plant))
    rig = _RIGS.get(path)
    if rig is None:
        rig = _RIGS[path] = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
        if path == "joint_move":
            rig.tick.command({"kind": "mode", "mode": "stow"})
        else:
            rig.tick._joint_hold(rig.t, JointHold(rig.tick.step.estimate.q), "test")
        rig.run(2)
    bad = np.array(values)
    rig.mutate = lambda meas, t: _with(meas, bad)
    rig.run(1)  # Rig.run asserts the clamp
    rig.mutate = None


_RIGS: dict = {}


def _with(meas, values):
    meas.joints.q[:] = np.where(np.isfinite(values), np.clip(values, -1e6, 1e6), meas.joints.q)
    meas.joints.qdot[:] = np.clip(np.nan_to_num(values, nan=1e3), -1e9, 1e9)
    return meas


def test_the_tick_takes_a_new_target_over_from_the_present_motion(cfg, model):
    """``cmd/target`` every 0.5 s with random reachable targets: the reference the controller
    tracks stays continuous through the tick's own hand-over; no fault, no refusal."""
    L = ToolLimits.of(cfg.loop.motion)
    rig = Rig(cfg, model).run(until=lambda k: k.mode is Mode.HOLD)
    k = rig.tick
    rig.run(5)
    rng = np.random.default_rng(7)
    center, R0 = k.ref.p.copy(), k.ref.R.copy()
    prev = None
    for step in range(12):
        k.command({"kind": "target", "p": (center + rng.uniform(-0.08, 0.08, 3)).tolist(),
                   "R": (so3_exp(rng.uniform(-0.2, 0.2, 3)) @ R0).tolist(), "id": step})
        for _ in range(250):
            rig.run(1)
            state = np.concatenate((k.ref.v, k.ref.a))
            if prev is not None:
                assert np.linalg.norm(state[:3] - prev[:3]) <= 1.42 * L.acceleration * DT
                assert np.linalg.norm(state[3:] - prev[3:]) <= 1.01 * L.jerk * DT
            prev = state
    assert k.faults == 0 and k.refused_commands == 0 and k.aborted_moves == 0
    assert k.ee_rms < 0.02 and rig.peak < 0.8


def test_a_homing_move_outrun_by_a_falling_arm_is_tried_again(cfg, model):
    """The daemon takes over an arm that is still falling: the first homing move may be
    aborted; it is tried again from the joint hold once the arm is still, then the plan."""
    mission = load_mission("demo")
    plan = lambda t0, p0, R0: Passes(mission, t0, p0, R0, cfg.loop.motion)  # noqa: E731
    def mutate(meas, t):  # the first homing move sees the arm 0.4 rad off for a few ticks
        k = rig.tick
        if k.motion == "joint_move" and k.aborted_moves == 0:
            meas.joints.q[1] += 0.4
        return meas

    rig = Rig(cfg, model, q0=np.array(cfg.postures["home"]) + 0.3, plan=plan,
              start_posture="home", mutate=mutate)
    k = rig.tick
    rig.run(until=lambda k: k.motion == "tool_move", limit=10000)
    assert k.aborted_moves == 1 and k.refused_plans == 0 and k.faults == 0
    assert _kinds(k).count("joint_move") == 2


def faulted_beyond_a_limit(cfg, model) -> Rig:
    """A rig whose forearm roll is 0.4 rad past its limit, in FAULT (a joint went stale),
    its inputs fresh again: ready for the operator's reset."""
    stale = {"on": False}

    def mutate(meas, t):
        if stale["on"]:
            meas.joints.stamp[1] = t - 1.0
        return meas

    q0 = np.array(cfg.postures["home"])
    q0[3] = model.q_max[3] + 0.4
    rig = Rig(cfg, model, q0=q0, mutate=mutate).run(until=lambda k: k.mode is Mode.HOLD)
    stale["on"] = True
    rig.run(until=lambda k: k.mode is Mode.FAULT)
    stale["on"] = False
    return rig.run(5)


def test_a_reset_that_finds_a_joint_beyond_its_limit_brings_it_back_gently(cfg, model):
    """The simulated joints have no stops: an arm spinning under the safe action can end
    beyond a limit; the reset moves it back inside (jerk-limited) instead of a torque step."""
    rig = faulted_beyond_a_limit(cfg, model)
    k = rig.tick
    k.command({"kind": "mode", "mode": "hold"})
    rig.run(1)
    assert k.hold_kind == "joint" and k.motion == "joint_move"
    rig.peak = 0.0
    rig.run(3000)
    assert k.step.estimate.q[3] <= model.q_max[3] + 0.01 and rig.peak < 0.8 and k.faults == 1
