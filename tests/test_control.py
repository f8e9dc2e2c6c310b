"""Controller tests: the physics identities of Eqs. 51-66 checked against forward dynamics,
limits and safe outputs under fuzzed inputs, SO(3) errors, the baselines and a closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.reference_laws import (
    controllability,
    generalized_jacobian,
    h1_to_cancel,
    joint_acceleration_bounds,
    nu_dot_eq51,
    slow_authority,
    tool_acceleration_ref,
    vehicle_damping_reference,
    vehicle_wrench,
)
from uvmsd.config import load_config, parse_config
from uvmsd.control import (
    StateEstimate,
    ToolReference,
    make_controller,
)
from uvmsd.control.linalg import orientation_error, so3_log, sr_pinv, wrap_angle
from uvmsd.control.settings import ControlSettings as Settings
from uvmsd.model import ModelData, build_model, configuration, evaluate, forward_dynamics
from uvmsd.model.kinematics import J_v_inv, rotation_rpy, rpy_from_quaternion


def ControlSettings(**kwargs) -> Settings:
    """The plants of this file (``forward_dynamics``) have no joint friction, so the exact
    model the identities need has the controller's friction feed-forward off."""
    return Settings(**{"friction_coulomb": 0.0, "friction_viscous": 0.0, **kwargs})


ROOT = Path(__file__).resolve().parents[1]
Q_NOMINAL = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])  # well-conditioned Bravo posture
Q_HANGING = np.array([0.0, 0.5, 1.0, 0.0, 0.5, 0.0])
NAMES = ("two_time_scale", "no_damping", "fixed_base")
ALWAYS_ON = {"u_slow_gate_on": 0.0, "u_slow_gate_off": 0.0}  # u_slow on whatever its authority

# A 4-DOF arm (Reach Alpha 5-like) on an ODIN-like vehicle: n = 4 < 6 = l.
FOUR_DOF = """
vehicle:
  mass: 98.0
  center_of_gravity: [0, 0, 0.05]
  inertia: [8.0, 8.0, 8.0]
  volume: 0.0975
  added_mass: [49, 49, 49, 0, 0, 0]
  linear_damping: [0, 0, 0, 130, 130, 130]
  quadratic_damping: [148, 148, 148, 180, 180, 180]
manipulator:
  mount: {xyz: [0.2, 0, 0.25], rpy: [0, 0, 0]}
  links:
    - {dh: {a: 0.02, alpha: 1.5707963267948966, d: 0.05}, mass: 0.35, volume: 0.0002,
       center_of_gravity: [-0.01, 0, 0], center_of_buoyancy: [-0.01, 0, 0],
       inertia: [0.0005, 0.0005, 0.0005]}
    - {dh: {a: 0.15, alpha: 3.141592653589793, d: 0, theta_offset: 1.3}, mass: 0.35,
       volume: 0.0002, center_of_gravity: [-0.075, 0, 0], center_of_buoyancy: [-0.075, 0, 0],
       inertia: [0.0002, 0.001, 0.001]}
    - {dh: {a: 0.02, alpha: -1.5707963267948966, d: 0, theta_offset: 0.3}, mass: 0.3,
       volume: 0.0002, center_of_gravity: [-0.01, 0, 0], center_of_buoyancy: [-0.01, 0, 0],
       inertia: [0.0003, 0.0003, 0.0003]}
    - {dh: {a: 0, alpha: 1.5707963267948966, d: -0.18}, mass: 0.3, volume: 0.0002,
       center_of_gravity: [0, 0, 0.09], center_of_buoyancy: [0, 0, 0.09],
       inertia: [0.001, 0.001, 0.0002]}
"""


@pytest.fixture(scope="module")
def model():
    return build_model(load_config(ROOT / "config" / "odin.yaml").plant)


@pytest.fixture(scope="module")
def model4():
    return build_model(parse_config(FOUR_DOF, "four_dof.yaml").plant)


