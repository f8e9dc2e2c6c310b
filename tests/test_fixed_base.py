"""The ``fixed_base`` baseline term by term on a vehicle that cannot move (the plant's vehicle
made 1e6 times heavier, tests/test_oracles.py): its tool acceleration from the plant's
finite differences, its first tick, its integral term and its posture in the task's null
space. (Eq. 32 and Eq. 2 of the paper, in the vehicle frame at reset.)"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from sim.plant import Plant
from tests.test_oracles import Q_NOMINAL, _data, _estimate, _locked_vehicle, _settings
from tests.test_oracles import _measured_tool_acceleration as measured
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import StateEstimate, ToolReference, make_controller
from uvmsd.control.linalg import orientation_error
from uvmsd.model import build_model, configuration


@pytest.fixture(scope="module")
def locked():
    return build_model(_locked_vehicle(load_config(DEFAULT_CONFIG).plant))


def _moving_plant(model, rng, q=Q_NOMINAL) -> Plant:
    plant = Plant(model, dt=1e-3, integrator="rk4")
    plant.reset(np.zeros(6), q + rng.normal(0, 0.1, model.n), qdot=rng.normal(0, 0.4, model.n))
    return plant


@pytest.mark.parametrize("task", ["pose", "position"])
def test_feed_forward_on_a_locked_vehicle_gives_the_commanded_acceleration(locked, task):
    """Tool on its (moving) reference: the plant's tool accelerates by the feed-forward; this
    needs every motion term: ``C_m qdot + D_m qdot`` and ``J_m'_dot qdot`` at the current
    joints, held from the slow tick, in the vehicle's axes."""
    rng = np.random.default_rng(31)
    for _ in range(2):
        plant = _moving_plant(locked, rng)
        est = _estimate(plant)
        data = _data(locked, est)
        twist = data.J_e @ np.concatenate([est.nu, est.qdot])
        a_d, alpha_d = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
        ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy(), v=twist[:3].copy(),
                            w=twist[3:].copy(), a=a_d, alpha=alpha_d)
        c = make_controller("fixed_base", locked, _settings(task=task))
        c.reset(est, ref)
        c.update_slow(0.0, est, data)
        out = c.update_fast(0.0, est, ref, data)
        assert not out.fault and not out.saturated
        acc, alpha = measured(plant, out.tau_m, plant.dt)
        # measured: worst 2.9e-5 m/s^2, 9.4e-5 rad/s^2 (the difference's truncation)
        np.testing.assert_allclose(acc, a_d, rtol=0, atol=9e-5)
        if task == "pose":
            np.testing.assert_allclose(alpha, alpha_d, rtol=0, atol=3e-4)
        else:  # the orientation is free: not driven to alpha_d (measured off by 3.4, 10.9)
            assert np.abs(alpha - alpha_d).max() > 0.3


def test_first_tick_without_a_slow_tick_is_the_weight_at_rest(locked):
    """Right after ``reset`` the held motion terms are zero (nothing moves yet): at rest on
    its reference the first torque is the arm's weight and buoyancy (``pin.rnea``)."""
    est = StateEstimate(np.zeros(6), np.zeros(6), Q_NOMINAL.copy(), np.zeros(6))
    data = _data(locked, est)
    c = make_controller("fixed_base", locked, _settings())
    c.reset(est, ToolReference(p=data.p_e.copy(), R=data.R_e.copy()))
    out = c.update_fast(0.0, est, ToolReference(p=data.p_e.copy(), R=data.R_e.copy()), data)
    qpin, zero = configuration(est.eta, est.q), np.zeros(locked.nv)
    g = (pin.rnea(locked.rigid, locked.rigid.createData(), qpin, zero, zero)
         + pin.rnea(locked.buoyancy, locked.buoyancy.createData(), qpin, zero, zero))[6:]
    np.testing.assert_allclose(out.tau_m, g, rtol=1e-9, atol=1e-12)


