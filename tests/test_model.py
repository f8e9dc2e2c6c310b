"""Physics tests of ``uvmsd.model`` (docs/conventions.md) on random plants.

Two kinds of check: agreement with the independent numpy implementation in
``tests/reference_model.py`` (same contract, no shared code, no Pinocchio), and structural
properties of the dynamics that hold for any correct model (symmetry, Theorem 1's
``M_dot = C + C^T``, energy balance, dissipation, finite-difference derivatives, Eq. 53).

Tolerances. Model and reference evaluate the same closed-form quantities in double precision
in different orders: they agree to ~1e-14 relative, so ``RTOL = 1e-6`` leaves ample room for
round-off while any modelling mistake (a sign, a frame, a missing term) shows as O(1).
Central finite differences with step ``EPS = 1e-6`` have truncation error ~EPS^2 and
round-off ~1e-16 / EPS ~ 1e-10 relative, so ``FD_RTOL = 1e-6`` again separates them from
errors.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from tests.plants import random_plant
from tests.reference_model import Reference, so3_log
from uvmsd.model import ModelData, build_model, configuration, evaluate, forward_dynamics, terms

RTOL = 1e-6  # model vs reference (both exact up to round-off ~1e-14)
FD_RTOL = 1e-6  # quantities vs central finite differences (error ~EPS^2 + 1e-16/EPS)
EPS = 1e-6
SEEDS = (11, 23, 37)  # three random plants, n drawn in 4..8


def close(a, b, rtol=RTOL, scale=None):
    """``max|a - b| <= rtol * max(max|b|, scale)``: a relative test on the whole array."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ref = max(np.abs(b).max(initial=0.0), scale or 0.0, 1e-300)
    err = np.abs(a - b).max(initial=0.0)
    assert err <= rtol * ref, f"max error {err:.3g} > {rtol:g} * {ref:.3g}"


def random_state(rng, n):
    """A generic state away from the Euler singularity (|pitch| < pi/2)."""
    position, attitude = rng.uniform(-5, 5, 3), rng.uniform(-1.2, 1.2, 3)
    attitude[2] *= 2.5  # yaw in +-3 rad
    eta = np.concatenate([position, attitude])
    q = rng.uniform(-3.0, 3.0, n)
    mu = np.concatenate([rng.normal(0.0, 0.5, 6), rng.normal(0.0, 1.0, n)])
    return eta, q, mu


class Case:
    """A plant, its model, fresh working memory, its reference and one evaluated state."""

    def __init__(self, plant, seed):
        self.plant = plant
        self.model = build_model(plant)
        self.data = ModelData(self.model)
        self.ref = Reference(plant)
        self.rng = np.random.default_rng(seed + 1000)
        self.n, self.nv = self.model.n, self.model.nv
        self.eta, self.q, self.mu = random_state(self.rng, self.n)
        self.mu_dot = self.rng.normal(0.0, 1.0, self.nv)
        self.qpin = configuration(self.eta, self.q)
        evaluate(self.model, self.data, self.qpin, self.mu)

    def at(self, qpin, mu=None):
        """A fresh evaluation at another configuration (same velocity unless given)."""
        data = ModelData(self.model)
        return evaluate(self.model, data, qpin, self.mu if mu is None else mu)

    def moved(self, direction, eps):
        """The configuration after moving along ``direction`` (a velocity) for time ``eps``."""
        return pin.integrate(self.model.rigid, self.qpin, eps * np.asarray(direction, float))

    def M_dot(self):
        """``dM/dt`` along the motion ``mu``, central differences."""
        plus, minus = self.at(self.moved(self.mu, EPS)), self.at(self.moved(self.mu, -EPS))
        return (plus.M - minus.M) / (2 * EPS)


def case(seed, **knobs):
    return Case(random_plant(seed, **knobs), seed)


# ------------------------------------------------------------------ model vs reference


@pytest.mark.parametrize("current", [False, True], ids=["still", "current"])
@pytest.mark.parametrize("seed", SEEDS)
def test_matches_reference(seed, current):
    c = case(seed, current=current)
    d, ref = c.data, c.ref
    close(d.M, ref.mass_matrix(c.q))
    close(d.h, ref.h(c.eta, c.q, c.mu))
    close(d.g, ref.g(c.eta, c.q))
    p_e, R_e, J_e = ref.tool(c.eta, c.q)
    close(d.p_e, p_e)
    close(d.R_e, R_e)
    close(d.J_e, J_e)
    # the reference's two routes to M agree: Newton-Euler columns (no gravity, still water)
    # and sum_i J_i^T Mbb_i J_i from the column-by-column Jacobians
    zero = np.zeros(c.nv)
    columns = [
        ref.rnea(c.eta, c.q, zero, e, gravity=False, water_motion=False) for e in np.eye(c.nv)
    ]
    close(np.column_stack(columns), ref.mass_matrix(c.q))