def _state(model, rng, q=None, nu_scale=0.1, qdot_scale=0.3):
    eta = np.concatenate([rng.normal(0, 1, 3), rng.uniform(-0.3, 0.3, 3)])
    q = Q_NOMINAL + rng.normal(0, 0.1, model.n) if q is None else np.array(q, float)
    nu = rng.normal(0, nu_scale, 6)
    qdot = rng.normal(0, qdot_scale, model.n)
    return StateEstimate(eta=eta, nu=nu, q=q, qdot=qdot)


def _evaluate(model, est):
    data = ModelData(model)
    qpin = configuration(est.eta, est.q)
    mu = np.concatenate([est.nu, est.qdot])
    evaluate(model, data, qpin, mu)
    return data, qpin, mu


def _reference_near(data, rng):
    """A reference a few cm / degrees off the current tool pose, moving and accelerating."""
    R_off = pin.exp3(rng.normal(0, 0.05, 3))
    return ToolReference(
        p=data.p_e + rng.normal(0, 0.02, 3),
        R=R_off @ data.R_e,
        v=rng.normal(0, 0.05, 3),
        w=rng.normal(0, 0.05, 3),
        a=rng.normal(0, 0.2, 3),
        alpha=rng.normal(0, 0.2, 3),
    )


def _tool_acceleration(model, data, qpin, mu, tau_m, tau_v):
    """``p_ddot_e = J_e mu_dot + J_e_dot mu`` with ``mu_dot`` from the full forward dynamics."""
    tau = np.concatenate([np.zeros(6) if tau_v is None else tau_v, tau_m])
    mu_dot = forward_dynamics(model, ModelData(model), qpin, mu, tau)
    return data.J_e @ mu_dot + data.Jdot_mu_e, mu_dot


def _a_ref(c, ref, data, mu):
    return tool_acceleration_ref(
        ref.p, ref.R, ref.v, ref.w, ref.a, ref.alpha, data.p_e, data.R_e, data.J_e @ mu,
        c.K_P, c.K_D,
    )


def _run(c, est, ref, data):
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    return c.update_fast(0.0, est, ref, data)


# ------------------------------------------------------------------------ settings


def test_settings_broadcast_and_names():
    s = ControlSettings(K_P=50.0, K_d=[0.5], damp_dofs=(2, "u", "v"))
    assert s.K_P == (50.0,) * 6 and s.K_d == (0.5,) * 6
    assert s.damp_dofs == ("u", "v", "w")
    assert s.damp_indices(6) == (0, 1, 2)
    assert ControlSettings().damp_indices(6) == (0, 1, 2, 3, 4, 5)
    assert ControlSettings().damp_indices(4) == (0, 1, 2)
    assert ControlSettings().passive and not ControlSettings(K_v=(10.0,) * 6).passive


@pytest.mark.parametrize(
    "kwargs",
    [
        {"K_P": (1.0, 2.0)},
        {"K_D": -1.0},
        {"damp_dofs": ("x",)},
        {"damp_dofs": ("u", "u")},
        {"u_slow_limit": 0.0},
        {"task": "orientation"},
        {"prediction_blend": 0.0},
        {"damping": float("nan")},
    ],
)
def test_settings_reject_bad_values(kwargs):
    with pytest.raises(ValueError):
        ControlSettings(**kwargs)


@pytest.mark.parametrize(("value", "names"), [
    (5, ("r",)), ("q", ("q",)), (("p", "u"), ("u", "p")), ((0, 5, "w"), ("u", "w", "r")),
])
def test_damp_dofs_take_indices_and_names_in_dof_order(value, names):
    assert ControlSettings(damp_dofs=value).damp_dofs == names


