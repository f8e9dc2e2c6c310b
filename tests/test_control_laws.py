"""Control-law pieces against independent formulas: the damped inverse by its singular values
(Eq. 58 with the damping of Eq. 10), the damping reference by finite differences (Eqs.
64-65), the hull drag by the model's own damping, the paper law's first tick."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.plants import random_plant
from tests.reference_laws import nu_dot_eq51, vehicle_damping_reference, vehicle_drag
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import StateEstimate, ToolReference, make_controller
from uvmsd.control.linalg import sr_pinv
from uvmsd.control.settings import ControlSettings
from uvmsd.model import ModelData, build_model, configuration, evaluate
from uvmsd.model.kinematics import J_v

Q_NOMINAL = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])

ALWAYS_ON = {"u_slow_gate_on": 0.0, "u_slow_gate_off": 0.0}  # Eq. 57's gate open: u_slow on


def _with_singular_values(s, rng):
    """``A = diag(s) V^T`` (3 x 6; ``U = I`` keeps an exact zero singular value exact)."""
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    return np.diag(s) @ V[:, :3].T, np.eye(3), V[:, :3]


@pytest.mark.parametrize(("s", "threshold", "damping"), [
    ((1.0, 0.5, 0.004), 0.01, 0.05),  # damped: lambda^2 = d^2 (1 - (0.004 / 0.01)^2)
    ((2.0, 0.3, 0.2), 0.01, 0.05),  # regular: Moore-Penrose
    ((1.0, 0.5, 0.0), 0.01, 0.0),  # rank 2, no damping: the zero singular value dropped
])
def test_sr_pinv_by_its_singular_values(s, threshold, damping):
    rng = np.random.default_rng(4)
    A, U, V = _with_singular_values(np.array(s), rng)
    s = np.array(s)
    lam2 = damping**2 * (1 - (s[-1] / threshold) ** 2) if s[-1] < threshold else 0.0
    gain = np.array([x / (x * x + lam2) if x * x + lam2 > 0 else 0.0 for x in s])
    A_pinv, s_min = sr_pinv(A, threshold, damping)
    assert s_min == pytest.approx(s[-1], abs=1e-12)
    np.testing.assert_allclose(A_pinv, V @ np.diag(gain) @ U.T, rtol=1e-9, atol=1e-9)


def test_damping_reference_gives_eta_ddot_minus_k_d_eta_dot():
    """``eta_ddot = J_v nu_dot + J_v_dot nu`` with ``J_v_dot`` by central differences along
    the motion equals ``-K_d eta_dot`` (Eq. 65 with the damping sign)."""
    rng = np.random.default_rng(6)
    K_d = np.array([1.0, 2.0, 0.5, 1.5, 0.7, 1.2])
    for _ in range(5):
        eta = np.concatenate([rng.normal(size=3), rng.uniform(-0.6, 0.6, 3)])
        nu = rng.normal(0, 0.5, 6)
        eta_dot = J_v(eta) @ nu
        h = 1e-6
        Jdot = (J_v(eta + h * eta_dot) - J_v(eta - h * eta_dot)) / (2 * h)
        nu_dot = vehicle_damping_reference(eta, nu, K_d)
        np.testing.assert_allclose(J_v(eta) @ nu_dot + Jdot @ nu, -K_d * eta_dot, atol=1e-8)


@pytest.mark.parametrize("current", [False, True])
def test_vehicle_drag_is_the_hulls_share_of_h(current):
    """``D_v(nu) nu``: the difference of the model's ``h`` with and without the vehicle's own
    damping (links at rest relative to it: their drag is the same in both), relative to the
    water when there is a current."""
    plant = random_plant(5, 4, current=current)
    still = dataclasses.replace(plant, vehicle=dataclasses.replace(
        plant.vehicle, linear_damping=np.zeros(6), quadratic_damping=np.zeros(6)))
    rng = np.random.default_rng(7)
    eta = np.concatenate([rng.normal(size=3), rng.uniform(-0.5, 0.5, 3)])
    q, nu = rng.uniform(-1, 1, 4), rng.normal(0, 0.5, 6)
    mu = np.concatenate([nu, np.zeros(4)])
    qpin = configuration(eta, q)
    model = build_model(plant)
    data = evaluate(model, ModelData(model), qpin, mu)
    other = build_model(still)
    h_still = evaluate(other, ModelData(other), qpin, mu).h
    drag = vehicle_drag(model, data, nu)
    np.testing.assert_allclose(drag, (data.h - h_still)[:6], rtol=1e-9, atol=1e-9)
    assert np.abs(drag).max() > 1e-2


def test_u_slow_without_the_hull_drag_on_a_plant_with_current():
    """``u_slow_drag: false`` on a plant with a current: no fault, and the cancelled part
    differs from cancelling all of ``h1`` by exactly the hull drag (through ``M12``)."""
    plant = random_plant(5, 6, current=True)
    model = build_model(plant)
    est = StateEstimate(np.zeros(6), np.array([0.2, -0.1, 0.1, 0.05, 0.0, 0.02]),
                        np.full(6, 0.3), np.zeros(6))
    data = evaluate(model, ModelData(model), configuration(est.eta, est.q),
                    np.concatenate([est.nu, est.qdot]))
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    outs = {}
    for drag in (True, False):
        s = ControlSettings(u_slow_drag=drag, u_slow_static=True, u_slow_limit=1e6,
                            coupling_threshold=1e-9, damping=1e-9, friction_coulomb=0.0,
                            friction_viscous=0.0, **ALWAYS_ON)
        c = make_controller("two_time_scale", model, s)
        c.reset(est, ref)
        c.update_slow(0.0, est, data)
        assert c.fault_count == 0, c.last_fault
        outs[drag] = c.u_slow.copy()
    # Eq. 64 on accelerations: (M11^-1 M12)[dofs] u_slow = -(nu_dot_ref + M11^-1 h1')[dofs]
    dofs = list(ControlSettings().damp_indices(6))
    diff = data.M11_inv_M12[dofs] @ (outs[False] - outs[True])
    drag_accel = np.linalg.solve(data.M11, vehicle_drag(model, data, est.nu))
    np.testing.assert_allclose(diff, drag_accel[dofs], rtol=1e-6, atol=1e-9)


def test_paper_law_first_tick_predicts_with_zero_joint_acceleration():
    """After ``reset`` the paper law (no measured ``nu_dot``) predicts the vehicle's
    acceleration with Eq. 51 at ``q_ddot = 0``: the same torque as when that ``nu_dot`` is
    given as measured."""
    model = build_model(load_config(DEFAULT_CONFIG).plant)
    est = StateEstimate(np.zeros(6), np.array([0.1, 0, 0.05, 0, 0.02, 0]), Q_NOMINAL.copy(),
                        np.array([0.2, -0.1, 0.1, 0.0, 0.3, 0.0]))
    data = evaluate(model, ModelData(model), configuration(est.eta, est.q),
                    np.concatenate([est.nu, est.qdot]))
    ref = ToolReference(p=data.p_e + 0.01, R=data.R_e.copy())
    s = ControlSettings(u_fast_law="paper", friction_coulomb=0.0, friction_viscous=0.0)
    c = make_controller("no_damping", model, s)
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    predicted = c.update_fast(0.0, est, ref, data)
    given = dataclasses.replace(est, nu_dot=nu_dot_eq51(data, np.zeros(6), None))
    c2 = make_controller("no_damping", model, s)
    c2.reset(given, ref)
    c2.update_slow(0.0, given, data)
    np.testing.assert_allclose(predicted.tau_m, c2.update_fast(0.0, given, ref, data).tau_m,
                               rtol=1e-12, atol=1e-12)


def test_vehicle_drag_of_a_vehicle_without_hydrodynamics_is_zero():
    plant = random_plant(5, 4)
    dry = dataclasses.replace(plant, vehicle=dataclasses.replace(
        plant.vehicle, added_mass=np.zeros((6, 6)), linear_damping=np.zeros(6),
        quadratic_damping=np.zeros(6)))
    model = build_model(dry)
    eta, q, nu = np.zeros(6), np.zeros(4), np.full(6, 0.3)
    data = evaluate(model, ModelData(model), configuration(eta, q),
                    np.concatenate([nu, np.zeros(4)]))
    drag = vehicle_drag(model, data, nu)
    assert isinstance(drag, np.ndarray)
    np.testing.assert_array_equal(drag, np.zeros(6))


def _odin():
    model = build_model(load_config(DEFAULT_CONFIG).plant)
    est = StateEstimate(np.array([0.3, 0.1, 1.0, 0.05, -0.05, 0.2]),
                        np.array([0.3, -0.2, 0.2, 0.0, 0.05, 0.0]), Q_NOMINAL.copy(),
                        np.array([0.2, -0.1, 0.1, 0.0, 0.3, 0.0]))
    data = evaluate(model, ModelData(model), configuration(est.eta, est.q),
                    np.concatenate([est.nu, est.qdot]))
    return model, est, data


def test_paper_law_predicts_with_the_last_joint_acceleration_and_the_wrench():
    """Tick 2 of the paper law predicts ``nu_dot`` by Eq. 51 from tick 1's ``u`` and the held
    ``M11^-1 tau_v``: the torque equals the one for that ``nu_dot`` given as measured."""
    model, est, data = _odin()
    ref = ToolReference(p=data.p_e + 0.01, R=data.R_e.copy())
    s = ControlSettings(u_fast_law="paper", K_v=(40.0,) * 6, eta_d_source="setpoint",
                        eta_d=(0.0,) * 6, K_I=0.0, friction_coulomb=0.0, friction_viscous=0.0)
    c = make_controller("no_damping", model, s)
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    first = c.update_fast(0.0, est, ref, data)
    second = c.update_fast(0.002, est, ref, data)
    M11_inv_tau_v = np.linalg.solve(data.M11, first.tau_v)
    given = dataclasses.replace(est, nu_dot=nu_dot_eq51(data, first.u, M11_inv_tau_v))
    c2 = make_controller("no_damping", model, s)
    c2.reset(given, ref)
    c2.update_slow(0.0, given, data)
    np.testing.assert_allclose(second.tau_m, c2.update_fast(0.0, given, ref, data).tau_m,
                               rtol=1e-10, atol=1e-10)
    assert np.abs(second.tau_m - first.tau_m).max() > 1e-6  # the prediction did change


def test_reset_takes_the_configured_posture_and_the_vehicle_setpoint_here():
    model, est, data = _odin()
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    q_0 = tuple(Q_NOMINAL + 0.1)
    c = make_controller("no_damping", model, ControlSettings(q_0=q_0, K_v=(40.0,) * 6))
    c.reset(est, ref)
    np.testing.assert_array_equal(c.q_0, q_0)
    np.testing.assert_array_equal(c.tau_v, np.zeros(6))  # eta_d = eta at reset: no error
    c.update_slow(0.0, est, data)
    out = c.update_fast(0.0, est, ref, data)
    assert out.u_slow_saturated is False and np.all(out.u_slow == 0.0)  # no_damping
    np.testing.assert_array_equal(out.tau_v, np.zeros(6))


def test_slow_overflow_is_a_non_finite_result_not_a_warning():
    """A state that overflows the slow terms (1e200 m/s): the held terms are zeroed for
    'non-finite slow terms', and no floating-point warning escapes."""
    import warnings

    model, est, data = _odin()
    c = make_controller("two_time_scale", model, ControlSettings(**ALWAYS_ON))
    c.reset(est, ToolReference(p=data.p_e.copy(), R=data.R_e.copy()))
    huge = dataclasses.replace(est, nu=np.full(6, 1e200))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c.update_slow(0.0, huge, data)
    assert c.fault_count == 1 and c.last_fault == "non-finite slow terms"


def test_controllability_needs_full_rank_and_the_margin():
    from tests.reference_laws import controllability, slow_authority

    model, est, data = _odin()
    A = slow_authority(data, (0, 1, 2), 1.0)
    margin, ok = controllability(A, 0.0)
    assert margin.holds and ok
    assert controllability(A, margin.sigma_min)[1]  # at the margin: enough
    assert not controllability(A, margin.sigma_min * 1.001)[1]
    four = build_model(random_plant(3, 4))  # 4 joints cannot move 6 vehicle DOF
    d4 = evaluate(four, ModelData(four), configuration(np.zeros(6), np.full(4, 0.3)),
                  np.zeros(four.nv))
    margin4, ok4 = controllability(slow_authority(d4, (0, 1, 2, 3, 4, 5), 1.0), 0.0)
    assert not margin4.holds and not ok4  # even with no margin asked


def test_u_slow_static_part_saturation_count_and_the_6d_task():
    """``u_slow_static`` cancels ``g1`` too (through ``M12``); each saturated slow tick is
    counted; with the 6-D task on 6 joints ``u_slow`` is added as held (not projected)."""
    model, est, data = _odin()
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    base = dict(u_slow_limit=1e6, coupling_threshold=1e-9, damping=1e-9,
                friction_coulomb=0.0, friction_viscous=0.0, **ALWAYS_ON)
    held = {}
    for static in (True, False):
        c = make_controller("two_time_scale", model, ControlSettings(u_slow_static=static,
                                                                     **base))
        c.reset(est, ref)
        c.update_slow(0.0, est, data)
        held[static] = c.u_slow.copy()
    dofs = list(ControlSettings().damp_indices(6))
    g1_accel = np.linalg.solve(data.M11, data.g[:6])  # Eq. 64 on accelerations
    np.testing.assert_allclose(data.M11_inv_M12[dofs] @ (held[True] - held[False]),
                               -g1_accel[dofs], rtol=1e-6, atol=1e-9)
    c = make_controller("two_time_scale", model,
                        ControlSettings(u_slow_limit=1e-3, **ALWAYS_ON))
    c.reset(est, ref)
    for k in range(3):
        c.update_slow(0.02 * k, est, data)
    assert c.u_slow_saturated and c.u_slow_saturation_count == 3
    out = c.update_fast(0.0, est, ref, data)
    np.testing.assert_array_equal(out.u_slow, c.u_slow)  # pose task, n = 6: not projected