def without_hydrodynamics(body):
    zero6 = np.zeros(6)
    return dataclasses.replace(
        body, added_mass=np.zeros((6, 6)), linear_damping=zero6, quadratic_damping=zero6
    )


@pytest.mark.parametrize("seed", SEEDS)
def test_matches_reference_some_bodies_dry(seed):
    # the model stacks only the bodies with hydrodynamics: leave them out of the vehicle and
    # every other link, so that the stack's order differs from the tree's
    plant = random_plant(seed, current=True)
    arm = plant.manipulator
    links = tuple(without_hydrodynamics(k) if i % 2 else k for i, k in enumerate(arm.links))
    plant = dataclasses.replace(
        plant,
        vehicle=without_hydrodynamics(plant.vehicle),
        manipulator=dataclasses.replace(arm, links=links),
    )
    c = Case(plant, seed)
    assert len(c.model.hydro_frames) == (c.n + 1) // 2
    close(c.data.M, c.ref.mass_matrix(c.q))
    close(c.data.h, c.ref.h(c.eta, c.q, c.mu))
    full = c.data.M @ c.mu_dot + c.data.h
    sigma = terms.sigma_m(c.model, c.data, c.qpin, c.mu, c.mu_dot)
    close(sigma, c.ref.sigma_m(c.eta, c.q, c.mu, c.mu_dot), scale=np.abs(full).max())


def test_an_arm_without_links_is_refused_by_name():
    from uvmsd.errors import ModelError

    plant = random_plant(SEEDS[0])
    bare = dataclasses.replace(plant, manipulator=dataclasses.replace(plant.manipulator, links=()))
    with pytest.raises(ModelError) as err:
        build_model(bare)
    assert str(err.value) == "the manipulator needs at least one link"


def test_a_body_with_any_one_hydrodynamic_term_is_a_hydrodynamic_body():
    """Added mass alone, linear damping alone or quadratic damping alone each make a body one
    of the stack (its CB frame and terms), and the model stays the reference's."""
    plant = random_plant(SEEDS[0], current=True)
    arm = plant.manipulator
    dry = [without_hydrodynamics(k) for k in arm.links]
    ones = np.ones(6)
    dry[0] = dataclasses.replace(dry[0], added_mass=arm.links[0].added_mass)
    dry[1] = dataclasses.replace(dry[1], linear_damping=ones)
    dry[2] = dataclasses.replace(dry[2], quadratic_damping=ones)
    plant = dataclasses.replace(plant, vehicle=without_hydrodynamics(plant.vehicle),
                                manipulator=dataclasses.replace(arm, links=tuple(dry)))
    c = Case(plant, SEEDS[0])
    assert len(c.model.hydro_frames) == 3
    close(c.data.M, c.ref.mass_matrix(c.q))
    close(c.data.h, c.ref.h(c.eta, c.q, c.mu))


@pytest.mark.parametrize("seed", SEEDS)
def test_reference_sanity(seed):
    # the reference is a test oracle; check it on one thing it must get right by construction
    c = case(seed, hydrodynamics=False, gravity=0.0)
    # no water, no gravity: tau = rnea(...) is linear in mu_dot with matrix M
    a, b = c.ref.rnea(c.eta, c.q, c.mu, c.mu_dot), c.ref.h(c.eta, c.q, c.mu)
    close(a - b, c.ref.mass_matrix(c.q) @ c.mu_dot)


# ------------------------------------------------------------------ mass matrix


