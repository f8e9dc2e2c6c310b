"""The compiled core (``uvmsd.model._core``, ``cpp/``) against the independent reference model
(``tests/reference_model.py``: numpy, no Pinocchio) and its real-time contract.

Tolerance: model and reference evaluate the same closed forms in double precision in different
orders; they agree to ~1e-14 relative, so 1e-10 leaves room for round-off on every random plant
(hydrodynamics on every body, with and without current, 4-7 links) while any modelling mistake
shows as O(1). The contract: a non-finite input to any entry point gives its flagged output
(``False`` and NaN results, or the plant's state kept), never an exception.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.actuators import JointFriction
from sim.plant import Plant
from tests.plants import random_plant
from tests.reference_model import Reference
from uvmsd.model import (
    ModelData,
    _core,
    build_model,
    configuration,
    dynamics,
    evaluate,
    factorize,
    forward_dynamics,
    solve_M,
)

RTOL = 1e-10
CASES = [(seed, n) for seed, n in zip((3, 17, 29, 41), (4, 5, 6, 7), strict=True)]


def close(a, b, rtol=RTOL):
    a, b = np.asarray(a, float), np.asarray(b, float)
    err, ref = np.abs(a - b).max(initial=0.0), max(np.abs(b).max(initial=0.0), 1e-300)
    assert err <= rtol * ref, f"max error {err:.3g} > {rtol:g} * {ref:.3g}"


def states(model, rng, count):
    for _ in range(count):
        position, attitude = rng.uniform(-5, 5, 3), rng.uniform(-1.2, 1.2, 3)
        attitude[2] *= 2.5  # yaw in +-3 rad
        eta = np.concatenate([position, attitude])
        q = rng.uniform(-3.0, 3.0, model.n)
        mu = np.concatenate([rng.normal(0.0, 0.5, 6), rng.normal(0.0, 1.0, model.n)])
        yield eta, q, mu


@pytest.mark.parametrize("current", [False, True], ids=["still", "current"])
@pytest.mark.parametrize(("seed", "n"), CASES)
def test_compiled_model_matches_the_reference(seed, n, current):
    plant = random_plant(seed, n, current=current)
    model, ref = build_model(plant), Reference(plant)
    assert len(model.hydro_frames) == n + 1  # hydrodynamics on every body
    data = ModelData(model)
    rng = np.random.default_rng(seed)
    for eta, q, mu in states(model, rng, 4):
        evaluate(model, data, configuration(eta, q), mu)
        assert data.ok
        M, h = ref.mass_matrix(q), ref.h(eta, q, mu)
        close(data.M, M)
        close(data.h, h)
        close(data.g, ref.g(eta, q))
        p_e, R_e, J_e = ref.tool(eta, q)
        close(data.p_e, p_e)
        close(data.R_e, R_e)
        close(data.J_e, J_e)
        # Eq. 53 from the reference's M and h
        M11, M12 = M[:6, :6], M[:6, 6:]
        close(data.M_star, M[6:, 6:] - M12.T @ np.linalg.solve(M11, M12), rtol=1e-9)
        close(data.h_star, h[6:] - M12.T @ np.linalg.solve(M11, h[:6]), rtol=1e-9)
        # forward dynamics with the implicit joint diagonal K
        tau, K = 10.0 * rng.normal(size=model.nv), rng.uniform(0.0, 2.0, n)
        MK = M.copy()
        MK[6:, 6:] += np.diag(K)
        expected = np.linalg.solve(MK, tau - h)
        close(forward_dynamics(model, ModelData(model), configuration(eta, q), mu, tau, K),
              expected, rtol=1e-9)


def test_views_are_the_core_memory_and_have_no_stale_state():
    model = build_model(random_plant(5, 6, current=True))
    data = ModelData(model)
    for name in ("M", "h", "M11", "M12", "M22", "h1", "h2"):
        assert np.shares_memory(getattr(data, name), data.core.Mh)
    assert np.shares_memory(data.M_star, data.core.star)
    rng = np.random.default_rng(0)
    (eta, q, mu), (eta2, q2, mu2) = states(model, rng, 2)
    evaluate(model, data, configuration(eta, q), mu)
    evaluate(model, data, np.full(model.nq, np.nan), mu)  # a NaN in between
    evaluate(model, data, configuration(eta2, q2), mu2)
    fresh = evaluate(model, ModelData(model), configuration(eta2, q2), mu2)
    for name in ("M", "h", "g", "J_e", "Jdot_mu_e", "p_e", "R_e", "M_star", "h_star", "p_B"):
        np.testing.assert_array_equal(getattr(data, name), getattr(fresh, name))
    # the compatibility Pinocchio data follows the last evaluation
    np.testing.assert_allclose(data.pin.oMi[1].rotation, data.R_B, atol=1e-15)


def nan_inputs(model):
    rng = np.random.default_rng(1)
    eta, q, mu = next(states(model, rng, 1))
    qpin = configuration(eta, q)
    for k in (0, 4, model.nq - 1):
        bad = qpin.copy()
        bad[k] = np.nan
        yield bad, mu
    for value in (np.nan, np.inf):
        bad = mu.copy()
        bad[-1] = value
        yield qpin, bad


def test_nan_gives_the_flagged_output_of_every_entry_point():
    model = build_model(random_plant(7, 6, current=True))
    data = ModelData(model)
    tau = np.ones(model.nv)
    for qpin, mu in nan_inputs(model):
        for fn in (evaluate, dynamics):
            assert fn(model, data, qpin, mu) is data
            assert not data.ok
            for name in ("M", "h", "g", "J_e", "Jdot_mu_e", "p_e", "R_e", "M_star", "h_star"):
                assert np.isnan(getattr(data, name)).all(), name
        out = forward_dynamics(model, data, qpin, mu, tau)
        assert np.isnan(out).all()
    # good state, bad tau / K / rhs
    rng = np.random.default_rng(2)
    eta, q, mu = next(states(model, rng, 1))
    qpin = configuration(eta, q)
    assert np.isnan(forward_dynamics(model, data, qpin, mu, np.full(model.nv, np.nan))).all()
    assert np.isnan(forward_dynamics(model, data, qpin, mu, tau, np.full(model.n, np.inf))).all()
    dynamics(model, data, qpin, mu)
    assert data.ok
    factorize(model, data, np.full(model.n, np.nan))
    assert not data.core.factored
    factorize(model, data)
    assert np.isnan(solve_M(model, data, np.full(model.nv, np.nan))).all()
    assert np.isfinite(solve_M(model, data, tau)).all()
    # wrong sizes are flagged too (no exception once the types are right)
    assert not _core.evaluate(model.core, data.core, qpin[:-1], mu)
    assert not _core.forward_dynamics(model.core, data.core, qpin, mu, tau[:-1], np.zeros(0),
                                      np.empty(model.nv))


@pytest.mark.parametrize("friction", [False, True])
def test_plant_step_with_nan_keeps_the_state(friction):
    model = build_model(random_plant(9, 5))
    f = JointFriction(np.full(5, 0.3), np.full(5, 0.2), 0.01) if friction else None
    plant = Plant(model, 1e-3, friction=f)
    plant.reset(np.zeros(6), np.zeros(5), qdot=np.full(5, 0.5))
    plant.step(np.ones(5))
    q, mu = plant.qpin.copy(), plant.mu.copy()
    for bad in (np.nan, np.inf):
        plant.step(np.full(5, bad))
        plant.step(tau_ext=np.array([0, 0, bad, 0, 0, 0]))
        np.testing.assert_array_equal(plant.qpin, q)
        np.testing.assert_array_equal(plant.mu, mu)
    plant.step(np.ones(5))
    assert np.isfinite(plant.qpin).all() and np.isfinite(plant.mu).all()


def _run(model, dt, integrator, friction, seconds=0.5):
    plant = Plant(model, dt, integrator, friction=friction)
    rng = np.random.default_rng(3)
    q0, qdot0 = rng.uniform(-1, 1, 6), rng.normal(0, 0.5, 6)
    plant.reset(np.array([0, 0, 0, 0.1, -0.1, 0.2]), q0, 0.1 * np.ones(6), qdot0)
    for k in range(int(round(seconds / dt))):
        plant.step(np.sin(5.0 * k * dt + np.arange(6)))
    return plant.mu.copy()


def test_compiled_verlet_with_friction_converges_to_rk4():
    """The compiled Verlet (friction linearly implicit, first order in the friction) converges
    to the Python RK4 reference (friction explicit) on a random plant with current and joint
    friction: halving the step about halves the error (measured: 0.48x)."""
    model = build_model(random_plant(13, 6, current=True))
    f = JointFriction(np.full(6, 0.5), np.full(6, 0.3), 0.05)
    reference = _run(model, 2.5e-4, "rk4", f)
    e1 = np.abs(_run(model, 1e-3, "verlet", f) - reference).max()
    e2 = np.abs(_run(model, 5e-4, "verlet", f) - reference).max()
    assert e2 < 0.6 * e1 and e2 < 1e-3, (e1, e2)


def test_hydro_jacobians_are_those_of_the_last_evaluation():
    """``data.J_hydro`` (computed on demand, not per tick) is each CB frame's LOCAL Jacobian at
    the state of the last evaluation, whichever entry point made it, and NaN after a failed one
    or before any."""
    import pinocchio as pin

    model = build_model(random_plant(29, 6, current=True))
    data = ModelData(model)
    assert np.isnan(data.J_hydro).all()  # no evaluation to take them from
    rng = np.random.default_rng(4)
    for call in (evaluate, dynamics, lambda m, d, qp, mu: forward_dynamics(m, d, qp, mu, mu)):
        eta, q, mu = next(states(model, rng, 1))
        qpin = configuration(eta, q)
        call(model, data, qpin, mu)
        want = model.rigid.createData()
        pin.computeJointJacobians(model.rigid, want, qpin)
        for k, frame in enumerate(model.hydro_frames):
            if frame < 0:  # the vehicle's CB: the free-flyer's twist moved to the CB
                cb = pin.SE3(np.eye(3), np.asarray(model.plant.vehicle.center_of_buoyancy, float))
                J = np.c_[cb.inverse().action, np.zeros((6, model.n))]
            else:
                J = pin.getFrameJacobian(model.rigid, want, frame, pin.LOCAL)
            close(data.J_hydro[6 * k : 6 * k + 6], J, rtol=1e-12)
    evaluate(model, data, np.full(model.nq, np.nan), mu)
    assert np.isnan(data.J_hydro).all()
