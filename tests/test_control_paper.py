"""The paper's slow task checked by physics (issue 12): Eq. 57 on the matrix that carries
``u_slow`` to the vehicle against a finite-difference map ``u -> nu_dot`` of the forward
dynamics, Eq. 64 on a DOF subset solved as accelerations, the authority gate's hysteresis,
the paper's printed Eqs. 55 and 64-65 (they damp), Eq. 66's gain relation and the reaction
feed-forward."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.reference_laws import (
    AuthorityGate,
    generalized_jacobian,
    h1_to_cancel,
    slow_authority,
    vehicle_damping_reference,
    vehicle_error,
)
from tests.test_control import _evaluate
from uvmsd.config import load_config
from uvmsd.control import StateEstimate, ToolReference, make_controller
from uvmsd.control.settings import ControlSettings as Settings
from uvmsd.model import ModelData, build_model, evaluate, forward_dynamics
from uvmsd.model.kinematics import J_v, J_v_dot, J_v_inv

ROOT = Path(__file__).resolve().parents[1]
Q_NOMINAL = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])
ALWAYS_ON = {"u_slow_gate_on": 0.0, "u_slow_gate_off": 0.0}


def ControlSettings(**kwargs) -> Settings:
    """No friction feed-forward: the plants here (``forward_dynamics``) have no friction."""
    return Settings(**{"friction_coulomb": 0.0, "friction_viscous": 0.0, **kwargs})


@pytest.fixture(scope="module")
def model():
    return build_model(load_config(ROOT / "config" / "odin.yaml").plant)


def _state(model, rng, nu_scale=0.1):
    eta = np.concatenate([rng.normal(0, 1, 3), rng.uniform(-0.3, 0.3, 3)])
    q = Q_NOMINAL + rng.normal(0, 0.1, model.n)
    return StateEstimate(eta, rng.normal(0, nu_scale, 6), q, rng.normal(0, 0.3, model.n))


def _nu_dot(model, data, qpin, mu, u, tau_v=None):
    """The vehicle acceleration of the full forward dynamics under ``tau_m = M* u + h*``
    (Eq. 54, passive vehicle unless ``tau_v``)."""
    tau_v = np.zeros(6) if tau_v is None else tau_v
    h_star = data.h_star + data.M11_inv_M12.T @ tau_v
    tau = np.concatenate([tau_v, data.M_star @ u + h_star])
    return forward_dynamics(model, ModelData(model), qpin, mu, tau)[:6]


def _lever(data, est):
    return max(float(np.linalg.norm(data.p_e - est.eta[:3])), 0.1)


def _run(c, est, data, ref=None):
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy()) if ref is None else ref
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    return c.update_fast(0.0, est, ref, data)


# ------------------------------------------------------------------------ Eq. 57


@pytest.mark.parametrize("task", ["pose", "position"])
def test_eq57_margin_is_that_of_the_finite_difference_map(model, task):
    """The controller's margin is the smallest singular value of d nu_dot / d u_slow on the
    damped rows (angular rows times the tool lever), found here by central differences of the
    forward dynamics with ``u_slow`` passed through the task's null space."""
    rng = np.random.default_rng(1)
    dofs = (0, 1, 2)
    for _ in range(3):
        est = _state(model, rng)
        data, qpin, mu = _evaluate(model, est)
        c = make_controller("two_time_scale", model, ControlSettings(task=task, damp_dofs=dofs))
        _run(c, est, data)
        n = model.n
        N = np.eye(n)
        if task == "position":
            J = generalized_jacobian(data)[:3]
            N = N - np.linalg.pinv(J) @ J
        u0 = rng.normal(0, 1, n)
        G = np.zeros((6, n))
        eps = 1e-4
        for j in range(n):
            du = N[:, j] * eps
            G[:, j] = (_nu_dot(model, data, qpin, mu, u0 + du)
                       - _nu_dot(model, data, qpin, mu, u0 - du)) / (2 * eps)
        A_fd = G[list(dofs)]
        s_fd = np.linalg.svd(A_fd, compute_uv=False)[len(dofs) - 1]
        assert c.coupling.sigma_min == pytest.approx(s_fd, rel=1e-5, abs=1e-9)
        np.testing.assert_allclose(
            -A_fd, slow_authority(data, dofs, _lever(data, est), None if task == "pose" else N),
            atol=1e-7)
        if task == "position":
            # u_slow passes through the null space: almost no authority left, so not controllable
            # (the old check on M12[dofs] said controllable here)
            assert s_fd < 1e-3 and not c.controllable


