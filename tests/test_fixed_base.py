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