def test_the_integral_adds_k_i_e_dt_per_tick(locked):
    """A constant tool error held for one tick of ``dt``: the second torque differs from the
    first by ``M22 J^-1 K_I e dt`` (Eq. 62's integral extension; vehicle frame = NED here)."""
    est = StateEstimate(np.zeros(6), np.zeros(6), Q_NOMINAL.copy(), np.zeros(6))
    data = _data(locked, est)
    R_off = pin.exp3(np.array([0.01, -0.02, 0.015]))
    ref = ToolReference(p=data.p_e + [0.004, -0.003, 0.002], R=R_off @ data.R_e)
    K_I, dt = 50.0, 0.002
    c = make_controller("fixed_base", locked, _settings(K_I=K_I))
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    first = c.update_fast(0.0, est, ref, data).tau_m
    second = c.update_fast(dt, est, ref, data).tau_m
    e = np.concatenate([ref.p - data.p_e, orientation_error(ref.R, data.R_e)])
    du = np.linalg.solve(data.M22, second - first)
    np.testing.assert_allclose(data.J_e[:, 6:] @ du, K_I * e * dt, rtol=1e-6, atol=1e-12)


def test_position_task_leaves_the_posture_to_the_null_space(locked):
    """3-D task on a locked vehicle: the tool converges to the point and the joints, free in
    the task's null space, settle where the posture task and the task agree (no drift)."""
    plant = Plant(locked, dt=1e-3)
    plant.reset(np.zeros(6), Q_NOMINAL)
    est = _estimate(plant)
    data = _data(locked, est)
    ref = ToolReference(p=data.p_e + [0.05, -0.03, 0.02], R=data.R_e.copy())
    c = make_controller("fixed_base", locked, _settings(task="position", K_I=0.0))
    c.reset(est, ref)
    tau = np.zeros(locked.n)
    for k in range(2000):
        if k % 2 == 0:
            est = _estimate(plant)
            data = _data(locked, est)
            if k % 20 == 0:
                c.update_slow(k * 1e-3, est, data)
            tau = c.update_fast(k * 1e-3, est, ref, data).tau_m
        plant.step(tau)
    s = plant.truth()
    # measured: 7.6e-7 m, joints at rest to 1e-4 rad/s
    assert np.linalg.norm(s.p_e - ref.p) < 2.5e-6
    assert np.abs(s.qdot).max() < 3e-4
    # where they agree: the posture error has no part in the null space of the 3 task rows
    J = _data(locked, _estimate(plant)).J_e[:3, 6:]
    N = np.eye(locked.n) - np.linalg.pinv(J) @ J
    # measured 2.6e-5 rad (0.088 rad if a 4th row, the tool's roll, were held too)
    assert np.linalg.norm(N @ (s.q - Q_NOMINAL)) < 8e-5


# ------------------------------------------------------------------ settings, flags, faults


def _state(q=Q_NOMINAL, qdot=None):
    return StateEstimate(eta=np.array([0.5, -0.2, 1.0, 0.05, -0.04, 0.3]),
                         nu=np.array([0.1, -0.05, 0.02, 0.01, 0.02, -0.03]), q=q.copy(),
                         qdot=np.zeros(6) if qdot is None else qdot)