@pytest.mark.parametrize("seed", SEEDS)
def test_mass_matrix_structure(seed):
    c = case(seed)
    d, M = c.data, c.data.M
    # the lower triangle is mirrored from the upper one: both halves against the reference
    # (summed there as J^T M J, never mirrored)
    M_ref = c.ref.mass_matrix(c.q)
    close(np.triu(M), np.triu(M_ref))
    close(np.tril(M), np.tril(M_ref))
    np.linalg.cholesky(M)  # positive definite
    assert np.linalg.eigvalsh(M)[0] > 0
    # partition views (Eq. 46) are views of M and reassemble it
    for block in (d.M11, d.M12, d.M22):
        assert np.shares_memory(block, d.M)
    assert np.shares_memory(d.h1, d.h) and np.shares_memory(d.h2, d.h)
    close(np.block([[d.M11, d.M12], [d.M12.T, d.M22]]), M, rtol=1e-12)
    np.testing.assert_array_equal(np.concatenate([d.h1, d.h2]), d.h)
    # Eq. 36: M11 = M_v + M_s(q); M_v = the vehicle's own rigid + added inertia (reference)
    mb = terms.mass_blocks(c.model, d)
    close(mb.M_v + mb.M_s, d.M11, rtol=1e-12)
    close(np.block([[mb.M_v + mb.M_s, mb.M12], [mb.M12.T, mb.M_m]]), M, rtol=1e-12)
    body = c.ref.bodies[0]
    close(mb.M_v, body.rigid_inertia_at_origin() + body.added_mass_at_origin())
    # M_s is the arm's share: the arm's own Jacobians into the vehicle block (reference)
    M_s = sum(
        J[:, :6].T @ (b.rigid_inertia_at_origin() + b.added_mass_at_origin()) @ J[:, :6]
        for b, J in zip(c.ref.bodies[1:], c.ref.link_jacobians(c.q)[1:], strict=True)
    )
    close(mb.M_s, M_s, scale=np.abs(mb.M_v).max())


def test_damped_pinv_is_the_svd_filter():
    """``A^T (A A^T + l^2 I)^-1 = V diag(s / (s^2 + l^2)) U^T`` (Eq. 10) for a wide and a tall
    ``A``, the default ``l = 1e-3`` on a nearly singular one (where it matters)."""
    rng = np.random.default_rng(5)
    for shape, damping in (((3, 6), 0.3), ((6, 4), 0.05)):
        A = rng.normal(size=shape)
        U, s, Vt = np.linalg.svd(A, full_matrices=False)
        expected = Vt.T @ np.diag(s / (s**2 + damping**2)) @ U.T
        close(terms.damped_pinv(A, damping), expected, rtol=1e-10)
    A = rng.normal(size=(3, 6))
    A[2] = A[1] + 1e-4 * rng.normal(size=6)  # sigma_min ~ 1e-4 < 1e-3
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    close(terms.damped_pinv(A), Vt.T @ np.diag(s / (s**2 + 1e-6)) @ U.T, rtol=1e-8)


# ------------------------------------------------------------------ Coriolis (Theorem 1)


@pytest.mark.parametrize("seed", SEEDS)
def test_coriolis_theorem_1(seed):
    c = case(seed)
    C = terms.coriolis_matrix(c.model, c.data, c.qpin, c.mu)
    M_dot = c.M_dot()
    scale = np.abs(M_dot).max()
    S = M_dot - 2 * C
    close(S + S.T, np.zeros_like(S), rtol=FD_RTOL, scale=scale)  # M_dot - 2C skew-symmetric
    close(C + C.T, M_dot, rtol=FD_RTOL)  # M_dot = C + C^T
    # still water: h = C mu + D mu + g exactly (docs/conventions.md)
    D = terms.damping_matrix(c.model, c.data, c.mu)
    close(C @ c.mu + D @ c.mu + c.data.g, c.data.h)


@pytest.mark.parametrize("seed", SEEDS)
def test_energy_balance(seed):
    # no gravity, no damping, still water: the system is conservative, so the power of h is
    # the rate of change of kinetic energy at zero acceleration: mu^T h = 1/2 mu^T M_dot mu
    c = case(seed, gravity=0.0, damping=False)
    close(c.data.g, np.zeros(c.nv), scale=1.0, rtol=1e-12)
    M_dot = c.M_dot()
    power = 0.5 * c.mu @ M_dot @ c.mu
    scale = np.abs(c.mu) @ np.abs(M_dot) @ np.abs(c.mu)  # the size of the terms that cancel
    close(c.mu @ c.data.h, power, rtol=FD_RTOL, scale=scale)
    # with damping (same plant otherwise) the surplus is the dissipated power mu^T D mu >= 0
    cd = case(seed, gravity=0.0)
    D = terms.damping_matrix(cd.model, cd.data, cd.mu)
    dissipated = cd.mu @ cd.data.h - 0.5 * cd.mu @ cd.M_dot() @ cd.mu
    close(dissipated, cd.mu @ D @ cd.mu, rtol=FD_RTOL, scale=scale)
    assert dissipated > 0


