"""The compiled controller (cpp/control.cpp, cpp/laws.cpp, cpp/estimator.cpp, cpp/step.cpp)
against the independent numpy formulas of ``tests/reference_laws.py``; a NaN into each compiled
entry point gives the flagged output, never an exception or a torque beyond the limits; the
torque clamp over the compiled path; the one-call tick equals the tick in pieces."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from tests import reference_laws as ref_laws
from uvmsd.backend import JointMeasurement, Measurements, VehicleMeasurement
from uvmsd.control import StateEstimate, ToolReference, make_controller
from uvmsd.control.estimator import VehicleEstimator
from uvmsd.control.laws import TaskIntegral, limits, tool_acceleration_ref, vehicle_wrench
from uvmsd.control.linalg import TaskInverse, so3_log
from uvmsd.control.settings import ControlSettings
from uvmsd.control.step import ControlStep
from uvmsd.model import ModelData, _core, configuration, evaluate
from uvmsd.model.kinematics import J_v

Q_NOMINAL = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])  # a well-conditioned Bravo posture
ALWAYS_ON = {"u_slow_gate_on": 0.0, "u_slow_gate_off": 0.0}


def _state(model, rng, nu_scale=0.1):
    eta = np.concatenate([rng.normal(0, 1, 3), rng.uniform(-0.3, 0.3, 3)])
    return StateEstimate(eta=eta, nu=rng.normal(0, nu_scale, 6),
                         q=Q_NOMINAL[: model.n] + rng.normal(0, 0.1, model.n),
                         qdot=rng.normal(0, 0.3, model.n))


def _evaluate(model, est):
    return evaluate(model, ModelData(model), configuration(est.eta, est.q),
                    np.concatenate([est.nu, est.qdot]))


def _reference(data, rng):
    R = pin.exp3(rng.normal(0, 0.05, 3)) @ data.R_e
    return ToolReference(p=data.p_e + rng.normal(0, 0.02, 3), R=R, v=rng.normal(0, 0.05, 3),
                         w=rng.normal(0, 0.05, 3), a=rng.normal(0, 0.2, 3),
                         alpha=rng.normal(0, 0.2, 3))


def _numpy_tick(model, s, data, est, ref):
    """The first tick of the two-time-scale law (reset, slow, fast at t = 0) in numpy."""
    n, k = model.n, 6 if s.task == "pose" else 3
    eta_d = np.array(s.eta_d, float)
    K = lambda g: np.array(g, float)  # noqa: E731
    tau_v = ref_laws.vehicle_wrench(est.eta, eta_d, K(s.K_v), est.nu, K(s.K_vd))
    J = ref_laws.generalized_jacobian(data)[:k] if s.u_fast_law == "free_floating" \
        else data.J_e[:k, 6:]
    s_min = np.linalg.svd(J, compute_uv=False)[-1]
    ratio = min(s_min / s.singular_threshold, 1.0)
    lam2 = max(s.damping**2 * (1 - ratio**2), 1e-12)
    J_pinv = J.T @ np.linalg.inv(J @ J.T + lam2 * np.eye(k))
    M11_inv_tau_v = np.linalg.solve(data.M11, tau_v)
    # the slow tick: Eqs. 64-65 on the damped DOF through the null space
    dofs = s.damp_indices(n)
    N = np.eye(n) - J_pinv @ J if k < n else None
    lever = max(float(np.linalg.norm(data.p_e - est.eta[:3])), 0.1)
    A = ref_laws.slow_authority(data, dofs, lever, N)
    nu_dot_ref = ref_laws.vehicle_damping_reference(est.eta, est.nu, K(s.K_d))
    h1_part = ref_laws.h1_to_cancel(model, data, est.nu, s.u_slow_static, s.u_slow_drag)
    u_slow = ref_laws.slow_input(data, A, nu_dot_ref, h1_part, dofs, lever, s.coupling_threshold)
    norm = np.linalg.norm(u_slow)
    if norm > s.u_slow_limit:
        u_slow *= s.u_slow_limit / norm
    # the fast tick: Eqs. 61-62, 52-53
    mu = np.concatenate([est.nu, est.qdot])
    a_ref = ref_laws.tool_acceleration_ref(ref.p, ref.R, ref.v, ref.w, ref.a, ref.alpha, data.p_e,
                                           data.R_e, data.J_e @ mu, K(s.K_P), K(s.K_D))
    if s.u_fast_law == "free_floating":
        bias = ref_laws.free_floating_bias(data, M11_inv_tau_v)
    else:
        bias = data.Jdot_mu_e + data.J_e[:, :6] @ ref_laws.nu_dot_eq51(data, np.zeros(n),
                                                                      M11_inv_tau_v)
    u_null = ref_laws.posture_acceleration(est.q, est.qdot, est.q, s.posture_K, s.posture_D) \
        if k < n else np.zeros(n)
    u_fast = J_pinv @ (a_ref[:k] - bias[:k] - J @ u_null) + u_null
    if k < n:
        u_slow = u_slow - J_pinv @ (J @ u_slow)
    b = data.h_star + data.M11_inv_M12.T @ tau_v
    lo, hi = ref_laws.joint_acceleration_bounds(est.q, est.qdot, model.q_min, model.q_max,
                                                model.qdot_max, s.joint_position_margin,
                                                s.joint_limit_time)
    u = np.clip(u_fast + u_slow, lo, hi)
    v = est.qdot + s.friction_lookahead * u
    b = b + s.friction_viscous * v + s.friction_coulomb * np.tanh(v / s.friction_velocity)
    return np.clip(data.M_star @ u + b, -model.tau_max, model.tau_max), u_fast, tau_v


@pytest.mark.parametrize("law", ["free_floating", "paper"])
@pytest.mark.parametrize("task", ["pose", "position"])
def test_compiled_law_is_the_numpy_law(model, law, task):
    """tau_m, u_fast and tau_v of the compiled first tick equal the numpy formulas (Eq. 48
    with K_vd, Eqs. 52-65 on the DOF subset, the soft limits, the clamp). Measured relative
    differences: tau_v 1e-16, u_fast 5e-13, tau_m 3e-14."""
    rng = np.random.default_rng(11)
    for _ in range(8):
        s = ControlSettings(u_fast_law=law, task=task, K_v=(50.0,) * 6, K_vd=(20.0,) * 6,
                            eta_d_source="setpoint", eta_d=tuple(rng.normal(0, 0.1, 6)),
                            u_slow_limit=0.5, **ALWAYS_ON)
        est = _state(model, rng)
        data = _evaluate(model, est)
        ref = _reference(data, rng)
        c = make_controller("two_time_scale", model, s)
        c.reset(est, ref)
        c.update_slow(0.0, est, data)
        out = c.update_fast(0.0, est, ref, data)
        tau_m, u_fast, tau_v = _numpy_tick(model, s, data, est, ref)
        assert not out.fault
        np.testing.assert_allclose(out.tau_v, tau_v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out.u_fast, u_fast, rtol=2e-12, atol=1e-10)
        np.testing.assert_allclose(out.tau_m, tau_m, rtol=1e-12, atol=1e-10)


def test_compiled_pieces_are_the_numpy_pieces(model):
    """Eq. 48 with Eq. 66's K_p, Eq. 62 with its integral, the damped inverse and the SO(3) log
    of the compiled core against numpy."""
    rng = np.random.default_rng(5)
    est = _state(model, rng)
    data = _evaluate(model, est)
    eta_d, K = rng.normal(0, 0.2, 6), np.full(6, 3.0)
    np.testing.assert_allclose(
        vehicle_wrench(est.eta, eta_d, est.nu, K, K, np.zeros(6)),
        ref_laws.vehicle_wrench(est.eta, eta_d, K, est.nu, K), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        vehicle_wrench(est.eta, eta_d, est.nu, K, K, K, data.M11),
        ref_laws.vehicle_wrench_eq66(est.eta, eta_d, K, data.M11)
        + ref_laws.vehicle_wrench(est.eta, eta_d, np.zeros(6), est.nu, K), rtol=1e-12, atol=1e-12)
    r = _reference(data, rng)
    args = (r.p, r.R, r.v, r.w, r.a, r.alpha, data.p_e, data.R_e, rng.normal(0, 1, 6), K, K)
    integral, ref_integral = TaskIntegral(K, 0.05), ref_laws.TaskIntegral(K, 0.05)
    for _ in range(3):
        np.testing.assert_allclose(tool_acceleration_ref(*args, integral, 0.01),
                                   ref_laws.tool_acceleration_ref(*args, ref_integral, 0.01),
                                   rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(integral.e_int, ref_integral.e_int, rtol=1e-12)
    A = rng.normal(0, 1, (3, 6))
    A[2] = A[1] + 1e-3 * rng.normal(0, 1, 6)  # nearly rank-deficient: damped
    inverse = TaskInverse(3, 6, 0.1, 0.05)
    s_min = inverse.update(A)
    # from the eigenvalues of A A^T: exact to ~1e-16 s_max^2 / s_min^2 relative (here ~1e-10)
    np.testing.assert_allclose(s_min, np.linalg.svd(A, compute_uv=False)[-1], rtol=1e-7)
    lam2 = 0.05**2 * (1 - (s_min / 0.1) ** 2)
    np.testing.assert_allclose(inverse.apply(A), A.T @ np.linalg.inv(A @ A.T + lam2 * np.eye(3)),
                               rtol=1e-9)
    for angle in (1e-8, 0.3, np.pi - 1e-6):
        phi = angle * np.array([0.6, -0.8, 0.0])
        np.testing.assert_allclose(so3_log(pin.exp3(phi)), phi, atol=1e-9)


def test_a_nan_into_each_compiled_entry_point_gives_the_flagged_output(model):
    """NaN in the estimate, the reference, the model data or a measurement: the safe output (zero
    torque, fault set and counted) or False, never an exception; the counters count it."""
    rng = np.random.default_rng(2)
    est = _state(model, rng)
    data = _evaluate(model, est)
    ref = _reference(data, rng)
    s = ControlSettings(K_v=(10.0,) * 6)
    nan_est = dataclasses.replace(est, nu=np.full(6, np.nan))
    bad_data = _evaluate(model, nan_est)
    assert not bad_data.ok
    for name in ("two_time_scale", "no_damping", "fixed_base"):
        c = make_controller(name, model, s)
        c.reset(est, ref)
        c.update_slow(0.0, nan_est, data)  # held terms zeroed, counted
        assert not c.u_slow.any() and not c.tau_v.any() and c.fault_count == 1
        cases = [(nan_est, ref, data), (est, dataclasses.replace(ref, p=np.full(3, np.nan)), data),
                 (est, ref, bad_data), (est, dataclasses.replace(ref, R=np.zeros(2)), data)]
        for i, (e, r, d) in enumerate(cases):
            out = c.update_fast(0.002 * (i + 1), e, r, d)
            assert out.fault, (name, i)
            assert not out.tau_m.any() and not out.tau_v.any()
        assert c.fault_count == 1 + len(cases) and c.last_fault
        assert not c.update_fast(0.01, est, ref, data).fault  # and it recovers
    lim = limits(model, s)
    finish = _core.Finish(model.n)
    n = model.n
    assert not finish(lim, np.full(n, np.nan), est.q, est.qdot, np.eye(n), np.zeros(n))
    assert not finish.tau_m.any()
    assert not finish(lim, np.zeros(n + 1), est.q, est.qdot, np.eye(n), np.zeros(n))  # missized
    assert np.isnan(TaskInverse(3, 6, 0.1, 0.05).update(np.full((3, 6), np.nan)))  # no hang
    assert np.isnan(so3_log(np.full((3, 3), np.nan))).all()
    assert np.isnan(vehicle_wrench(np.full(6, np.nan), np.zeros(6), np.zeros(6), np.ones(6),
                                   np.ones(6), np.zeros(6))).all()
    estimator = VehicleEstimator("model")
    bad = VehicleMeasurement(eta=np.full(6, np.nan), nu=np.zeros(6), attitude_stamp=0.0,
                             position_stamp=0.0)
    e = estimator.update(0.0, bad, est.q, est.qdot, 0.0, data, np.full(n, np.nan), np.zeros(6))
    assert estimator.rejected == 2 and np.isfinite(e.eta).all()


def test_the_compiled_soft_limits_are_the_numpy_bounds_near_both_limits(model):
    """The compiled soft joint limits (the velocity band narrowed within joint_position_margin
    of each position limit, then q_ddot bounded to reach it within joint_limit_time) against
    ``ref_laws.joint_acceleration_bounds``: inside the margin of the lower and the upper
    limit, at them and beyond them, moving either way, with the law's input far outside the
    bounds on both sides so the clip binds (the random states of the law test above seldom
    come within the margin: a sign error in the upper band passed them)."""
    s = ControlSettings(friction_coulomb=0.0, friction_viscous=0.0)
    lim, finish, n = limits(model, s), _core.Finish(model.n), model.n
    m, rng = s.joint_position_margin, np.random.default_rng(3)
    tiny_M = 1e-9 * np.eye(n)  # the torque far inside tau_max: u is the clipped input
    for limit, inward in ((model.q_min, 1.0), (model.q_max, -1.0)):
        for depth in (0.7 * m, 0.3 * m, 0.0, -0.05):  # inside the margin, at, beyond
            q = limit + inward * depth
            qdot = rng.uniform(-1.0, 1.0, n) * model.qdot_max
            lo, hi = ref_laws.joint_acceleration_bounds(q, qdot, model.q_min, model.q_max,
                                                        model.qdot_max, m, s.joint_limit_time)
            for u_in in (np.full(n, 1e4), np.full(n, -1e4)):
                assert finish(lim, u_in, q, qdot, tiny_M, np.zeros(n))
                np.testing.assert_allclose(finish.u, np.clip(u_in, lo, hi), rtol=1e-12)
                assert finish.joint_limited and not finish.torque_saturated


def _measurements(model, rng, t, eta, nu, q):
    vehicle = VehicleMeasurement(eta=eta + rng.normal(0, 1e-3, 6), nu=nu + rng.normal(0, 1e-3, 6),
                                 attitude_stamp=t - 0.01, position_stamp=t - 0.03)
    joints = JointMeasurement(q=q + rng.normal(0, 1e-3, model.n),
                              qdot=rng.normal(0, 0.1, model.n), tau=np.zeros(model.n),
                              stamp=np.full(model.n, t))
    return Measurements(t=t, vehicle=vehicle, joints=joints)


@pytest.mark.parametrize("prediction", ["constant_velocity", "model"])
def test_the_one_call_tick_is_the_tick_in_pieces(model, prediction):
    """ControlStep's one compiled call per tick gives the same estimate and command as the same
    tick run as estimate -> evaluate -> slow -> fast (the daemon's pieces), to rounding."""
    s = ControlSettings(vehicle_prediction=prediction, K_v=(20.0,) * 6, u_fast_law="paper")
    one, pieces = ControlStep(model, s), ControlStep(model, s)
    assert one._fused
    pieces._fused = False
    rng = np.random.default_rng(4)
    eta, nu = np.array([0.0, 0, 1, 0.05, -0.05, 0.3]), np.array([0.1, 0, 0, 0, 0, 0.05])
    data = _evaluate(model, StateEstimate(eta=eta, nu=nu, q=Q_NOMINAL, qdot=np.zeros(6)))
    ref = _reference(data, rng)
    for i in range(30):
        t = 0.002 * i
        meas = _measurements(model, rng, t, eta, nu, Q_NOMINAL)
        a = one(t, meas, ref, slow=i % 10 == 0)
        b = pieces(t, meas, ref, slow=i % 10 == 0)
        np.testing.assert_allclose(one.estimate.eta, pieces.estimate.eta, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.tau_m, b.tau_m, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.tau_v, b.tau_v, rtol=1e-12, atol=1e-12)
        assert not a.fault and a.saturated == b.saturated
    assert one.law.ticks == pieces.law.ticks == 30


def test_the_torque_clamp_holds_over_the_compiled_path(model):
    """Random states, references far off and stiff gains: every torque within tau_max, and when
    clamped the reported u is the model's q_ddot for the torque sent, M* u + h* + friction."""
    rng = np.random.default_rng(9)
    s = ControlSettings(K_P=(3e4,) * 6, K_D=(300.0,) * 6, friction_coulomb=0.0,
                        friction_viscous=0.0, **ALWAYS_ON)
    clamped = 0
    for _ in range(60):
        est = _state(model, rng, nu_scale=1.0)
        data = _evaluate(model, est)
        ref = _reference(data, rng)
        ref.p = ref.p + rng.normal(0, 0.5, 3)
        c = make_controller("two_time_scale", model, s)
        c.reset(est, ref)
        c.update_slow(0.0, est, data)
        out = c.update_fast(0.0, est, ref, data)
        assert np.all(np.abs(out.tau_m) <= model.tau_max)
        if out.torque_saturated:
            clamped += 1
            b = data.h_star  # a passive vehicle (K_v = 0)
            np.testing.assert_allclose(data.M_star @ out.u + b, out.tau_m, atol=1e-8)
    assert clamped > 30  # measured 60 of 60


def test_the_estimator_is_eq_1_between_messages(model):
    """constant_velocity: eta advances by J_v(eta) nu dt (Eq. 1) from the last message."""
    est = VehicleEstimator("constant_velocity", max_prediction=1.0)
    eta, nu = np.array([1.0, 2, 3, 0.1, -0.2, 0.3]), np.array([0.5, 0.1, 0, 0.01, 0.02, 0.03])
    m = VehicleMeasurement(eta=eta, nu=nu, attitude_stamp=0.0, position_stamp=0.0)
    q = np.zeros(model.n)
    est.update(0.0, m, q, q)
    e = est.update(1e-3, m, q, q)
    np.testing.assert_allclose(e.eta, eta + J_v(eta) @ nu * 1e-3, rtol=1e-12)


def test_the_daemons_compiled_checks_are_numpys():
    """``finite``, ``clamp_torque`` and ``sigma_min`` (the daemon's per-tick checks) against
    numpy: a sum that overflows counts as non-finite; non-finite torques become 0, the rest is
    clipped, a missized one gives zeros; the smallest singular value of 6 x n blocks (n = 1..9,
    strided views of a wider Jacobian as the tick passes them) to 1e-9 relative, NaN when it
    cannot be computed (an empty block or both sides beyond 6)."""
    assert _core.finite(np.ones(6)) and _core.finite(np.eye(3))
    assert _core.finite(np.zeros((6, 12))[:, 6:])  # a strided view
    for bad in (np.nan, np.inf, -np.inf):
        assert not _core.finite(np.array([0.0, bad, 1.0]))
    assert not _core.finite(np.array([1e308, 1e308]))
    tau_max, out = np.array([1.0, 2.0, 3.0, 4.0]), np.empty(4)
    assert not _core.clamp_torque(np.array([np.nan, -5.0, 2.5, np.inf]), tau_max, out)
    np.testing.assert_array_equal(out, [0.0, -2.0, 2.5, 0.0])
    assert _core.clamp_torque(np.array([0.5, -1.0, 9.0, -9.0]), tau_max, out)
    np.testing.assert_array_equal(out, [0.5, -1.0, 3.0, -4.0])
    assert not _core.clamp_torque(np.ones(3), tau_max, out) and not out.any()
    rng = np.random.default_rng(3)
    for n in range(1, 10):
        J = rng.normal(size=(6, 6 + n))
        for A in (J[:, 6:], J[:, 6:].T):
            expected = np.linalg.svd(A, compute_uv=False)[-1]
            assert abs(_core.sigma_min(A) - expected) <= 1e-9 * max(expected, 1.0), (n, A.shape)
    assert np.isnan(_core.sigma_min(np.zeros((6, 0))))
    assert np.isnan(_core.sigma_min(np.zeros((7, 7))))
    assert not _core.sigma_min(np.full((6, 6), np.nan)) >= 0.0  # NaN: "near a singularity"


def test_a_tool_moves_compiled_rotation_is_exp_and_the_angular_rates():
    """``tool_rotation`` (ToolMove.sample's one call) is ``R = exp([phi]x) R0`` by Rodrigues'
    closed form and ``(w, alpha)`` of ``angular_rates``, at random rotations down to 1e-9 rad
    (the series) and up to pi; missized outputs: False, nothing written."""
    rng = np.random.default_rng(4)
    R0 = pin.rpy.rpyToMatrix(0.3, -0.2, 0.1)
    R, w, alpha = np.empty((3, 3)), np.empty(3), np.empty(3)
    for _ in range(200):
        phi = rng.normal(size=3)
        phi *= 10 ** rng.uniform(-9, np.log10(np.pi)) / np.linalg.norm(phi)
        x = [0.0, 0.0, 0.0, *phi]
        dx = [0.0, 0.0, 0.0, *rng.normal(size=3)]
        ddx = [0.0, 0.0, 0.0, *rng.normal(size=3)]
        assert _core.tool_rotation(x, dx, ddx, R0, R, w, alpha)
        t = np.linalg.norm(phi)
        K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
        exp = np.eye(3) + np.sin(t) / t * K + (1 - np.cos(t)) / t**2 * K @ K
        np.testing.assert_allclose(R, exp @ R0, rtol=0, atol=1e-12)
        w_e, a_e = _core.angular_rates(x[3:], dx[3:], ddx[3:])
        np.testing.assert_array_equal(w, w_e)
        np.testing.assert_array_equal(alpha, a_e)
    assert not _core.tool_rotation(x, dx, ddx, R0, np.empty(8), w, alpha)