def test_eq57_margin_is_unit_consistent(model):
    """Angular rows carry the tool lever: a rotation row's singular value is the tool's
    acceleration (m/s^2) per rad/s^2 it buys, the same unit as the linear rows."""
    est = StateEstimate(np.zeros(6), np.zeros(6), Q_NOMINAL, np.zeros(6))
    data, _, _ = _evaluate(model, est)
    A1 = slow_authority(data, (4,), 1.0)
    A2 = slow_authority(data, (4,), 2.0)
    np.testing.assert_allclose(A2, 2.0 * A1)
    np.testing.assert_allclose(slow_authority(data, (0,), 2.0), slow_authority(data, (0,), 1.0))


# ------------------------------------------------------------------------ Eq. 64 on a subset


@pytest.mark.parametrize("dofs", [("u", "v", "w"), ("u", "w", "q"), ("u", "v", "w", "p", "q", "r")])
def test_subset_u_slow_hits_nu_dot_ref_on_damped_rows(model, dofs):
    """Eq. 64 solved as accelerations: with the whole ``h1`` cancelled and Eq. 58 undamped, the
    forward dynamics under ``tau_m = M* u_slow + h*`` give ``nu_dot = nu_dot_ref`` on the damped
    rows to 1e-9 (the force rows ``(M11 nu_dot)[dofs]`` of the old law missed them)."""
    rng = np.random.default_rng(2)
    s = ControlSettings(damp_dofs=dofs, u_slow_limit=1e9, u_slow_static=True, u_slow_drag=True,
                        coupling_threshold=1e-9, K_d=(3.0,) * 6, **ALWAYS_ON)
    c = make_controller("two_time_scale", model, s)
    rows = list(c.dofs)
    for _ in range(4):
        est = _state(model, rng, nu_scale=0.2)
        data, qpin, mu = _evaluate(model, est)
        c.reset(est, ToolReference())
        c.update_slow(0.0, est, data)
        assert c.u_slow_active and not c.u_slow_saturated
        nu_dot = _nu_dot(model, data, qpin, mu, c.u_slow)
        nu_dot_ref = vehicle_damping_reference(est.eta, est.nu, c.K_d)
        np.testing.assert_allclose(nu_dot[rows], nu_dot_ref[rows], atol=1e-9)


# ------------------------------------------------------------------------ the gate


def test_gate_hysteresis():
    gate = AuthorityGate(on=0.05, off=0.04)
    margins = [0.03, 0.045, 0.05, 0.045, 0.041, 0.039, 0.045, 0.049, 0.06]
    states = []
    for m in margins:
        gate.update(m)
        states.append(gate.active)
    assert states == [False, False, True, True, True, False, False, False, True]
    assert gate.events == 3
    gate.reset()
    assert not gate.active and gate.events == 0
    with pytest.raises(ValueError, match="u_slow_gate_off"):
        ControlSettings(u_slow_gate_on=0.01, u_slow_gate_off=0.02)