@pytest.mark.parametrize("seed", SEEDS)
def test_damping_dissipates(seed):
    for current in (False, True):
        c = case(seed, current=current)
        D = terms.damping_matrix(c.model, c.data, c.mu)
        close(D, D.T, rtol=1e-12)
        eig = np.linalg.eigvalsh(0.5 * (D + D.T))
        assert eig[0] >= -1e-12 * eig[-1]  # PSD up to round-off
        for _ in range(5):
            x = c.rng.normal(size=c.nv)
            assert x @ D @ x >= 0
    # D times the velocity relative to the water is the damping part of h (the same plant
    # without damping); the water's generalized velocity is mu_c = [R_B^T v_c; 0; 0]
    for current in (False, True):
        c, nodamp = case(seed, current=current), case(seed, damping=False, current=current)
        D = terms.damping_matrix(c.model, c.data, c.mu)
        R_B = c.ref.vehicle_pose(c.eta)[:3, :3]
        mu_c = np.concatenate([R_B.T @ c.ref.current, np.zeros(3 + c.n)])
        close(D @ (c.mu - mu_c), c.data.h - nodamp.data.h)


# ------------------------------------------------------------------ tool kinematics


@pytest.mark.parametrize("seed", SEEDS)
def test_tool_jacobian_finite_differences(seed):
    c = case(seed)
    d = c.data
    J_fd = np.zeros((6, c.nv))
    for k in range(c.nv):
        plus, minus = c.at(c.moved(np.eye(c.nv)[k], EPS)), c.at(c.moved(np.eye(c.nv)[k], -EPS))
        J_fd[:3, k] = (plus.p_e - minus.p_e) / (2 * EPS)
        J_fd[3:, k] = so3_log(plus.R_e @ minus.R_e.T) / (2 * EPS)  # inertial angular velocity
    close(d.J_e, J_fd, rtol=FD_RTOL)
    # J_dot mu: derivative of J_e mu along the motion at constant mu (pin.integrate keeps the
    # body twist and joint rates constant, i.e. mu_dot = 0)
    plus, minus = c.at(c.moved(c.mu, EPS)), c.at(c.moved(c.mu, -EPS))
    close(d.Jdot_mu_e, (plus.J_e - minus.J_e) @ c.mu / (2 * EPS), rtol=FD_RTOL)
    # and the tool velocity J_e mu is the derivative of the pose along the motion
    close(d.J_e[:3] @ c.mu, (plus.p_e - minus.p_e) / (2 * EPS), rtol=FD_RTOL)
    # Eq. 8 composed from J_1 and J_m' equals the frame Jacobian
    close(terms.J_e_composed(d), d.J_e)


# ------------------------------------------------------------------ statics


@pytest.mark.parametrize("current", [False, True], ids=["still", "current"])
@pytest.mark.parametrize("seed", SEEDS)
def test_neutral_buoyancy_has_no_static_load(seed, current):
    # every body with CG == CB and mass == rho V: weight and buoyancy cancel body by body, so
    # g = 0 in every pose; scale: the weights m g that cancel (rounding of rho * (m / rho))
    c = case(seed, neutral=True, current=current)
    weight = sum(b.mass for b in c.ref.bodies) * c.ref.gravity
    for _ in range(3):
        eta, q, _mu = random_state(c.rng, c.n)
        d = c.at(configuration(eta, q))
        close(d.g, np.zeros(c.nv), rtol=1e-12, scale=weight)
    # whereas the generic plant of the same seed does have a static load
    assert np.abs(case(seed).data.g).max() > 1e-3 * weight


# ------------------------------------------------------------------ interaction wrench


@pytest.mark.parametrize("current", [False, True], ids=["still", "current"])
@pytest.mark.parametrize("seed", SEEDS)
def test_sigma_m(seed, current):
    c = case(seed, current=current)
    sigma = terms.sigma_m(c.model, c.data, c.qpin, c.mu, c.mu_dot)
    full = c.data.M @ c.mu_dot + c.data.h
    close(sigma, c.ref.sigma_m(c.eta, c.q, c.mu, c.mu_dot), scale=np.abs(full).max())
    # Eq. 43: vehicle rows = the vehicle's own terms + what it applies to the arm
    vehicle = c.ref.vehicle_terms(c.eta, c.q, c.mu, c.mu_dot)
    close(sigma + vehicle, full[:6], scale=np.abs(full).max())