@pytest.mark.parametrize(("value", "message"), [
    (6, "expected 0..5 or one of u v w p q r, found 6"),
    (True, "expected 0..5 or one of u v w p q r, found True"),
    (("x",), "expected 0..5 or one of u v w p q r, found 'x'"),
    (("u", 0), "expected distinct DOF, at least one, found ('u', 0)"),
    ((), "expected distinct DOF, at least one, found ()"),
])
def test_damp_dofs_refusals_name_the_value(value, message):
    with pytest.raises(ValueError) as err:
        ControlSettings(damp_dofs=value)
    assert str(err.value) == f"damp_dofs: {message}"


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"u_slow_limit": 0.0}, "u_slow_limit: expected a finite number > 0, found 0.0"),
    ({"damping": -0.1}, "damping: expected a finite number >= 0, found -0.1"),
    ({"posture_K": float("inf")}, "posture_K: expected a finite number >= 0, found inf"),
    ({"K_P": (1.0, 2.0)}, "K_P: expected 1 or 6 numbers, found 2"),
    ({"K_D": -1.0},
     "K_D: expected finite numbers >= 0, found (-1.0, -1.0, -1.0, -1.0, -1.0, -1.0)"),
    ({"eta_d": (0, 0, 0)}, "eta_d: expected 6 finite numbers, found (0, 0, 0)"),
    ({"eta_d": (0, 0, 0, 0, 0, math.nan)},
     "eta_d: expected 6 finite numbers, found (0, 0, 0, 0, 0, nan)"),
    ({"q_0": (0, math.nan)}, "q_0: expected finite numbers, found (0, nan)"),
    ({"prediction_blend": 1.5}, "prediction_blend: expected (0, 1], found 1.5"),
    ({"task": "orientation"}, "task: expected one of ('pose', 'position'), found 'orientation'"),
])
def test_settings_refusals_name_the_bound(kwargs, message):
    with pytest.raises(ValueError) as err:
        ControlSettings(**kwargs)
    assert str(err.value) == message
    assert ControlSettings(damping=0.0).damping == 0.0  # >= 0 admits its bound


def test_gains_are_read_only_float_vectors():
    from uvmsd.control.base import as6

    gains = as6((1, 2, 3, 4, 5, 6))
    assert gains.dtype == np.float64 and gains.shape == (6,)
    with pytest.raises(ValueError, match="read-only"):
        gains[0] = 0.0


def test_make_controller_names(model):
    for name in NAMES:
        assert make_controller(name, model, ControlSettings()).name == name
    with pytest.raises(ValueError, match="controller"):
        make_controller("pid", model, ControlSettings())
    with pytest.raises(ValueError, match="q_0"):
        make_controller("two_time_scale", model, ControlSettings(q_0=(0.0, 0.0)))


# ------------------------------------------------------------------------ SO(3), inverses


def test_so3_log_inverts_exp():
    rng = np.random.default_rng(1)
    for _ in range(200):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        w = axis * rng.uniform(0, math.pi - 1e-3)
        np.testing.assert_allclose(so3_log(pin.exp3(w)), w, atol=1e-9)
    for theta in (0.0, 1e-9, 1e-5, math.pi - 1e-5, math.pi):
        w = np.array([0.6, -0.8, 0.0]) * theta
        np.testing.assert_allclose(so3_log(pin.exp3(w)), w, atol=1e-6)


def test_orientation_error_properties():
    rng = np.random.default_rng(2)
    for _ in range(100):
        R = pin.exp3(rng.normal(size=3))
        w = rng.normal(0, 0.7, 3)
        R_d = pin.exp3(w) @ R
        e = orientation_error(R_d, R)
        np.testing.assert_allclose(e, w, atol=1e-9)  # R_d = exp(e) R
        np.testing.assert_allclose(orientation_error(R, R_d), -e, atol=1e-9)
        np.testing.assert_allclose(orientation_error(R, R), 0.0, atol=1e-12)
        Q = pin.exp3(rng.normal(size=3))  # a change of inertial frame rotates the error
        np.testing.assert_allclose(orientation_error(Q @ R_d, Q @ R), Q @ e, atol=1e-9)
        # near the identity it is the vee of the skew part of R_d R^T (first order)
        small = pin.exp3(w * 1e-4) @ R
        E = small @ R.T
        vee = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        np.testing.assert_allclose(orientation_error(small, R), vee, atol=1e-12)


def test_wrap_angle():
    a = np.array([0.0, math.pi + 0.1, -math.pi - 0.1, 7.0])
    expected = [0.0, -math.pi + 0.1, math.pi - 0.1, 7.0 - 2 * math.pi]
    np.testing.assert_allclose(wrap_angle(a), expected)


