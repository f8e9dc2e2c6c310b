"""The control step's pieces as the daemon's tick composes them (uvmsd/control/step.py): a
restart, a joint hold and a degraded tick, the one-call tick's estimate and rejoin; the joint
hold law's faults and counts; the arm check's two reasons. Socket-free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uvmsd.backend import JointMeasurement, Measurements, VehicleMeasurement
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import ControlSettings, StateEstimate, ToolReference
from uvmsd.control.joint_hold import JointHoldLaw, arm_clear
from uvmsd.control.step import ControlStep
from uvmsd.model import ModelData, build_model, configuration, evaluate

Q = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])
ETA = np.array([0.5, -0.2, 1.0, 0.05, -0.04, 0.3])
SETPOINT = (0.0, 0.0, 0.9, 0.0, 0.0, 0.2)  # off the vehicle's pose: tau_v != 0


@pytest.fixture(scope="module")
def model():
    return build_model(load_config(DEFAULT_CONFIG).plant)


def _meas(t: float, q=Q, eta=ETA) -> Measurements:
    v = VehicleMeasurement(eta=eta.copy(), nu=np.zeros(6), attitude_stamp=t, position_stamp=t)
    n = q.size
    return Measurements(t, v, JointMeasurement(q.copy(), np.zeros(n), np.zeros(n),
                                               np.full(n, t)))


def _ref(model) -> ToolReference:
    data = evaluate(model, ModelData(model), configuration(ETA, Q), np.zeros(model.nv))
    return ToolReference(p=data.p_e + np.array([0.02, 0.0, 0.0]), R=data.R_e.copy())


def _tick(step: ControlStep, t: float, ref: ToolReference, slow: bool = True, **kw):
    est = step.state(t, _meas(t), **kw)
    step.evaluate(est)
    return step.control(t, est, ref, slow)


@pytest.mark.parametrize("controller", ["two_time_scale", "fixed_base"])
def test_a_restart_or_a_joint_hold_resets_the_law_at_the_next_tick(model, controller):
    """``restart()`` and a joint-hold tick both make the next tool-space tick reset the law
    (its counters start again), and only that tick."""
    step = ControlStep(model, ControlSettings(controller=controller))
    ref = _ref(model)
    for k in range(3):
        _tick(step, 0.002 * k, ref)
    assert step.law.ticks == 3 and step.started
    step.restart()
    assert not step.started
    _tick(step, 0.01, ref)
    _tick(step, 0.012, ref)
    assert step.law.ticks == 2
    law = JointHoldLaw(model, step.settings, 100.0, 20.0)
    est = step.state(0.014, _meas(0.014))
    step.evaluate(est)
    step.joint_control(est, law, Q, np.zeros(6), np.zeros(6))
    assert not step.started
    _tick(step, 0.016, ref)
    assert step.law.ticks == 1 and step.started


@pytest.mark.parametrize("controller", ["two_time_scale", "fixed_base"])
def test_a_degraded_tick_zeroes_the_slow_terms_and_a_plain_one_keeps_them(model, controller):
    """P-controlled vehicle off its setpoint: a tick (default, not degraded) holds the
    vehicle wrench; a degraded one sends exactly zero for it and for u_slow."""
    s = ControlSettings(controller=controller, K_v=(40.0,) * 6, eta_d_source="setpoint",
                        eta_d=SETPOINT)
    step = ControlStep(model, s)
    ref = _ref(model)
    out = step(0.0, _meas(0.0), ref, slow=True)
    assert out.tau_v is not None and np.abs(out.tau_v).max() > 1.0
    assert step.estimate.joint_age == 0.0  # the joints' age unless told
    est = step.state(0.002, _meas(0.002))
    np.testing.assert_array_equal(step.rejoin_step, np.zeros(2))  # nothing came back
    step.evaluate(est)
    out = step.control(0.002, est, ref, slow=True, degraded=True)
    np.testing.assert_array_equal(out.tau_v, np.zeros(6))
    np.testing.assert_array_equal(step.law.u_slow, np.zeros(model.n))


def test_a_one_call_tick_has_age_zero_joints_and_clears_the_rejoin(model):
    """The compiled tick's estimate (built on access) carries the joints at age 0 unless told;
    a part of the vehicle state that comes back fresh reports its jump once, and the next
    one-call tick clears it."""
    step = ControlStep(model, ControlSettings())
    ref = _ref(model)
    assert step.fusable
    step(0.0, _meas(0.0), ref, slow=True)
    assert step.estimate.joint_age == 0.0
    np.testing.assert_array_equal(step.estimate.q, Q)
    step.fused(0.002, _meas(0.002), ref, False, 0.006)
    assert step.estimate.joint_age == 0.006
    _tick(step, 0.004, ref, stale_position=True)  # the position held from here
    moved = ETA + np.array([0.3, 0.0, -0.4, 0.0, 0.0, 0.0])
    est = step.state(0.006, _meas(0.006, eta=moved))
    assert step.rejoin_step[0] == pytest.approx(0.5, abs=1e-9) and step.fusable
    step.evaluate(est)
    step.control(0.006, est, ref, slow=False)
    step.fused(0.008, _meas(0.008, eta=moved), ref, False)
    np.testing.assert_array_equal(step.rejoin_step, np.zeros(2))


def test_the_joint_hold_counts_saturated_ticks_and_faults_to_zero(model):
    settings = ControlSettings()
    law = JointHoldLaw(model, settings, 100.0, 20.0)
    est = StateEstimate(ETA, np.zeros(6), Q, np.zeros(6))
    data = evaluate(model, ModelData(model), configuration(ETA, Q), np.zeros(model.nv))
    for k in (1, 2, 3):  # 2 rad off with 100 1/s^2: far beyond tau_max
        out = law.update(est, data, Q + 2.0, np.zeros(6), np.zeros(6))
        assert out.saturated and not out.fault and law.saturation_count == k
    out = law.update(est, data, Q, np.zeros(6), np.zeros(6))
    assert not out.saturated and law.saturation_count == 3
    bad = StateEstimate(ETA, np.zeros(6), Q, np.full(6, math.nan))
    out = law.update(bad, data, Q, np.zeros(6), np.zeros(6))
    assert out.fault
    np.testing.assert_array_equal(out.tau_m, np.zeros(6))
    np.testing.assert_array_equal(out.u, np.zeros(6))


def test_arm_clear_names_the_joints_near_a_limit_and_the_smallest_singular_value(model):
    """Its sigma_min is the numpy SVD's of the arm columns ``J_e[:, 6:]`` (to 1 %, which is
    what the message's 3 digits carry), at a posture where dropping a column would move it by
    10 %."""
    posture = np.array([0.5, 1.2, 0.6, -0.8, 0.9, 0.3])
    data = evaluate(model, ModelData(model), configuration(ETA, posture), np.zeros(model.nv))
    sigma = float(np.linalg.svd(data.J_e[:, 6:], compute_uv=False).min())
    assert arm_clear(model, data, posture, 0.05, 0.99 * sigma) == ""
    why = arm_clear(model, data, posture, 0.05, 1.01 * sigma)
    assert why == f"near a singularity (sigma_min {sigma:.3g} < {1.01 * sigma:g})"
    q = Q.copy()
    q[1], q[4] = model.q_max[1] - 0.04, model.q_min[4] + 0.01
    assert arm_clear(model, data, q, 0.05, 0.0) == "joints [1, 4] within 0.05 rad of their limits"