def test_sigma_m_refuses_the_data_of_another_configuration():
    """Its water forces and CB Jacobians are the evaluation's: with data evaluated elsewhere
    the wrench would mix two states (the reaction feed-forward's static part once did)."""
    c = case(SEEDS[0])
    other = c.qpin.copy()
    other[7] += 0.1
    with pytest.raises(ValueError, match="another configuration"):
        terms.sigma_m(c.model, c.data, other, c.mu, c.mu_dot)


# ------------------------------------------------------------------ rigid case vs Pinocchio


@pytest.mark.parametrize("seed", SEEDS)
def test_dry_plant_matches_pinocchio_rnea(seed):
    # no added mass, no damping, no buoyancy: the model is Pinocchio's rigid multibody system
    c = case(seed, hydrodynamics=False, water_density=0.0)
    assert c.model.hydro_frames == ()
    tau = pin.rnea(c.model.rigid, c.model.rigid.createData(), c.qpin, c.mu, c.mu_dot)
    close(c.data.M @ c.mu_dot + c.data.h, tau)
    g_rigid = pin.computeGeneralizedGravity(c.model.rigid, c.model.rigid.createData(), c.qpin)
    close(c.data.g, g_rigid)
    close(c.data.M @ c.mu_dot + c.data.h, c.ref.rnea(c.eta, c.q, c.mu, c.mu_dot))


# ------------------------------------------------------------------ Eqs. 45, 53, 10, 57


@pytest.mark.parametrize("current", [False, True], ids=["still", "current"])
@pytest.mark.parametrize("seed", SEEDS)
def test_partial_linearization(seed, current):
    c = case(seed, current=current)
    d = c.data
    M_star = d.M22 - d.M12.T @ np.linalg.solve(d.M11, d.M12)
    close(d.M_star, M_star)
    np.linalg.cholesky(0.5 * (d.M_star + d.M_star.T))  # SPD (a Schur complement of SPD M)
    close(d.M_star, d.M_star.T, rtol=1e-10)
    # Eq. 54 with a passive vehicle (tau_v = 0, K_v = 0) gives q_ddot = u (Eq. 56) ...
    u = c.rng.normal(0.0, 1.0, c.n)
    tau = np.concatenate([np.zeros(6), d.M_star @ u + d.h_star])
    mu_dot = forward_dynamics(c.model, ModelData(c.model), c.qpin, c.mu, tau)
    close(mu_dot[6:], u, scale=1.0)
    # ... and the vehicle follows Eq. 55: M11 nu_dot + h1 = -M12 u
    close(d.M11 @ mu_dot[:6] + d.h1, -d.M12 @ u, scale=np.abs(d.h1).max())
    # h_star with a vehicle controller tau_v: h2 - M12^T M11^-1 (h1 - tau_v)
    tau_v = c.rng.normal(0.0, 10.0, 6)
    close(terms.h_star(d, tau_v), d.h2 - d.M12.T @ np.linalg.solve(d.M11, d.h1 - tau_v))


@pytest.mark.parametrize("seed", SEEDS)
def test_lambda_and_pseudo_inverse(seed):
    c = case(seed, n=6)
    d = c.data
    for J in (d.J_e, terms.J_uvms(c.eta, d)):  # 6 x 12 and (n = 6) square 12 x 12
        Lam = terms.Lambda(d.M, J)
        close(Lam, Lam.T, rtol=1e-8)  # an inverse of a symmetric matrix: round-off only
        assert np.linalg.eigvalsh(0.5 * (Lam + Lam.T))[0] > 0
    # Eq. 10 inverts Eq. 9; undamped (damping = 0) it is exact for a non-singular arm
    J = terms.J_uvms(c.eta, d)
    assert np.linalg.svd(terms.J_m_prime(d), compute_uv=False)[-1] > 1e-3  # not singular
    J_pinv = terms.J_pinv(c.eta, d, damping=0.0)
    close(J @ J_pinv, np.eye(12), rtol=1e-9, scale=1.0)
    close(J_pinv @ J, np.eye(12), rtol=1e-9, scale=1.0)  # square and invertible for n = 6
    # the default damping (1e-3) perturbs it by ~ (damping / sigma_min)^2
    close(J @ terms.J_pinv(c.eta, d), np.eye(12), rtol=1e-2, scale=1.0)