def test_sr_pinv_exact_when_regular_damped_when_singular():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 6))
    A_pinv, s_min = sr_pinv(A, threshold=1e-3, damping=0.05)
    np.testing.assert_allclose(A_pinv, np.linalg.pinv(A), atol=1e-12)
    assert s_min > 1e-3
    A[2] = A[1]  # rank 2: finite, bounded by 1/(2 damping)
    A_pinv, s_min = sr_pinv(A, threshold=1e-2, damping=0.05)
    assert s_min < 1e-12 and np.isfinite(A_pinv).all()
    assert np.linalg.norm(A_pinv, 2) <= 1.0 / (2 * 0.05) * (1 + 1e-9) + 1.0 / 1e-2


# ------------------------------------------------------------------------ Eq. 57


def _authority(data, est, dofs):
    return slow_authority(data, dofs, max(float(np.linalg.norm(data.p_e - est.eta[:3])), 0.1))


def test_controllability_default_arm_all_six(model):
    for q in (Q_NOMINAL, Q_HANGING, np.zeros(6)):
        est = StateEstimate(np.zeros(6), np.zeros(6), q, np.zeros(6))
        data, _, _ = _evaluate(model, est)
        margin, ok = controllability(_authority(data, est, (0, 1, 2, 3, 4, 5)), 1e-6)
        assert ok and margin.holds and margin.rank == 6, (q, margin)
    rng = np.random.default_rng(4)
    for _ in range(20):  # rank 6 at random postures (Eq. 57 "for all q", sampled)
        est = _state(model, rng, q=rng.uniform(-3, 3, 6))
        data, _, _ = _evaluate(model, est)
        assert controllability(_authority(data, est, (0, 1, 2, 3, 4, 5)), 0.0)[0].holds


def test_controllability_four_dof_arm(model4):
    for q in (np.zeros(4), np.array([0.3, 0.5, 0.8, 0.4])):
        est = StateEstimate(np.zeros(6), np.zeros(6), q, np.zeros(4))
        data, _, _ = _evaluate(model4, est)
        margin, ok = controllability(_authority(data, est, (0, 1, 2, 3, 4, 5)), 1e-6)
        assert not ok and not margin.holds and margin.rank <= 4 < margin.required
        margin3, ok3 = controllability(_authority(data, est, (0, 1, 2)), 1e-6)
        assert ok3 and margin3.rank == 3
    all_six = ControlSettings(damp_dofs=("u", "v", "w", "p", "q", "r"))
    c = make_controller("two_time_scale", model4, all_six)
    out = _run(c, est, ToolReference(p=data.p_e.copy(), R=data.R_e.copy()), data)
    assert not c.controllable and not out.fault  # reported, still a bounded output
    assert not out.u_slow_active  # the gate keeps u_slow off
    assert np.all(np.abs(out.tau_m) <= model4.tau_max)


# ------------------------------------------------------------------------ the key identity


@pytest.mark.parametrize("task", ["pose", "position"])
@pytest.mark.parametrize("K_v", [0.0, 40.0])
def test_no_damping_produces_the_commanded_tool_acceleration(model, task, K_v):
    """Eqs. 51-56, 61-62: with the exact model the free-floating u_fast gives p_ddot = a_ref."""
    rng = np.random.default_rng(5)
    s = ControlSettings(task=task, K_v=K_v, eta_d_source="setpoint", eta_d=(0.0,) * 6)
    for _ in range(10):
        est = _state(model, rng)
        data, qpin, mu = _evaluate(model, est)
        ref = _reference_near(data, rng)
        c = make_controller("no_damping", model, s)
        out = _run(c, est, ref, data)
        assert not out.saturated and not out.fault
        if K_v:
            e = np.concatenate([est.eta[:3], wrap_angle(est.eta[3:])])
            expected = -J_v_inv(est.eta) @ (K_v * e)
            np.testing.assert_allclose(out.tau_v, expected, atol=1e-9)
        acc, mu_dot = _tool_acceleration(model, data, qpin, mu, out.tau_m, out.tau_v)
        a_ref = _a_ref(c, ref, data, mu)
        rows = 6 if task == "pose" else 3
        np.testing.assert_allclose(acc[:rows], a_ref[:rows], atol=1e-9)
        np.testing.assert_allclose(mu_dot[6:], out.u, atol=1e-9)  # q_ddot = u (Eq. 56)


