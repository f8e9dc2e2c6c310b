"""Property tests that reach the limits: finite inputs that drive the controllers and the daemon's
tick into the torque clamp (large tool errors, fast joints and vehicle, reference jumps, a
controller bug), each example on a fresh state; non-finite inputs in their own properties.

``pytest --hypothesis-show-statistics tests/test_saturation.py`` prints the share of examples
that reached the clamp (the ``event`` lines); each property also asserts it (>= 70 %).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from hypothesis import HealthCheck, event, given, settings, target
from hypothesis import strategies as st

from uvmsd.backend import JointMeasurement, Measurements, VehicleMeasurement
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import StateEstimate, ToolReference, make_controller
from uvmsd.daemon import DaemonTick, Mode
from uvmsd.model import ModelData, build_model, configuration, evaluate

NAMES = ("two_time_scale", "no_damping", "fixed_base")
CFG = load_config(DEFAULT_CONFIG)
MODEL = build_model(CFG.plant)
N = MODEL.n
FUZZ = settings(max_examples=150, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])


def vec(lo, hi, n: int = 3):
    """``n`` finite floats, each in ``[lo, hi]`` (arrays of bounds allowed)."""
    lo, hi = np.broadcast_to(lo, n), np.broadcast_to(hi, n)
    return st.tuples(*[st.floats(float(a), float(b), allow_nan=False) for a, b in
                       zip(lo, hi, strict=True)]).map(np.array)


@st.composite
def states(draw, speed: float = 2.0) -> StateEstimate:
    """A vehicle anywhere (|roll|, |pitch| < 1.2 rad), moving up to 2 m/s and 2 rad/s; joints
    within their limits, moving up to ``speed`` times their velocity limits."""
    eta = np.concatenate([draw(vec(-100, 100)), draw(vec(-1.2, 1.2, 2)),
                          draw(vec(-math.pi, math.pi, 1))])
    q = draw(vec(MODEL.q_min, MODEL.q_max, N))
    qdot = draw(vec(-speed * MODEL.qdot_max, speed * MODEL.qdot_max, N))
    return StateEstimate(eta=eta, nu=draw(vec(-2, 2, 6)), q=q, qdot=qdot)


@st.composite
def far_references(draw, p_e: np.ndarray, R_e: np.ndarray) -> ToolReference:
    """A reference that jumped: 0.3-5 m off per axis (either sign), any orientation, moving
    and accelerating hard."""
    off = draw(vec(0.3, 5.0)) * draw(st.sampled_from([-1.0, 1.0]))
    return ToolReference(p=p_e + off, R=pin.exp3(draw(vec(-3, 3))) @ R_e,
                         v=draw(vec(-5, 5)), w=draw(vec(-5, 5)),
                         a=draw(vec(-50, 50)), alpha=draw(vec(-50, 50)))


def _data(est: StateEstimate) -> ModelData:
    mu = np.concatenate([est.nu, est.qdot])
    return evaluate(MODEL, ModelData(MODEL), configuration(est.eta, est.q), mu)


def _controller(name: str, task: str, vehicle: bool):
    s = CFG.control.__class__(task=task, K_v=(50.0 if vehicle else 0.0,) * 6)
    return make_controller(name, MODEL, s)


# ------------------------------------------------------------------ the controllers


REACHED: dict[str, list[bool]] = {"controller": [], "daemon": []}
"""Per property, whether each example reached the clamp (filled as the property runs)."""


def _share_reaching_the_clamp(key: str, prop) -> float:
    """The share of the last run of ``prop``'s examples that reached the clamp (runs it when
    it did not run before, as under ``-k``)."""
    if len(REACHED[key]) < FUZZ.max_examples:
        REACHED[key].clear()
        prop()
    return float(np.mean(REACHED[key]))


@FUZZ
@given(st.sampled_from(NAMES), st.sampled_from(["pose", "position"]), st.booleans(), states(),
       st.data())
def test_controllers_saturate_within_limits_on_finite_inputs(name, task, vehicle, est, data):
    """Whatever the finite state and reference: no fault, torque finite and within tau_max;
    a clipped torque is reported and reaches the limit on some joint."""
    d = _data(est)
    ref = data.draw(far_references(d.p_e, d.R_e))
    c = _controller(name, task, vehicle)  # a fresh controller for every example
    c.reset(est, ref)
    c.update_slow(0.0, est, d)
    out = c.update_fast(0.0, est, ref, d)
    assert not out.fault, c.last_fault
    assert np.isfinite(out.tau_m).all() and np.all(np.abs(out.tau_m) <= MODEL.tau_max)
    assert out.tau_v is None or np.isfinite(out.tau_v).all()
    peak = float(np.max(np.abs(out.tau_m) / MODEL.tau_max))
    target(peak, label="peak |tau| / tau_max")
    if out.torque_saturated:
        assert peak == 1.0 and c.saturation_count == 1
    REACHED["controller"].append(out.torque_saturated)
    event("torque clamp reached" if out.torque_saturated else "within the clamp")


def test_most_controller_examples_reach_the_clamp():
    share = _share_reaching_the_clamp("controller",
                                      test_controllers_saturate_within_limits_on_finite_inputs)
    assert share >= 0.7, f"{share:.0%} of the examples reached the torque clamp"


_bad = st.sampled_from([math.nan, math.inf, -math.inf])


@FUZZ
@given(st.sampled_from(NAMES), states(speed=0.5), st.integers(0, 6 + 6 + 2 * N + 6 - 1), _bad)
def test_one_non_finite_input_gives_the_safe_output(name, est, where, bad):
    """NaN or inf in any one entry of the state (eta, nu, q, qdot) or of the reference
    (p, v): the flagged safe output, zero torque, counted."""
    d = _data(est)
    ref = ToolReference(p=d.p_e + 0.01, R=d.R_e.copy())
    c = _controller(name, "pose", True)
    c.reset(est, ref)
    c.update_slow(0.0, est, d)
    parts = [est.eta, est.nu, est.q, est.qdot, ref.p, ref.v]
    flat = [(a, i) for a in parts for i in range(len(a))]
    a, i = flat[where]
    a[i] = bad
    out = c.update_fast(0.0, est, ref, d)
    assert out.fault and c.fault_count >= 1
    assert np.all(out.tau_m == 0.0) and np.all(out.u == 0.0)
    assert out.tau_v is not None and np.all(out.tau_v == 0.0)


# ------------------------------------------------------------------ the daemon's tick


def _meas(t: float, est: StateEstimate) -> Measurements:
    return Measurements(t, VehicleMeasurement(est.eta.copy(), est.nu.copy(), t, t, 0),
                        JointMeasurement(est.q.copy(), est.qdot.copy(), np.zeros(N),
                                         np.full(N, t)))


def _held_tick(est: StateEstimate, t0: float = 100.0) -> tuple[DaemonTick, float]:
    """A fresh tick, in HOLD at the tool pose of ``est`` after three ticks."""
    k = DaemonTick(MODEL, CFG.control, CFG.loop)
    t = t0
    for i in range(3):
        k.tick(i, t, _meas(t, est))
        t += k.dt
    assert k.mode is Mode.HOLD
    return k, t


@FUZZ
@given(states(speed=0.2), states(), st.floats(1.0, 1e6), st.integers(1, 8))
def test_daemon_tick_clamps_whatever_the_controller_sends(start, jumped, gain, ticks):
    """A held tool, then the joints and the vehicle jump (finite) and the controller is made
    to overshoot by up to 1e6 (a controller bug): every command stays finite and within
    tau_max and the tick stays in HOLD (each example on a fresh tick: nothing latched)."""
    start.q = np.clip(start.q, MODEL.q_min + 0.3, MODEL.q_max - 0.3)
    k, t = _held_tick(start)
    law = k.step.law
    update_fast = law.update_fast

    def overshoot(*args):
        out = update_fast(*args)
        out.tau_m = out.tau_m * gain
        return out

    law.update_fast = overshoot
    reached = False
    for i in range(3, 3 + ticks):
        cmd = k.tick(i, t, _meas(t, jumped))
        t += k.dt
        assert np.isfinite(cmd.tau_m).all()
        assert np.all(np.abs(cmd.tau_m) <= MODEL.tau_max)
        assert cmd.tau_v is None or np.isfinite(cmd.tau_v).all()
        reached |= bool(np.any(np.abs(cmd.tau_m) == MODEL.tau_max))
    assert k.mode is Mode.HOLD, k.fault_reason  # finite inputs: no fault latched
    REACHED["daemon"].append(reached)
    event("torque clamp reached" if reached else "within the clamp")
    target(float(np.max(np.abs(cmd.tau_m) / MODEL.tau_max)), label="peak |tau| / tau_max")


def test_most_daemon_examples_reach_the_clamp():
    share = _share_reaching_the_clamp("daemon",
                                      test_daemon_tick_clamps_whatever_the_controller_sends)
    assert share >= 0.7, f"{share:.0%} of the examples reached the torque clamp"


@FUZZ
@given(states(speed=0.2), st.integers(0, 6 + 6 + 2 * N - 1), _bad, st.booleans())
def test_daemon_tick_non_finite_input_faults_with_the_safe_action(start, where, bad, vehicle):
    """NaN or inf in one measured entry, from HOLD on a fresh tick: FAULT, and the command is
    the damping safe action on the finite, fresh joints (zero where qdot is not finite)."""
    start.q = np.clip(start.q, MODEL.q_min + 0.3, MODEL.q_max - 0.3)
    k, t = _held_tick(start)
    meas = _meas(t, start)
    parts = [meas.vehicle.eta, meas.vehicle.nu, meas.joints.q, meas.joints.qdot]
    flat = [(a, i) for a in parts for i in range(len(a))]
    a, i = flat[where]
    a[i] = bad
    cmd = k.tick(3, t, meas)
    assert k.mode is Mode.FAULT
    qdot = meas.joints.qdot
    safe = np.where(np.isfinite(qdot), -k.K_safe * qdot, 0.0)
    np.testing.assert_array_equal(cmd.tau_m, np.clip(safe, -MODEL.tau_max, MODEL.tau_max))
