"""Physics tests of the simulated ODIN (sim/): dynamics, integrator, actuators, sensors, backend."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from sim.actuators import JointActuators, JointFriction
from sim.backend import SimBackend, SimOptions, passive_equilibrium
from sim.disturbance import Disturbance, RandomSpec, WaveSpec
from sim.plant import Plant
from sim.sensors import SensorSpec
from sim.thrusters import Thrusters, configuration_matrix
from tests.plants import random_plant
from tests.reference_model import Reference
from uvmsd.backend import Command, Lifecycle
from uvmsd.config import load_config
from uvmsd.model import ModelData, build_model, configuration, evaluate

ROOT = Path(__file__).resolve().parents[1]
Q0 = np.array([0.0, 0.5, -0.5, 0.0, 0.3, 0.0])


@pytest.fixture(scope="module")
def config():
    return load_config(ROOT / "config" / "odin.yaml")


@pytest.fixture(scope="module")
def model(config):
    return build_model(config.plant)


def ideal_plant(plant):
    """No gravity, no current, no damping: only the (rigid + added) inertia remains."""
    z = np.zeros(6)
    env = dataclasses.replace(plant.environment, gravity=0.0, current=np.zeros(3))
    vehicle = dataclasses.replace(plant.vehicle, linear_damping=z, quadratic_damping=z)
    links = tuple(
        dataclasses.replace(link, linear_damping=z, quadratic_damping=z)
        for link in plant.manipulator.links
    )
    arm = dataclasses.replace(plant.manipulator, links=links)
    return dataclasses.replace(plant, environment=env, vehicle=vehicle, manipulator=arm)


def holding_torques(model, eta, q):
    """``g_2(eta, q)``: the joint torques that hold the arm still against weight and buoyancy."""
    data = evaluate(model, ModelData(model), configuration(eta, q), np.zeros(model.nv))
    return data.g[6:].copy()


def run(backend, seconds, command, rate_hz=500.0):
    """Lock-step loop: read, then write ``command(measurements)``; returns the measurements."""
    out = []
    for k in range(int(round(seconds * rate_hz)) + 1):
        t = k / rate_hz
        m = backend.read(t, 1.0 / rate_hz)
        v, j = m.vehicle, m.joints
        vehicle = dataclasses.replace(v, eta=v.eta.copy(), nu=v.nu.copy())
        joints = dataclasses.replace(j, q=j.q.copy(), qdot=j.qdot.copy(), stamp=j.stamp.copy())
        out.append(dataclasses.replace(m, vehicle=vehicle, joints=joints))
        backend.write(t, 1.0 / rate_hz, command(m))
    return out


def hold_arm(hold):
    """Joint PD about Q0 on the measured joints plus the static torques ``hold``."""
    return lambda m: Command(hold + 20.0 * (Q0 - m.joints.q) - 0.3 * m.joints.qdot)


# ---------------------------------------------------------------- dynamics and integrator


@pytest.mark.parametrize("seed", range(4))
def test_dynamics_match_the_model(seed):
    """The plant's accelerations (the model's Cholesky forward dynamics, with and without the
    implicit friction diagonal K) agree with an independent assembly of Eq. 25 on random plants
    and states, current included: the reference model's M and h (tests/reference_model.py, no
    Pinocchio), solved by numpy."""
    plant_cfg = random_plant(seed, current=True)
    model, ref = build_model(plant_cfg), Reference(plant_cfg)
    plant = Plant(model)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        eta = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-1.2, 1.2, 3)])
        q = rng.uniform(-3.0, 3.0, model.n)
        qpin = configuration(eta, q)
        mu, tau = rng.normal(size=model.nv), 10.0 * rng.normal(size=model.nv)
        M, h = ref.mass_matrix(q), ref.h(eta, q, mu)
        K = rng.uniform(0.0, 2.0, model.n)
        for k in (None, K):
            MK = M.copy()
            if k is not None:
                MK[6:, 6:] += np.diag(k)
            expected = np.linalg.solve(MK, tau - h)
            got = plant.accelerations(qpin, mu, tau, k)
            assert np.allclose(got, expected, rtol=1e-7, atol=1e-7 * np.abs(expected).max())


def moving_plant(model, integrator):
    """Ideal ODIN moving briskly: |nu| ~ 0.2 m/s and 0.3 rad/s, |qdot| ~ 0.5 rad/s."""
    plant = Plant(model, 1e-3, integrator)
    rng = np.random.default_rng(1)
    nu = np.r_[0.2 * rng.normal(size=3) / math.sqrt(3), 0.3 * rng.normal(size=3) / math.sqrt(3)]
    eta = [0.0, 0.0, 0.0, 0.1, -0.2, 0.3]
    plant.reset(eta, rng.uniform(-1, 1, 6), nu, 0.5 * rng.normal(size=6))
    return plant


def energy_drift(plant, seconds):
    E0, worst = plant.kinetic_energy(), 0.0
    for k in range(int(round(seconds / plant.dt))):
        plant.step()
        if k % 500 == 499:
            worst = max(worst, abs(plant.kinetic_energy() / E0 - 1.0))
    return worst


def test_energy_is_conserved_over_60_s_by_the_default_integrator(config):
    """No damping, gravity, current or input: 1/2 mu^T M mu stays within 1e-4 for 60 s."""
    plant = moving_plant(build_model(ideal_plant(config.plant)), "verlet")
    assert energy_drift(plant, 60.0) < 1e-4


def test_energy_is_conserved_by_rk4(config):
    plant = moving_plant(build_model(ideal_plant(config.plant)), "rk4")
    assert energy_drift(plant, 5.0) < 1e-7


def test_verlet_follows_rk4(config):
    """The default integrator tracks the RK4 reference on the real (damped) plant (measured:
    8e-5 after 2 s with the wrist spinning, second order: 2e-5 at half the step)."""
    model = build_model(config.plant)
    a, b = moving_plant(model, "verlet"), moving_plant(model, "rk4")
    tau_m = np.array([2.0, -3.0, 1.0, 0.5, -0.5, 0.2])
    for _ in range(2000):
        a.step(tau_m, tau_ext=np.array([5.0, 0, 0, 0, 0, 1.0]))
        b.step(tau_m, tau_ext=np.array([5.0, 0, 0, 0, 0, 1.0]))
    assert np.allclose(a.mu, b.mu, atol=3e-4)
    assert np.allclose(a.qpin, b.qpin, atol=3e-4)


def test_input_change_is_not_delayed(model):
    """A constant force F on a free body from rest: the momentum after the step is F dt."""
    plant = Plant(model, 1e-3)
    plant.reset(np.zeros(6), Q0)
    plant.step()
    p0 = plant.truth()
    f = np.array([100.0, 0, 0, 0, 0, 0])
    plant.step(holding_torques(model, p0.eta, p0.q) * 0.0, tau_ext=f)
    data = evaluate(model, ModelData(model), plant.qpin, plant.mu)
    momentum = data.M @ plant.mu
    assert momentum[0] == pytest.approx(f[0] * 1e-3, rel=2e-2)


# ---------------------------------------------------------------- thrusters


def test_thruster_allocation_reproduces_a_feasible_wrench(config):
    thr = Thrusters(config.vehicle.thrusters, 1e-3)
    tau = np.array([60.0, -40.0, 80.0, 10.0, -12.0, 20.0])
    T = thr.command(tau)
    assert not thr.saturated
    assert np.all(np.abs(T) <= thr.max_thrust)
    assert np.allclose(thr.B @ T, tau, atol=1e-3)


def test_thruster_allocation_saturates_an_infeasible_wrench(config):
    thr = Thrusters(config.vehicle.thrusters, 1e-3)
    tau = np.array([2000.0, 0.0, -500.0, 0.0, 0.0, 100.0])
    T = thr.command(tau)
    assert thr.saturated
    assert np.max(np.abs(T)) == pytest.approx(np.max(thr.max_thrust))
    w = thr.B @ T  # the same direction, scaled down
    assert np.allclose(w / np.linalg.norm(w), tau / np.linalg.norm(tau), atol=1e-6)


def test_configuration_matrix_levers(config):
    """Surge pair: force along x, yaw moment +-0.4 m; heave fore: pitch moment -0.35 m."""
    B = configuration_matrix(config.vehicle.thrusters)
    assert np.allclose(B[:, 0], [1, 0, 0, 0, 0, 0.4])
    assert np.allclose(B[:, 1], [1, 0, 0, 0, 0, -0.4])
    assert np.allclose(B[:, 4], [0, 0, 1, 0, -0.35, 0])


def test_thruster_lag_time_constant(config):
    thr = Thrusters(config.vehicle.thrusters, 1e-3)
    tau_c = thr.time_constant[0]
    thr.command(np.array([100.0, 0, 0, 0, 0, 0]))
    target = thr.command_thrust.copy()
    for _ in range(int(round(tau_c / 1e-3))):
        thr.step()
    assert np.allclose(thr.thrust, (1.0 - math.exp(-1.0)) * target, atol=1e-9)
    for _ in range(int(round(9 * tau_c / 1e-3))):
        thr.step()
    assert np.allclose(thr.thrust, target, rtol=1e-3)
    assert np.allclose(thr.wrench, thr.B @ target, rtol=1e-3, atol=1e-6)


# ---------------------------------------------------------------- actuators


def test_actuators_never_exceed_the_torque_limits(model):
    act = JointActuators(model.tau_max)
    rng = np.random.default_rng(0)
    for _ in range(200):
        applied = act.command(1e3 * rng.normal(size=model.n))
        assert np.all(np.abs(applied) <= model.tau_max)
    bad = np.array([np.nan, np.inf, -np.inf, 1e3, -1e3, 0.5])[: model.n]
    expected = np.r_[0, 0, 0, model.tau_max[3], -model.tau_max[4], 0.5][: model.n]
    assert np.array_equal(act.command(bad), expected)


def test_encoder_quantization_and_velocity(model):
    act = JointActuators(model.tau_max, counts_per_rev=2**12, velocity_cutoff_hz=20.0)
    step = 2 * math.pi / 2**12
    qdot = np.linspace(-1.0, 1.0, model.n)
    for k in range(1000):
        t = k * 2e-3
        q_true = 0.3 + qdot * t
        act.sample(q_true, t)
        assert np.all(np.abs(act.q - q_true) <= 0.5 * step + 1e-12)
    assert np.allclose(act.qdot, qdot, atol=0.05)
    counts = np.array([0.4, 0.6, 2.5, -2.5, -3.5, 7.0])[: model.n]  # halves round to even
    act.reset(counts * step, 1.0)
    assert np.array_equal(act.q, np.round(counts) * step)
    assert act.t == 1.0 and not act.qdot.any()


def test_stiff_joint_friction_brings_a_spinning_arm_to_rest(config):
    """Coulomb friction with a 1 mrad/s smoothing (slope 500 N m s/rad) is stable at 1 kHz."""
    model = build_model(ideal_plant(config.plant))
    friction = JointFriction(np.full(6, 0.5), np.full(6, 0.5), 1e-3)
    plant = Plant(model, 1e-3, friction=friction)
    plant.reset(np.zeros(6), Q0, qdot=np.full(6, 1.5))
    for _ in range(3000):
        plant.step()
        assert np.all(np.isfinite(plant.mu))
    assert np.max(np.abs(plant.qdot)) < 1e-2


# ---------------------------------------------------------------- backend


def at_rest(model, options=None):
    eta = passive_equilibrium(model, Q0)
    return SimBackend(model, options, eta, Q0), eta, holding_torques(model, eta, Q0)


def test_passive_equilibrium_has_no_moment(model):
    eta = passive_equilibrium(model, Q0)
    data = evaluate(model, ModelData(model), configuration(eta, Q0), np.zeros(model.nv))
    assert np.allclose(data.g[3:6], 0.0, atol=1e-9)
    assert 0.0 < abs(eta[4]) < 0.2  # the arm's moment tilts ODIN a little (CG 5 cm below CB)


def test_a_neutral_plant_at_rest_stays_at_rest(model):
    backend, eta, hold = at_rest(model)
    with backend:
        run(backend, 10.0, lambda m: Command(hold))
        truth = backend.truth()
    assert np.allclose(truth.eta, eta, atol=1e-5)
    assert np.allclose(truth.q, Q0, atol=1e-5)
    assert np.allclose(truth.nu, 0.0, atol=1e-5)


def test_same_seed_same_trajectory(model):
    options = SimOptions(seed=7, wave=WaveSpec(), random=RandomSpec())

    def trajectory(opts):
        backend, _, hold = at_rest(model, opts)
        with backend:
            hold_and_push = hold_arm(hold)
            ms = run(
                backend, 1.0, lambda m: dataclasses.replace(hold_and_push(m), tau_v=np.ones(6))
            )
            rows = [np.r_[m.vehicle.eta, m.vehicle.nu, m.joints.q] for m in ms]
            return np.array(rows), backend.truth()

    a, ta = trajectory(options)
    b, tb = trajectory(options)
    c, _ = trajectory(dataclasses.replace(options, seed=8))
    assert np.array_equal(a, b)
    assert np.array_equal(ta.eta, tb.eta) and np.array_equal(ta.q, tb.q)
    assert not np.array_equal(a, c)


def test_sensor_rates_latency_and_noise(model):
    spec = SensorSpec()
    backend, eta, hold = at_rest(model, SimOptions(seed=3))
    with backend:
        ms = run(backend, 20.0, lambda m: Command(hold))
    att = {m.vehicle.attitude_stamp: m for m in ms if not math.isnan(m.vehicle.attitude_stamp)}
    pos = {m.vehicle.position_stamp: m for m in ms if not math.isnan(m.vehicle.position_stamp)}
    assert len(att) == pytest.approx(20.0 * spec.attitude_rate_hz, abs=2)
    assert len(pos) == pytest.approx(20.0 * spec.position_rate_hz, abs=2)
    for m in ms:  # stamps are measurement times: never newer than t - latency
        assert m.t - m.vehicle.attitude_stamp >= spec.latency_s - 1e-9 or math.isnan(
            m.vehicle.attitude_stamp
        )
    first = next(m for m in ms if not math.isnan(m.vehicle.attitude_stamp))
    assert first.t == pytest.approx(spec.latency_s, abs=2e-3)
    e_att = np.array([m.vehicle.eta[3:] for m in att.values()]) - eta[3:]
    e_rate = np.array([m.vehicle.nu[3:] for m in att.values()])
    e_pos = np.array([m.vehicle.eta[:3] for m in pos.values()]) - eta[:3]
    e_vel = np.array([m.vehicle.nu[:3] for m in pos.values()])
    for err, sigma in (
        (e_att, spec.sigma_attitude),
        (e_rate, spec.sigma_rate),
        (e_pos, spec.sigma_position),
        (e_vel, spec.sigma_velocity),
    ):
        assert np.std(err) == pytest.approx(sigma, rel=0.15)
        assert abs(np.mean(err)) < 4 * sigma / math.sqrt(err.size)
    assert all(np.allclose(m.joints.stamp, m.t, atol=1e-9) for m in ms[1:])


def test_wave_has_zero_net_impulse_and_moves_odin_about_a_decimetre(model):
    wave = WaveSpec(amplitude_m=0.1, period_s=6.0)
    dist = Disturbance(wave, None, 150.0, np.random.default_rng(0))
    t = np.linspace(0.0, wave.period_s, 6001)
    F = np.array([dist.wrench(x)[0] for x in t])
    impulse = np.sum(0.5 * (F[1:] + F[:-1]) * np.diff(t))
    assert abs(impulse) < 1e-6 * dist.wave_force_n * wave.period_s
    side = Disturbance(WaveSpec(period_s=4.0, direction=(0, 1, 0), force_n=2.0), None, 0.0, None)
    assert np.array_equal(side.wrench(0.0), [0, 2.0, 0, 0, 0, 0])  # along d only, no moment
    assert np.allclose(side.wrench(1.0), 0.0, atol=1e-15)  # a quarter period: cos = 0

    backend, eta, hold = at_rest(model, SimOptions(wave=wave))
    with backend:
        ms = run(backend, 3 * wave.period_s, hold_arm(hold), rate_hz=100.0)
    x = np.array([m.vehicle.eta[0] for m in ms]) - eta[0]
    one_period = int(wave.period_s * 100)
    assert 0.15 < np.ptp(x[:one_period]) < 0.25  # about +-0.1 m (damping takes a little)
    # no drift: after the start-up transient the motion repeats period after period
    assert abs(x[-1] - x[-1 - one_period]) < 0.02


def test_random_disturbance_is_band_limited_zero_mean_with_the_given_rms():
    spec = RandomSpec(rms_force_n=(2.0, 1.0, 0.5), components=32)
    dist = Disturbance(None, spec, 0.0, np.random.default_rng(5))
    W = np.array([dist.wrench(t) for t in np.arange(0.0, 600.0, 0.05)])
    assert np.allclose(np.sqrt(np.mean(W[:, :3] ** 2, axis=0)), spec.rms_force_n, rtol=0.15)
    assert np.all(np.abs(W[:, :3].mean(axis=0)) < 0.15 * np.array(spec.rms_force_n))
    assert np.all(W[:, 3:] == 0.0)


def test_thrusters_move_the_vehicle_and_time_out(model):
    backend, _, hold = at_rest(model, SimOptions(thruster_timeout_s=0.5))
    with backend:
        backend.read(0.0, 0.002)
        backend.write(0.0, 0.002, Command(hold, np.array([50.0, 0, 0, 0, 0, 0])))
        run(backend, 1.0, lambda m: Command(hold))  # no fresh tau_v: failsafe after 0.5 s
        assert np.all(backend.thrusters.command_thrust == 0.0)
        assert backend.truth().nu[0] > 0.05


def test_write_is_refused_unless_active_and_shutdown_is_idempotent(model):
    backend = SimBackend(model)
    cmd = Command(np.ones(model.n))
    assert backend.write(0.0, 0.002, cmd) is False
    backend.configure()
    assert backend.write(0.0, 0.002, cmd) is False
    backend.activate()
    assert backend.write(0.0, 0.002, cmd) is True
    assert backend.write(0.0, 0.002, Command(np.ones(model.n + 1))) is False  # wrong size
    backend.deactivate()
    assert np.all(backend.actuators.tau == 0.0)
    assert backend.write(0.0, 0.002, cmd) is False
    backend.shutdown()
    backend.shutdown()
    assert backend.state is Lifecycle.FINALIZED
    assert backend.write(0.0, 0.002, cmd) is False


def test_a_late_read_never_simulates_more_than_max_catchup(model):
    backend = SimBackend(model, SimOptions(max_catchup_s=0.05))
    with backend:
        backend.read(0.0, 0.002)
        backend.read(10.0, 10.0)
        assert backend.plant.t == pytest.approx(10.0)
        assert backend.skipped_time == pytest.approx(10.0 - 0.05, abs=1e-6)


def test_from_config(config):
    backend = SimBackend.from_config(config)
    assert backend.thrusters is not None and backend.thrusters.count == 8
    assert backend.plant.dt == pytest.approx(1e-3)