def test_two_time_scale_tool_acceleration(model):
    """6-D task: p_ddot = a_ref + J* u_slow (u_slow trades tool error); 3-D task: u_slow is in
    the task's null space, p_ddot = a_ref exactly."""
    rng = np.random.default_rng(6)
    for task in ("pose", "position"):
        c = make_controller("two_time_scale", model, ControlSettings(task=task, **ALWAYS_ON))
        for _ in range(10):
            est = _state(model, rng)
            data, qpin, mu = _evaluate(model, est)
            ref = _reference_near(data, rng)
            out = _run(c, est, ref, data)
            assert not out.saturated and np.linalg.norm(out.u_slow) > 0
            acc, _ = _tool_acceleration(model, data, qpin, mu, out.tau_m, out.tau_v)
            a_ref = _a_ref(c, ref, data, mu)
            if task == "pose":
                expected = a_ref + generalized_jacobian(data) @ out.u_slow
                np.testing.assert_allclose(acc, expected, atol=1e-9)
            else:
                np.testing.assert_allclose(acc[:3], a_ref[:3], atol=1e-9)


def test_paper_law_agrees_with_free_floating_law_given_true_nu_dot(model):
    """Eq. 61 literally, fed the nu_dot that the free-floating law's torque produces, gives
    the same u_fast: the two laws differ only in where nu_dot comes from."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        est = _state(model, rng)
        data, qpin, mu = _evaluate(model, est)
        ref = _reference_near(data, rng)
        free = _run(make_controller("no_damping", model, ControlSettings()), est, ref, data)
        _, mu_dot = _tool_acceleration(model, data, qpin, mu, free.tau_m, None)
        est.nu_dot = mu_dot[:6]
        paper = make_controller("no_damping", model, ControlSettings(u_fast_law="paper"))
        out = _run(paper, est, ref, data)
        np.testing.assert_allclose(out.u_fast, free.u_fast, atol=1e-7)
        np.testing.assert_allclose(out.tau_m, free.tau_m, atol=1e-7)
        np.testing.assert_allclose(nu_dot_eq51(data, free.u, None), mu_dot[:6], atol=1e-9)


# ------------------------------------------------------------------------ u_slow (Eqs. 64-65)


def test_u_slow_decelerates_the_vehicle(model):
    """The vehicle acceleration that u_slow adds opposes the vehicle velocity (Eq. 65 sign)."""
    rng = np.random.default_rng(8)
    for axis in (0, 1, 2):
        est = _state(model, rng, q=Q_NOMINAL, nu_scale=0.0, qdot_scale=0.0)
        est.nu[axis] = 0.05
        data, qpin, mu = _evaluate(model, est)
        ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy(), v=(data.J_e @ mu)[:3])
        nu_dots = {}
        for name in ("two_time_scale", "no_damping"):
            out = _run(make_controller(name, model, ControlSettings(**ALWAYS_ON)), est, ref, data)
            nu_dots[name] = _tool_acceleration(model, data, qpin, mu, out.tau_m, None)[1][:6]
        delta = nu_dots["two_time_scale"] - nu_dots["no_damping"]
        assert delta[axis] * est.nu[axis] < 0, (axis, delta)


def test_u_slow_imposes_nu_dot_ref_on_damped_rows(model):
    """Eq. 55 on the damped rows S, as accelerations: S (nu_dot - nu_dot_nd) = S (nu_dot_ref +
    M11^-1 h1') exactly when u_slow is unsaturated and its inverse undamped (gate forced on)."""
    rng = np.random.default_rng(9)
    s = ControlSettings(damp_dofs=("u", "v", "w"), u_slow_limit=1e6, coupling_threshold=1e-9,
                        u_slow_gate_on=0.0, u_slow_gate_off=0.0)
    rows = [0, 1, 2]
    for _ in range(5):
        est = _state(model, rng, nu_scale=0.05)
        data, qpin, mu = _evaluate(model, est)
        ref = _reference_near(data, rng)
        tts = make_controller("two_time_scale", model, s)
        out = _run(tts, est, ref, data)
        assert tts.controllable and not out.u_slow_saturated
        # the same u_fast without u_slow: a controller whose held u_slow is zero
        nd = make_controller("no_damping", model, s)
        out_nd = _run(nd, est, ref, data)
        nd_tau = data.M_star @ (out_nd.u_fast + tts.u_slow) + data.h_star
        _, mu_dot_tts = _tool_acceleration(model, data, qpin, mu, nd_tau, None)
        _, mu_dot_nd = _tool_acceleration(model, data, qpin, mu, out_nd.tau_m, None)
        lhs = (mu_dot_tts[:6] - mu_dot_nd[:6])[rows]
        nu_dot_ref = vehicle_damping_reference(est.eta, est.nu, tts.K_d)
        h1p = h1_to_cancel(model, data, est.nu, False, False)
        rhs = (nu_dot_ref + np.linalg.solve(data.M11, h1p))[rows]
        np.testing.assert_allclose(lhs, rhs, atol=1e-8)


def test_u_slow_is_held_between_slow_ticks_and_limited(model):
    rng = np.random.default_rng(10)
    est = _state(model, rng, nu_scale=0.3)
    data, _, _ = _evaluate(model, est)
    ref = _reference_near(data, rng)
    c = make_controller("two_time_scale", model, ControlSettings(u_slow_limit=0.5, **ALWAYS_ON))
    out = _run(c, est, ref, data)
    assert out.u_slow_saturated and c.u_slow_saturation_count == 1
    assert np.linalg.norm(c.u_slow) == pytest.approx(0.5)
    held = c.u_slow.copy()
    est2 = _state(model, rng, nu_scale=0.3)
    data2, _, _ = _evaluate(model, est2)
    c.update_fast(0.002, est2, ref, data2)  # no slow tick: u_slow unchanged
    np.testing.assert_array_equal(c.u_slow, held)


# ------------------------------------------------------------------------ limits, faults

_finite = st.floats(-1e3, 1e3, allow_nan=False)
_any = st.one_of(
    st.floats(-1e3, 1e3),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e30]),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(NAMES),
    task=st.sampled_from(["pose", "position"]),
    values=st.lists(_any, min_size=36, max_size=36),
    corrupt_data=st.sampled_from([None, math.nan, math.inf, 1e200]),
)
def test_torque_never_beyond_limits(model, name, task, values, corrupt_data):
    """Whatever the inputs (random, huge, NaN/inf, corrupted model data) the output torque is
    finite and within tau_max, and nothing raises; non-finite inputs give the flagged safe
    output (zero torque)."""
    v = np.array(values)
    est = StateEstimate(eta=v[0:6], nu=v[6:12], q=v[12:18], qdot=v[18:24])
    ref = ToolReference(p=v[24:27], v=v[27:30], a=v[30:33], alpha=v[33:36])
    data = ModelData(model)
    good = StateEstimate(np.zeros(6), np.zeros(6), Q_NOMINAL, np.zeros(6))
    evaluate(model, data, configuration(good.eta, good.q), np.zeros(model.nv))
    if corrupt_data is not None:
        data.h[3] = corrupt_data
        data.J_e[1, 7] = corrupt_data
    s = ControlSettings(task=task, K_v=(50.0,) * 6)
    c = make_controller(name, model, s)
    c.reset(good, ToolReference())
    c.update_slow(0.0, est, data)
    out = c.update_fast(0.0, est, ref, data)
    assert out.tau_m.shape == (model.n,)
    assert np.isfinite(out.tau_m).all()
    assert np.all(np.abs(out.tau_m) <= model.tau_max)
    assert out.tau_v is not None and np.isfinite(out.tau_v).all()
    if not np.isfinite(v).all():
        assert out.fault and np.all(out.tau_m == 0.0) and c.fault_count >= 1


