"""The controllers' fault paths field by field (safe output, held slow terms) and Eq. 51 with a
vehicle wrench, against the forward dynamics."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from tests.reference_laws import nu_dot_eq51, vehicle_wrench
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import StateEstimate, ToolReference, make_controller
from uvmsd.control.linalg import so3_exp, so3_log
from uvmsd.control.settings import ControlSettings
from uvmsd.model import ModelData, build_model, configuration, evaluate, forward_dynamics

Q_NOMINAL = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])
NAMES = ("two_time_scale", "no_damping", "fixed_base")


@pytest.fixture(scope="module")
def model():
    return build_model(load_config(DEFAULT_CONFIG).plant)


def _state(nu=(0.1, -0.05, 0.02, 0.01, 0.02, -0.03)) -> StateEstimate:
    return StateEstimate(eta=np.array([0.5, -0.2, 1.0, 0.05, -0.04, 0.3]), nu=np.array(nu),
                         q=Q_NOMINAL.copy(), qdot=np.array([0.1, -0.2, 0.1, 0.3, -0.1, 0.2]))


def _data(model, est) -> ModelData:
    mu = np.concatenate([est.nu, est.qdot])
    return evaluate(model, ModelData(model), configuration(est.eta, est.q), mu)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("passive", [True, False])
def test_safe_output_is_zero_everywhere_and_counted_once_per_tick(model, name, passive):
    est = _state()
    data = _data(model, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    c = make_controller(name, model, ControlSettings(K_v=(0.0 if passive else 40.0,) * 6))
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    bad = _state(nu=(math.nan, 0, 0, 0, 0, 0))
    for k in (1, 2):
        out = c.update_fast(0.002 * k, bad, ref, data)
        assert out.fault and c.fault_count == k and c.last_fault == "non-finite state estimate"
        for part in (out.tau_m, out.u_fast, out.u_slow, out.u):
            np.testing.assert_array_equal(part, np.zeros(model.n))
        if passive:
            assert out.tau_v is None
        else:
            np.testing.assert_array_equal(out.tau_v, np.zeros(6))


# the compiled law, and the Python baseline (whose only slow term is tau_v: passive, it has
# nothing to fault on)
@pytest.mark.parametrize(("name", "passive"), [("two_time_scale", True),
                                               ("two_time_scale", False), ("fixed_base", False)])
def test_a_non_finite_slow_tick_zeroes_the_held_terms(model, name, passive):
    """``update_slow`` on a state whose terms are not finite: ``u_slow`` (non-zero before,
    where the law has one) and ``tau_v`` are zeroed, not left or set to anything else, and the
    fault is counted once."""
    est = _state()
    data = _data(model, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    s = ControlSettings(K_v=(0.0 if passive else 40.0,) * 6, eta_d_source="setpoint",
                        eta_d=(0.0,) * 6,  # the vehicle off its setpoint: tau_v != 0
                        u_slow_gate_on=0.0, u_slow_gate_off=0.0)  # u_slow on (Eq. 57's gate open)
    c = make_controller(name, model, s)
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    assert c.fault_count == 0
    assert name == "fixed_base" or np.abs(c.u_slow).max() > 1e-3  # the baseline has none
    assert passive or np.abs(c.tau_v).max() > 1e-3
    bad = _state(nu=(math.inf, 0, 0, 0, 0, 0))
    c.update_slow(0.02, bad, data)
    assert c.fault_count == 1 and c.last_fault
    np.testing.assert_array_equal(c.u_slow, np.zeros(model.n))
    if passive:
        assert c.tau_v is None
    else:
        assert c.tau_v.shape == (6,)
        np.testing.assert_array_equal(c.tau_v, np.zeros(6))
    c.update_slow(0.04, bad, data)
    assert c.fault_count == 2  # every faulty slow tick counts


def test_eq51_with_a_vehicle_wrench_matches_the_forward_dynamics(model):
    """``nu_dot = -M11^-1 (M12 q_ddot + h1 - tau_v)``: the vehicle rows of the full forward
    dynamics under any joint torque and thruster wrench."""
    rng = np.random.default_rng(3)
    est = _state()
    data = _data(model, est)
    qpin = configuration(est.eta, est.q)
    mu = np.concatenate([est.nu, est.qdot])
    for _ in range(3):
        tau_v, tau_m = rng.normal(0, 20, 6), rng.normal(0, 2, model.n)
        mu_dot = forward_dynamics(model, ModelData(model), qpin, mu,
                                  np.concatenate([tau_v, tau_m]))
        got = nu_dot_eq51(data, mu_dot[6:], np.linalg.solve(data.M11, tau_v))
        np.testing.assert_allclose(got, mu_dot[:6], rtol=1e-9, atol=1e-9)
        passive = nu_dot_eq51(data, mu_dot[6:], None)  # no wrench: its share missing
        assert np.abs(passive - mu_dot[:6]).max() > 1e-3


def test_so3_exp_is_rodrigues():
    """``so3_exp`` (missions and trajectories) against Pinocchio's exp map, the identity for a
    zero rotation, and ``log`` inverting it."""
    rng = np.random.default_rng(9)
    for scale in (1e-13, 1e-6, 0.1, 1.0, 3.0):
        for _ in range(5):
            phi = rng.normal(size=3) * scale
            np.testing.assert_allclose(so3_exp(phi), pin.exp3(phi), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(so3_exp(np.zeros(3)), np.eye(3))
    phi = np.array([0.3, -0.2, 0.5])
    np.testing.assert_allclose(so3_log(so3_exp(phi)), phi, atol=1e-12)
    np.testing.assert_allclose(so3_exp([0, 0, 0.5]), pin.exp3(np.array([0, 0, 0.5])),
                               atol=1e-15)  # a list works too


def test_vehicle_wrench_with_damping_level_vehicle():
    """Eq. 48 with the ``K_vd`` damping, level vehicle (``J_v`` = I): ``-(K_v e + K_vd nu)``
    by hand; the controllers hold exactly that; without ``K_vd`` no damping term."""
    eta, eta_d = np.array([0.5, -0.2, 1.0, 0, 0, 0.0]), np.zeros(6)
    nu = np.array([0.1, -0.3, 0.2, 0.05, -0.02, 0.04])
    K_v, K_vd = np.array([10.0, 20, 30, 40, 50, 60]), np.array([1.0, 2, 3, 4, 5, 6])
    expected = -(K_v * (eta - eta_d) + K_vd * nu)
    np.testing.assert_allclose(vehicle_wrench(eta, eta_d, K_v, nu, K_vd), expected, atol=1e-12)
    np.testing.assert_allclose(vehicle_wrench(eta, eta_d, K_v, nu), -K_v * eta, atol=1e-12)
    model = build_model(load_config(DEFAULT_CONFIG).plant)
    est = StateEstimate(eta, nu, Q_NOMINAL.copy(), np.zeros(6))
    s = ControlSettings(K_v=tuple(K_v), K_vd=tuple(K_vd), eta_d_source="setpoint",
                        eta_d=(0.0,) * 6)
    c = make_controller("two_time_scale", model, s)
    data = _data(model, est)
    c.reset(est, ToolReference(p=data.p_e.copy(), R=data.R_e.copy()))
    np.testing.assert_allclose(c.tau_v, expected, atol=1e-12)
    c.update_slow(0.0, est, data)
    np.testing.assert_allclose(c.tau_v, expected, atol=1e-12)


def test_an_exception_in_a_compiled_call_is_a_counted_fault_never_a_raise(model):
    """The two-time-scale law's Python shell: an argument the compiled core cannot take (here
    a reference without a position) makes ``update_fast`` return the safe output and
    ``update_slow`` zero its held terms, each counting one fault with the call's reason."""
    est = _state()
    data = _data(model, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    c = make_controller("two_time_scale", model, ControlSettings(
        K_v=(40.0,) * 6, eta_d_source="setpoint", eta_d=(0.0,) * 6,  # off its setpoint
        u_slow_gate_on=0.0, u_slow_gate_off=0.0))  # u_slow on
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    assert np.abs(c.tau_v).max() > 1e-3 and np.abs(c.u_slow).max() > 1e-3
    broken = ToolReference(p=None, R=data.R_e.copy())
    for k in (1, 2):
        out = c.update_fast(0.002 * k, est, broken, data)
        assert out.fault and c.fault_count == k and c.last_fault.startswith("update_fast: ")
        np.testing.assert_array_equal(out.tau_m, np.zeros(model.n))
        np.testing.assert_array_equal(out.tau_v, np.zeros(6))  # not passive: a zero wrench
    c.update_slow(0.02, StateEstimate(est.eta, est.nu, None, est.qdot), data)
    assert c.fault_count == 3 and c.last_fault.startswith("update_slow: ")
    np.testing.assert_array_equal(c.tau_v, np.zeros(6))
    np.testing.assert_array_equal(c.u_slow, np.zeros(model.n))
    assert c.update_fast(0.024, est, ref, data).fault is False  # the next good tick is normal