def test_coupling_margin_values_on_a_known_matrix():
    """``M12`` built from its SVD: the rank, the required rows and the extreme singular values
    of the chosen rows; fewer columns than rows: the missing singular values are 0."""
    rng = np.random.default_rng(3)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    s = np.array([5.0, 4.0, 3.0, 2.0, 1.0, 0.5])
    M12 = U @ np.diag(s) @ V.T
    m = terms.coupling_margin(M12)
    assert (m.rank, m.required, m.holds) == (6, 6, True)
    assert m.sigma_max == pytest.approx(5.0, rel=1e-12)
    assert m.sigma_min == pytest.approx(0.5, rel=1e-12)
    sub = terms.coupling_margin(M12, dofs=(1, 4))
    s_sub = np.linalg.svd(M12[[1, 4]], compute_uv=False)
    assert (sub.rank, sub.required) == (2, 2)
    assert (sub.sigma_max, sub.sigma_min) == pytest.approx((s_sub[0], s_sub[1]), rel=1e-12)
    thin = terms.coupling_margin(M12[:, :4])  # a 4-joint arm, 6 rows asked
    assert (thin.rank, thin.required, thin.holds, thin.sigma_min) == (4, 6, False, 0.0)
    singular = terms.coupling_margin(U @ np.diag([2.0, 1.0, 1e-9, 0, 0, 0]) @ V.T)
    assert singular.rank == 2 and singular.sigma_min == pytest.approx(0.0, abs=1e-12)


def test_pinocchio_data_follows_every_evaluation():
    """``data.pin`` (the named terms' forward kinematics) is that of the last evaluation,
    whichever entry point made it; ``solve_M`` before any factorization says what it needs."""
    from uvmsd.model.dynamics import dynamics, solve_M

    c = case(SEEDS[0])
    states = [random_state(c.rng, c.n) for _ in range(4)]
    for call, (eta, q, mu) in zip(
            (lambda qp, mu: evaluate(c.model, c.data, qp, mu),
             lambda qp, mu: dynamics(c.model, c.data, qp, mu),
             lambda qp, mu: forward_dynamics(c.model, c.data, qp, mu, np.zeros(c.nv)),
             lambda qp, mu: evaluate(c.model, c.data, qp, mu)), states, strict=True):
        qpin = configuration(eta, q)
        call(qpin, mu)
        want = c.model.rigid.createData()
        pin.forwardKinematics(c.model.rigid, want, qpin)
        close(c.data.pin.oMi[c.n + 1].homogeneous, want.oMi[c.n + 1].homogeneous, rtol=1e-12)
    data = ModelData(c.model)
    with pytest.raises(RuntimeError) as err:
        solve_M(c.model, data, np.zeros(c.nv))
    assert str(err.value) == "solve_M needs factorize() or forward_dynamics() after dynamics()"


def test_coupling_margin():
    six = case(5, n=6)
    m6 = terms.coupling_margin(six.data.M12)
    assert m6.rank == 6 and m6.holds and m6.sigma_min > 0
    four = case(5, n=4)
    m4 = terms.coupling_margin(four.data.M12)
    assert m4.rank == 4 < 6 and not m4.holds
    # restricted to fewer DOF than joints, a 4-link arm can satisfy Eq. 57
    assert terms.coupling_margin(four.data.M12, dofs=(0, 1, 2)).holds


# ------------------------------------------------------------------ no stale state


@pytest.mark.parametrize("current", [False, True], ids=["still", "current"])
def test_evaluate_has_no_stale_state(current):
    c = case(SEEDS[0], current=current)
    eta, q, mu = random_state(c.rng, c.n)
    qpin = configuration(eta, q)
    evaluate(c.model, c.data, qpin, mu)  # re-use c.data, already evaluated at another state
    fresh = c.at(qpin, mu)
    names = ("M", "h", "g", "J_e", "Jdot_mu_e", "p_e", "R_e", "M_star", "h_star", "M11_inv_M12")
    for name in names:
        close(getattr(c.data, name), getattr(fresh, name), rtol=1e-12)
    mu_dot = c.rng.normal(size=c.nv)
    close(
        terms.sigma_m(c.model, c.data, qpin, mu, mu_dot),
        terms.sigma_m(c.model, fresh, qpin, mu, mu_dot),
        rtol=1e-12,
    )
    close(
        terms.coriolis_matrix(c.model, c.data, qpin, mu),
        terms.coriolis_matrix(c.model, fresh, qpin, mu),
        rtol=1e-12,
    )