def test_huge_error_saturates_and_counts(model):
    est = StateEstimate(np.zeros(6), np.zeros(6), Q_NOMINAL.copy(), np.zeros(6))
    data, _, _ = _evaluate(model, est)
    ref = ToolReference(p=data.p_e + [5.0, 0, 0], R=data.R_e.copy())
    c = make_controller("two_time_scale", model, ControlSettings())
    out = _run(c, est, ref, data)
    assert out.torque_saturated and out.saturated and c.saturation_count == 1
    assert np.max(np.abs(out.tau_m) / model.tau_max) == pytest.approx(1.0)
    # u reports the q_ddot that the clipped torque gives (Eq. 52 inverted)
    np.testing.assert_allclose(data.M_star @ out.u + data.h_star, out.tau_m, atol=1e-9)


def test_soft_joint_limits(model):
    q_max, qd_max = model.q_max, model.qdot_max
    q = q_max - 0.05
    qdot = qd_max.copy()
    lo, hi = joint_acceleration_bounds(q, qdot, model.q_min, q_max, qd_max, 0.2, 0.02)
    assert np.all(hi < 0) and np.all(lo <= hi)  # moving fast towards the limit: brake
    _, hi_free = joint_acceleration_bounds(
        np.zeros(6), np.zeros(6), model.q_min, q_max, qd_max, 0.2, 0.02
    )
    assert np.all(hi_free == qd_max / 0.02)
    lo_out, hi_out = joint_acceleration_bounds(
        q_max + 0.1, np.zeros(6), model.q_min, q_max, qd_max, 0.2, 0.02
    )
    assert np.all(hi_out < 0) and np.all(lo_out <= hi_out)  # beyond the limit: push back
    est = StateEstimate(np.zeros(6), np.zeros(6), Q_NOMINAL.copy(), np.zeros(6))
    est.qdot[1] = 1.5 * qd_max[1]  # beyond the velocity limit
    data, _, _ = _evaluate(model, est)
    c = make_controller("no_damping", model, ControlSettings(K_P=0.0, K_D=0.0))  # no braking
    out = _run(c, est, ToolReference(p=data.p_e.copy(), R=data.R_e.copy()), data)
    assert out.joint_limited and out.saturated and c.joint_limit_count == 1
    if not out.torque_saturated:
        assert out.u[1] <= (qd_max[1] - est.qdot[1]) / 0.02 + 1e-9