def test_the_compiled_gate_has_the_hysteresis(model):
    """The controller's own gate (not the reference's): with ``off`` between the lowest and the
    middle margin of three states and ``on`` between the middle and the highest, the margins
    high, middle, low, middle, high switch u_slow on, keep it on, off, keep it off, on again:
    3 switches (without the hysteresis the first middle margin switched it off)."""
    rng = np.random.default_rng(8)
    probe = make_controller("two_time_scale", model, ControlSettings(**ALWAYS_ON))
    states = []
    for _ in range(12):
        est = _state(model, rng)
        data, _, _ = _evaluate(model, est)
        probe.update_slow(0.0, est, data)
        states.append((probe.coupling.sigma_min, est, data))
    states.sort(key=lambda x: x[0])
    low, middle, high = states[0], states[len(states) // 2], states[-1]
    assert low[0] < middle[0] < high[0]
    c = make_controller("two_time_scale", model, ControlSettings(
        u_slow_gate_on=0.5 * (middle[0] + high[0]), u_slow_gate_off=0.5 * (low[0] + middle[0])))
    active = []
    for i, (_, est, data) in enumerate((high, middle, low, middle, high)):
        c.update_slow(0.1 * i, est, data)
        active.append(c.u_slow_active)
    assert active == [True, True, False, False, True]
    assert c.gate.events == 3


def test_gate_keeps_u_slow_off_on_odin_and_reports_it(model):
    """ODIN + Bravo: the arm's authority over the vehicle (~0.003 m/rad) is below the default
    gate, so ``two_time_scale`` is ``no_damping`` there; forced on, u_slow acts."""
    rng = np.random.default_rng(3)
    est = _state(model, rng, nu_scale=0.2)
    data, _, _ = _evaluate(model, est)
    c = make_controller("two_time_scale", model, ControlSettings())
    out = _run(c, est, data)
    assert not out.u_slow_active and not c.u_slow.any() and c.gate.events == 0
    assert c.coupling.sigma_min < c.settings.u_slow_gate_off
    nd = make_controller("no_damping", model, ControlSettings())
    np.testing.assert_array_equal(out.tau_m, _run(nd, est, data).tau_m)
    on = make_controller("two_time_scale", model, ControlSettings(**ALWAYS_ON))
    out_on = _run(on, est, data)
    assert out_on.u_slow_active and on.u_slow.any() and on.gate.events == 1 and on.gate_changed


# ------------------------------------------------------------------------ the printed law


def test_printed_eqs_55_64_65_damp(model):
    """The paper's law as printed, ``u = M12# {M11 J_v^-1 ((eta_ddot)_ref + J_v_dot nu) - h1}``
    with ``(eta_ddot)_ref = K_d eta_dot`` and Eq. 58's ``M12# = M12^T (M12 M12^T)^-1``, put
    into Eq. 55 (the forward dynamics under Eq. 54) gives ``eta_ddot = -K_d eta_dot``: it damps.
    The code's law (three signs flipped) is the same input."""
    rng = np.random.default_rng(4)
    K_d = np.array([1.0, 2.0, 3.0, 0.5, 1.5, 2.5])
    s = ControlSettings(damp_dofs=("u", "v", "w", "p", "q", "r"), K_d=tuple(K_d),
                        u_slow_limit=1e9, u_slow_static=True, u_slow_drag=True,
                        coupling_threshold=1e-9, **ALWAYS_ON)
    c = make_controller("two_time_scale", model, s)
    for _ in range(3):
        est = _state(model, rng, nu_scale=0.2)
        data, qpin, mu = _evaluate(model, est)
        eta, nu = est.eta, est.nu
        eta_dot = J_v(eta) @ nu
        M12 = data.M12
        M12_pinv = M12.T @ np.linalg.inv(M12 @ M12.T)  # Eq. 58
        u = M12_pinv @ (data.M11 @ J_v_inv(eta) @ (K_d * eta_dot + J_v_dot(eta, nu) @ nu)
                        - data.h1)  # Eqs. 64-65 as printed
        nu_dot = _nu_dot(model, data, qpin, mu, u)
        eta_ddot = J_v(eta) @ nu_dot + J_v_dot(eta, nu) @ nu
        np.testing.assert_allclose(eta_ddot, -K_d * eta_dot, atol=1e-8)
        c.reset(est, ToolReference())
        c.update_slow(0.0, est, data)
        np.testing.assert_allclose(c.u_slow, u, rtol=1e-7, atol=1e-9)


# ------------------------------------------------------------------------ Eq. 66, feed-forward


def test_eq66_gain_relation(model):
    """``K_p`` gives Eq. 48 the paper's gain ``J_v^-1 K_v = M11 J_v^-1 K_p``: with ``u = 0`` and
    ``h1`` aside, the vehicle's acceleration is ``eta_ddot = -K_p e`` (Eq. 66's spring)."""
    K_p = np.array([1.0, 2.0, 0.5, 0.3, 0.2, 0.1])
    s = ControlSettings(K_p=tuple(K_p), eta_d_source="setpoint", eta_d=(0.1, -0.2, 0.3, 0, 0, 0.1))
    c = make_controller("two_time_scale", model, s)
    est = StateEstimate(np.array([0.3, 0.1, 0.2, 0.05, -0.05, 0.2]), np.zeros(6), Q_NOMINAL,
                        np.zeros(6))
    data, _, _ = _evaluate(model, est)
    out = _run(c, est, data)
    e = vehicle_error(est.eta, np.array(s.eta_d))
    nu_dot = np.linalg.solve(data.M11, out.tau_v)  # the P controller's part of Eq. 55
    np.testing.assert_allclose(J_v(est.eta) @ nu_dot, -K_p * e, atol=1e-12)
    with pytest.raises(ValueError, match="K_p"):
        ControlSettings(K_p=(1.0,) * 6, K_v=(1.0,) * 6)
    assert not ControlSettings(reaction_feedforward=True).passive


def test_reaction_feedforward_sends_the_arms_reaction(model):
    """With the feed-forward on (no lead, no lag) ``tau_v`` is ``M12 u + h1'`` (Eq. 46's
    vehicle rows without the hull's drag and statics): Eq. 55 then leaves the vehicle only its
    own terms, ``M11 nu_dot = -(g1 + D_v nu) - M12 (q_ddot - u)``."""
    rng = np.random.default_rng(6)
    est = _state(model, rng, nu_scale=0.05)
    data, qpin, mu = _evaluate(model, est)
    c = make_controller("no_damping", model,
                        ControlSettings(reaction_feedforward=True, reaction_delay=0.0))
    out = _run(c, est, data)
    h1p = h1_to_cancel(model, data, est.nu, False, False)
    np.testing.assert_allclose(out.tau_v, data.M12 @ out.u + h1p, atol=1e-9)
    tau = np.concatenate([out.tau_v, out.tau_m])
    mu_dot = forward_dynamics(model, ModelData(model), qpin, mu, tau)
    own = data.h1 - h1p
    np.testing.assert_allclose(
        data.M11 @ mu_dot[:6], -own - data.M12 @ (mu_dot[6:] - out.u), atol=1e-9)
    stale = StateEstimate(est.eta, est.nu, est.q, est.qdot, vehicle_age=float("inf"))
    out_stale = _run(c, stale, data)
    assert not out_stale.tau_v.any()  # no vehicle message yet: nothing is fed forward


def test_the_reaction_feedforward_keeps_the_start_attitude_and_the_start_posture_as_zero(model):
    """The static part fed forward is the change of ``sigma_m`` at rest since the first slow
    tick, both evaluated at the attitude of that tick: a later tilt with the arm where it was
    changes nothing; a new posture changes it by ``sigma_m(eta_0, q) - sigma_m(eta_0, q_0)``.
    Each slow tick gets the model evaluated at its own moving state, as in a run: the water's
    forces on the moving arm are no part of the static change."""
    from uvmsd.model import configuration
    from uvmsd.model.terms import sigma_m

    rng = np.random.default_rng(8)
    est = _state(model, rng, nu_scale=0.05)
    data = _evaluate(model, est)[0]
    c = make_controller("no_damping", model, Settings(reaction_feedforward=True,
                                                      reaction_delay=0.0))
    _run(c, est, data)
    np.testing.assert_array_equal(c.core.static_change, np.zeros(6))
    tilted = StateEstimate(est.eta + np.array([0.3, 0, 0, 0.2, -0.15, 0.4]), est.nu, est.q,
                           est.qdot)
    c.update_slow(0.02, tilted, _evaluate(model, tilted)[0])
    np.testing.assert_allclose(c.core.static_change, np.zeros(6), atol=1e-12)
    q1 = est.q + np.array([0.3, -0.2, 0.25, 0.0, 0.1, 0.0])
    moved = StateEstimate(tilted.eta, 2.0 * est.nu, q1, -est.qdot)
    c.update_slow(0.04, moved, _evaluate(model, moved)[0])
    zero, work = np.zeros(model.nv), ModelData(model)

    def at_rest(q: np.ndarray) -> np.ndarray:
        qpin = configuration(est.eta, q)
        evaluate(model, work, qpin, zero)  # sigma_m reads the CB Jacobians of the evaluation
        return sigma_m(model, work, qpin, zero, zero)

    want = at_rest(q1) - at_rest(est.q)
    assert np.abs(want).max() > 0.1  # N, N m: the arm's weight moved
    np.testing.assert_allclose(c.core.static_change, want, atol=1e-12)
    off = make_controller("no_damping", model, Settings(K_v=(40.0,) * 6))  # no feed-forward:
    _run(off, est, data)  # its Newton-Euler pass is not run at all
    off.update_slow(0.02, moved, data)
    np.testing.assert_array_equal(off.core.static_change, np.zeros(6))


# ------------------------------------------------------------------------ the damping map's plants


def test_damping_map_plants_and_manual_control_path():
    """The synthetic plants have the asked arm ratio and stay neutral in water; the modelled
    MANUAL_CONTROL path samples at its rate and delivers after its lag."""
    from uvmsd.backend import Command
    from uvmsd.bench.damping_map import ManualControlPath, arm_ratio, plant_for_ratio

    plant = load_config(ROOT / "config" / "odin.yaml").plant
    rho = plant.environment.water_density

    def net_weight(p):
        bodies = [p.vehicle, *p.manipulator.links]
        return sum(b.mass - rho * b.volume for b in bodies)

    for ratio in (0.1, 0.6):
        scaled = plant_for_ratio(plant, ratio)
        assert arm_ratio(scaled) == pytest.approx(ratio)
        assert net_weight(scaled) == pytest.approx(net_weight(plant), abs=1e-9)
    path = ManualControlPath(rate_hz=25.0, lag=0.05)
    sent = []
    for i in range(100):  # 500 Hz ticks; the wrench is the tick's time
        t = i * 0.002
        sent.append(path(t, Command(np.zeros(6), np.full(6, t))).tau_v[0])
    sent = np.array(sent)
    assert not sent[:25].any()  # nothing arrives before the lag
    # what arrives at t is the sample taken at the last 40 ms boundary at or before t - 50 ms
    t = np.arange(100) * 0.002
    expected = np.where(t >= 0.05 - 1e-9, np.floor((t - 0.05 + 1e-9) / 0.04) * 0.04, 0.0)
    np.testing.assert_allclose(sent, expected, atol=1e-9)
