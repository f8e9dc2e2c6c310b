"""The controllers' bookkeeping and the small laws beside Eq. 62: tick and saturation
counters, the fault reasons, the integral's limit and anti-windup, the friction
feed-forward (an extension of Eq. 54) and the time step the integral sees."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import StateEstimate, ToolReference, make_controller
from uvmsd.control.laws import TaskIntegral, tool_acceleration_ref
from uvmsd.control.settings import ControlSettings
from uvmsd.model import ModelData, build_model, configuration, evaluate

Q_NOMINAL = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])


@pytest.fixture(scope="module")
def odin():
    model = build_model(load_config(DEFAULT_CONFIG).plant)
    est = StateEstimate(np.zeros(6), np.array([0.1, 0, 0.05, 0, 0.02, 0]), Q_NOMINAL.copy(),
                        np.array([0.2, -0.1, 0.1, 0.0, 0.3, 0.0]))
    data = evaluate(model, ModelData(model), configuration(est.eta, est.q),
                    np.concatenate([est.nu, est.qdot]))
    return model, est, data


def _started(model, est, data, ref, **kw):
    c = make_controller(kw.pop("name", "two_time_scale"), model, ControlSettings(**kw))
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    return c


def test_counters_count_every_tick(odin):
    model, est, data = odin
    far = ToolReference(p=data.p_e + [3.0, 0, 0], R=data.R_e.copy())
    c = _started(model, est, data, far)
    fast = dataclasses.replace(est, qdot=est.qdot + np.array([0, 2.0 * model.qdot_max[1], 0,
                                                                0, 0, 0]))
    for k in range(3):
        out = c.update_fast(0.002 * k, fast, far, data)
        assert out.torque_saturated and out.joint_limited and out.saturated
    assert (c.ticks, c.saturation_count, c.joint_limit_count) == (3, 3, 3)
    for out in (c.update_fast(0.01, est, far, data), c.update_fast(0.012, fast, far, data)):
        assert out.saturated == (out.torque_saturated or out.joint_limited)


def test_fault_reasons(odin):
    """Each path names its reason: a non-finite estimate, a non-finite torque (model terms
    corrupted, inputs fine), an exception in either update."""
    model, est, data = odin
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    c = _started(model, est, data, ref, friction_coulomb=0.0, friction_viscous=0.0)
    bad = evaluate(model, ModelData(model), configuration(est.eta, est.q),
                   np.concatenate([est.nu, est.qdot]))
    bad.h_star[:] = math.nan  # only the bias of Eq. 53: u_fast stays finite
    out = c.update_fast(0.0, est, ref, bad)
    assert out.fault and c.last_fault == "non-finite torque" and np.all(out.tau_m == 0)
    out = c.update_fast(0.002, est, ref, None)
    assert out.fault and c.last_fault.startswith("update_fast: AttributeError: ")
    c.update_slow(0.02, est, None)
    assert c.last_fault.startswith("update_slow: AttributeError: ")
    with warnings.catch_warnings():  # overflow is a non-finite estimate, not a warning
        warnings.simplefilter("error")
        out = c.update_fast(0.004, dataclasses.replace(est, nu=np.full(6, 1e200)), ref, data)
    assert out.fault and c.last_fault == "non-finite state estimate"


def test_friction_feed_forward_at_the_velocity_about_to_be(odin):
    """``F_v v + F_c tanh(v / v_s)`` with ``v = qdot + lookahead u`` added to the torque."""
    model, est, data = odin
    ref = ToolReference(p=data.p_e + 0.005, R=data.R_e.copy())
    s = ControlSettings()
    assert s.friction_coulomb > 0 and s.friction_viscous > 0 and s.friction_lookahead > 0
    on = _started(model, est, data, ref).update_fast(0.0, est, ref, data)
    off = _started(model, est, data, ref, friction_coulomb=0.0, friction_viscous=0.0
                   ).update_fast(0.0, est, ref, data)
    assert not on.saturated and not off.saturated
    np.testing.assert_allclose(on.u_fast + on.u_slow, off.u_fast + off.u_slow, atol=1e-12)
    v = est.qdot + s.friction_lookahead * off.u
    friction = s.friction_viscous * v + s.friction_coulomb * np.tanh(v / s.friction_velocity)
    np.testing.assert_allclose(on.tau_m - off.tau_m, friction, rtol=1e-9, atol=1e-12)


def test_integral_limit_and_anti_windup():
    integral = TaskIntegral(np.array([10.0, 10, 10, 10, 10, 0.0]), limit=1.0)
    out = integral.update(np.array([100.0, -100, 0.01, 0, 0, 5]), 1.0)
    np.testing.assert_array_equal(out, [1.0, -1.0, 0.1, 0.0, 0.0, 0.0])
    # the state is clamped with the output; a row without integral just accumulates
    np.testing.assert_allclose(integral.e_int, [0.1, -0.1, 0.01, 0, 0, 5.0])
    out = integral.update(np.array([-0.1, 0.1, 0, 0, 0, 0]), 1.0)  # no windup to unwind
    np.testing.assert_allclose(out, [0.0, 0.0, 0.1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(integral.e_int, [0.0, 0.0, 0.01, 0, 0, 5.0], atol=1e-12)


def test_the_integral_sees_at_most_0_1_s_per_tick_and_nothing_without_a_step(odin):
    model, est, data = odin
    integral = TaskIntegral(np.full(6, 10.0), limit=100.0)
    args = (data.p_e + 0.01, data.R_e, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
            data.p_e, data.R_e, np.zeros(6), np.full(6, 1.0), np.full(6, 1.0))
    tool_acceleration_ref(*args, integral=integral)  # no dt: no time has passed
    np.testing.assert_array_equal(integral.e_int, np.zeros(6))
    ref = ToolReference(p=data.p_e + 0.01, R=data.R_e.copy())
    c = _started(model, est, data, ref, name="fixed_base", K_I=(50.0,) * 6, K_P=(0.0,) * 6,
                 K_D=(0.0,) * 6, friction_coulomb=0.0, friction_viscous=0.0)
    first = c.update_fast(0.0, est, ref, data).tau_m
    second = c.update_fast(5.0, est, ref, data).tau_m  # a 5 s gap counts as 0.1 s
    du = np.linalg.solve(data.M22, second - first)
    np.testing.assert_allclose(data.J_e[:3, 6:] @ du, 50.0 * 0.01 * 0.1, rtol=1e-6)