# ------------------------------------------------------------------------ baselines


def test_every_controller_runs_through_the_interface(model, model4):
    rng = np.random.default_rng(11)
    for m in (model, model4):
        for name in NAMES:
            for task in ("pose", "position"):
                c = make_controller(name, m, ControlSettings(task=task))
                est = _state(m, rng, q=(Q_NOMINAL if m.n == 6 else np.full(4, 0.4)))
                data, _, _ = _evaluate(m, est)
                ref = _reference_near(data, rng)
                c.reset(est, ref)
                for k in range(3):
                    if k % 2 == 0:
                        c.update_slow(k * 0.002, est, data)
                    out = c.update_fast(k * 0.002, est, ref, data)
                    assert not out.fault, c.last_fault
                    assert out.tau_v is None  # passive by default
                    assert np.all(np.abs(out.tau_m) <= m.tau_max)
                    np.testing.assert_allclose(out.u_fast + out.u_slow, out.u, atol=1e-12)


def test_fixed_base_ignores_vehicle_motion(model):
    """The baseline works in the vehicle frame captured at reset: a translated vehicle with
    the same joints and attitude gets the same torques, whatever its velocity."""
    est = StateEstimate(np.array([0, 0, 0, 0.1, -0.05, 0.3]), np.zeros(6), Q_NOMINAL.copy(),
                        np.zeros(6))
    data, _, _ = _evaluate(model, est)
    ref = ToolReference(p=data.p_e + [0.02, -0.01, 0.03], R=data.R_e.copy())
    c = make_controller("fixed_base", model, ControlSettings(K_I=0.0))  # no integral state
    first = _run(c, est, ref, data)
    moved = StateEstimate(est.eta + [1.0, -2.0, 0.5, 0, 0, 0], np.array([0.3, 0, 0, 0, 0, 0]),
                          est.q, est.qdot)
    data2, _, _ = _evaluate(model, moved)
    again = c.update_fast(0.002, moved, ref, data2)
    np.testing.assert_allclose(again.tau_m, first.tau_m, atol=1e-9)
    paper = make_controller("no_damping", model, ControlSettings())
    assert not np.allclose(_run(paper, moved, ref, data2).tau_m, first.tau_m, atol=1e-3)