def test_the_baseline_takes_q_0_eta_d_and_eq66_from_its_settings(locked):
    """``q_0`` configured, else the posture at reset; ``eta_d`` the setpoint or the pose at
    reset; the P-controlled vehicle (Eq. 48) and Eq. 66's ``K_p`` with the tick's ``M11``
    (tests/reference_laws.py); only the reaction feed-forward on: a zero wrench."""
    from tests.reference_laws import vehicle_wrench, vehicle_wrench_eq66

    est = _state()
    data = _data(locked, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    q_0 = tuple(Q_NOMINAL + 0.2)
    setpoint = (0.0, 0.1, 0.9, 0.0, 0.0, 0.2)
    for settings, want_q0, want_eta_d in (
            (_settings(), est.q, est.eta),
            (_settings(q_0=q_0, eta_d_source="setpoint", eta_d=setpoint), q_0, setpoint)):
        c = make_controller("fixed_base", locked, settings)
        c.reset(est, ref)
        np.testing.assert_array_equal(c.q_0, want_q0)
        np.testing.assert_array_equal(c.eta_d, want_eta_d)
    c = make_controller("fixed_base", locked, _settings(eta_d=(0, 0, 0, 0, 0, 0)))  # ints
    c.reset(est, ref)
    np.testing.assert_array_equal(c.eta_d, est.eta)  # not truncated to integers
    with pytest.raises(ValueError, match="q_0: expected 6 values"):
        make_controller("fixed_base", locked, _settings(q_0=(0.0,) * 5))
    K_v, K_p = np.full(6, 40.0), np.full(6, 2.0)
    for settings, want in (
            (_settings(K_v=tuple(K_v), eta_d_source="setpoint", eta_d=setpoint),
             vehicle_wrench(est.eta, np.array(setpoint), K_v)),
            (_settings(K_p=tuple(K_p), eta_d_source="setpoint", eta_d=setpoint),
             vehicle_wrench_eq66(est.eta, np.array(setpoint), K_p, data.M11)),
            (_settings(reaction_feedforward=True), np.zeros(6))):
        c = make_controller("fixed_base", locked, settings)
        c.reset(est, ref)
        if settings.K_v[0] > 0:  # held from reset on: Eq. 48 needs no model
            np.testing.assert_allclose(c.tau_v, want, rtol=1e-12, atol=1e-12)
        c.update_slow(0.0, est, data)
        assert c.tau_v.shape == (6,) and c.fault_count == 0
        np.testing.assert_allclose(c.tau_v, want, rtol=1e-12, atol=1e-12)
        assert settings.reaction_feedforward or np.abs(want).max() > 1.0


def test_the_baseline_counts_saturated_and_limited_ticks_and_flags_each(locked):
    """A reference 1 m away saturates the torques; a joint inside its soft limit zone with
    speed toward the limit is limited: the output's flags say which, the counters add one per
    tick, and the baseline has no u_slow (zero, its flags False)."""
    q = Q_NOMINAL.copy()
    q[0] = locked.q_max[0] - 0.01
    est = _state(q, qdot=np.array([0.5, 0, 0, 0, 0, 0]))
    data = _data(locked, est)
    c = make_controller("fixed_base", locked, _settings())
    for ref, saturated, limited in (
            (ToolReference(p=data.p_e + np.array([1.0, 0.0, 0.0]), R=data.R_e.copy()),
             True, True),
            (ToolReference(p=data.p_e.copy(), R=data.R_e.copy()), False, True)):
        c.reset(est, ref)
        c.update_slow(0.0, est, data)
        for k in (1, 2, 3):
            out = c.update_fast(0.002 * k, est, ref, data)
            assert out.torque_saturated is saturated and out.joint_limited is limited
            assert out.saturated is (saturated or limited)
            assert out.u_slow_saturated is False and out.u_slow_active is False
            np.testing.assert_array_equal(out.u_slow, np.zeros(6))
            assert c.saturation_count == k * saturated and c.joint_limit_count == k * limited
        np.testing.assert_array_equal(c.u_slow, np.zeros(6))
        assert c.u_slow_saturated is False and c.u_slow_active is False  # the daemon reads them
        assert c.u_slow_saturation_count == 0 and c.fault_count == 0 and c.last_fault == ""


def test_the_baseline_names_each_fault_and_never_warns(locked):
    """A non-finite model (torque), a non-finite vehicle wrench (slow terms) and an exception
    in its slow tick: each a counted fault with its own reason, the held wrench zeroed, and
    no numpy warning on the way (warnings are errors here)."""
    import warnings

    est = _state()
    data = _data(locked, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    c = make_controller("fixed_base", locked, _settings(K_v=(40.0,) * 6))
    c.reset(est, ref)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c.update_slow(0.0, est, data)
        bad_data = _data(locked, est)
        bad_data.M22[0, 0] = np.nan
        out = c.update_fast(0.002, est, ref, bad_data)
        assert out.fault and c.fault_count == 1 and c.last_fault == "non-finite torque"
        far = est.eta + np.array([1e308, 0, 0, 0, 0, 0])  # finite, its wrench is not
        c.update_slow(0.02, StateEstimate(far, est.nu, est.q, est.qdot), data)
        assert c.fault_count == 2 and c.last_fault == "non-finite slow terms"
        np.testing.assert_array_equal(c.tau_v, np.zeros(6))
        c.update_slow(0.04, StateEstimate(est.eta, est.nu, None, est.qdot), data)
    assert c.fault_count == 3 and c.last_fault.startswith("update_slow: TypeError: ")
    assert c.tau_v.shape == (6,) and not c.tau_v.any()


def test_a_task_of_every_joint_leaves_no_null_space_for_the_posture(locked):
    """The 6-D task on the 6-joint arm: the posture gains change nothing, even where the
    damped inverse is not exact (the damping on everywhere: J# J != I)."""
    est = _state(Q_NOMINAL, qdot=np.linspace(-0.3, 0.3, 6))
    data = _data(locked, est)
    ref = ToolReference(p=data.p_e + 0.05, R=data.R_e.copy())
    outs = []
    for gains in ((0.0, 0.0), (25.0, 10.0)):
        c = make_controller("fixed_base", locked, _settings(
            singular_threshold=10.0, damping=0.5, posture_K=gains[0], posture_D=gains[1],
            q_0=tuple(Q_NOMINAL + 0.5)))
        c.reset(est, ref)
        c.update_slow(0.0, est, data)
        outs.append(c.update_fast(0.002, est, ref, data).u_fast)
    np.testing.assert_array_equal(outs[0], outs[1])


def test_the_baseline_counts_its_ticks_and_their_dt(locked):
    """``ticks`` counts every fast tick; ``dt`` is 0 on the first tick after reset (nothing to
    integrate yet), then the time since the last, at most 0.1 s; a tick before any reset
    does not raise."""
    est = _state()
    data = _data(locked, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    c = make_controller("fixed_base", locked, _settings())
    assert not c.update_fast(5.0, est, ref, data).fault  # no reset yet
    c.reset(est, ref)
    c.update_slow(1.0, est, data)
    for k, (t, dt) in enumerate(((1.0, 0.0), (1.002, 0.002), (1.5, 0.1), (1.4, 0.0)), 1):
        c.update_fast(t, est, ref, data)
        assert c.ticks == k and c.dt == pytest.approx(dt, abs=1e-12)


def test_the_fast_tick_names_its_faults_and_never_warns(locked):
    """A non-finite joint velocity is a bad state estimate (not a bad torque), a finite but
    overflowing one a non-finite torque, an argument the law cannot take an exception with
    its type: each the safe output, counted, with no numpy warning (warnings are errors)."""
    import warnings

    est = _state()
    data = _data(locked, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    c = make_controller("fixed_base", locked, _settings())
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    cases = (
        (StateEstimate(est.eta, est.nu, est.q, np.full(6, np.nan)), ref,
         "non-finite state estimate"),
        (StateEstimate(est.eta, est.nu, est.q, np.full(6, 1e300)), ref, "non-finite torque"),
        (est, ToolReference(p=None, R=ref.R), "update_fast: TypeError: "),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for k, (state, reference, why) in enumerate(cases, 1):
            out = c.update_fast(0.002 * k, state, reference, data)
            assert out.fault and c.fault_count == k and c.last_fault.startswith(why)
            assert why.endswith(": ") or c.last_fault == why
            np.testing.assert_array_equal(out.tau_m, np.zeros(6))