# ------------------------------------------------------------------------ closed loop


def _closed_loop(model, name, task, step, T=2.0):
    """Plant: semi-implicit Euler with forward_dynamics at 1 kHz; controller at 500 Hz, slow
    tick at 50 Hz; passive, neutrally trimmed vehicle starting at rest."""
    c = make_controller(name, model, ControlSettings(task=task))
    data = ModelData(model)
    plant = ModelData(model)
    qpin = configuration(np.zeros(6), Q_NOMINAL)
    mu = np.zeros(model.nv)
    evaluate(model, data, qpin, mu)
    ref = ToolReference(p=data.p_e + step, R=data.R_e.copy())
    tau = np.zeros(model.nv)
    dt = 1e-3
    for k in range(int(round(T / dt))):
        if k % 2 == 0:
            est = StateEstimate(np.zeros(6), mu[:6].copy(), qpin[7:].copy(), mu[6:].copy())
            est.eta[:] = np.concatenate([qpin[:3], _rpy(qpin)])
            evaluate(model, data, qpin, mu)
            if k == 0:
                c.reset(est, ref)
            if k % 20 == 0:
                c.update_slow(k * dt, est, data)
            tau[6:] = c.update_fast(k * dt, est, ref, data).tau_m
        mu = mu + dt * forward_dynamics(model, plant, qpin, mu, tau)
        qpin = pin.integrate(model.rigid, qpin, mu * dt)
    evaluate(model, data, qpin, mu)
    return c, np.linalg.norm(data.p_e - ref.p), np.linalg.norm(orientation_error(ref.R, data.R_e))


def _rpy(qpin):
    return rpy_from_quaternion(*qpin[3:7])


@pytest.mark.parametrize(
    ("name", "task", "bound", "bound_R"),
    # measured: 2.9e-4 m / 1.1e-4 rad, 2.9e-4 m, 6.1e-4 m / 1.6e-3 rad; bounds ~3x
    [("no_damping", "pose", 9e-4, 3.5e-4), ("two_time_scale", "position", 9e-4, None),
     ("two_time_scale", "pose", 1.8e-3, 5e-3)],
)
def test_closed_loop_step(model, name, task, bound, bound_R):
    """A 0.1 m tool step in NED: within 2 s the tool is within ``bound`` of it (two_time_scale
    pose keeps more, the price of u_slow in the 6-D task), without faults."""
    c, err, err_R = _closed_loop(model, name, task, np.array([0.1, 0.0, 0.0]))
    assert err < bound, err
    if bound_R is not None:
        assert err_R < bound_R, err_R
    assert c.fault_count == 0 and c.saturation_count == 0


def test_vehicle_wrench_sign():
    """Eq. 48: a vehicle north of its setpoint is pushed south (body axes rotated by yaw)."""
    eta = np.array([1.0, 0, 0, 0, 0, math.pi / 2])
    tau_v = vehicle_wrench(eta, np.array([0, 0, 0, 0, 0, math.pi / 2]), np.full(6, 10.0))
    np.testing.assert_allclose(rotation_rpy(0, 0, math.pi / 2) @ tau_v[:3], [-10.0, 0, 0],
                               atol=1e-12)
    # wrapped: 179 deg vs -179 deg is a 2 deg error
    tau_v = vehicle_wrench(np.array([0, 0, 0, 0, 0, math.radians(179)]),
                           np.array([0, 0, 0, 0, 0, math.radians(-179)]), np.full(6, 1.0))
    assert tau_v[5] == pytest.approx(math.radians(2), abs=1e-9)


def test_vehicle_damping_opposes_the_velocity():
    """The K_vd extension of Eq. 48 is a damper: its wrench does negative work on nu."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        eta = np.concatenate([rng.normal(size=3), rng.uniform(-0.5, 0.5, 3)])
        nu = rng.normal(size=6)
        tau_v = vehicle_wrench(eta, eta, np.zeros(6), nu, np.full(6, 50.0))
        assert tau_v @ nu < 0.0
