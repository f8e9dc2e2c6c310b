"""The simulator's compiled per-step parts (``cpp/sim.cpp``: thruster lags, the disturbance, the
encoders, the loop over a read's plant steps) against their formulas restated in numpy here,
the Python the simulator ran before they were compiled."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from sim.actuators import JointActuators
from sim.backend import SimBackend, SimOptions
from sim.disturbance import Disturbance, RandomSpec, WaveSpec
from sim.plant import Plant
from sim.thrusters import Thrusters, lag_gain
from uvmsd.backend import Command
from uvmsd.config import load_config
from uvmsd.model import _core, build_model

ROOT = Path(__file__).resolve().parents[1]
Q0 = np.array([0.0, 0.5, -0.5, 0.0, 0.3, 0.0])


@pytest.fixture(scope="module")
def model():
    return build_model(load_config(ROOT / "config" / "odin.yaml").plant)


def numpy_wrench(dist: Disturbance, t: float) -> np.ndarray:
    """``[F_0 cos(2 pi t / T) d; 0] + sum_k a_k sin(w_k t + phi_k)`` from the spec and the seed."""
    out = np.zeros(6)
    if dist.wave is not None:
        d = np.asarray(dist.wave.direction, float)
        d /= np.linalg.norm(d)
        out[:3] = dist.wave_force_n * math.cos(2 * math.pi * t / dist.wave.period_s) * d
    return out


def test_the_random_wrench_is_the_seeded_sum_of_sinusoids():
    spec = RandomSpec(rms_force_n=(2.0, 1.0, 0.5), rms_moment_nm=(0.1, 0.2, 0.3), components=8)
    dist = Disturbance(None, spec, 0.0, np.random.default_rng(3))
    rng = np.random.default_rng(3)  # the same draws, in the same order
    omega = 2 * math.pi * rng.uniform(*spec.band_hz, (6, 8))
    phase = rng.uniform(0.0, 2 * math.pi, (6, 8))
    amp = np.r_[spec.rms_force_n, spec.rms_moment_nm][:, None] * math.sqrt(2.0 / 8)
    for t in (0.0, 0.37, 12.5, 1e3):
        expected = np.sum(amp * np.sin(omega * t + phase), axis=1)
        assert np.allclose(dist.wrench(t), expected, rtol=0, atol=1e-12)
    wave = Disturbance(WaveSpec(period_s=5.0, direction=(1, 2, -2), force_n=9.0), spec, 0.0,
                       np.random.default_rng(3))
    for t in (0.0, 0.37, 12.5):
        expected = numpy_wrench(wave, t) + np.sum(amp * np.sin(omega * t + phase), axis=1)
        assert np.allclose(wave.wrench(t), expected, rtol=0, atol=1e-12)
    assert not Disturbance(None, None, 0.0, None).active and wave.active


def test_the_thruster_lag_steps_as_its_formula_and_rests_exactly(model):
    thrusters = model.plant.vehicle.thrusters
    thr = Thrusters(thrusters, 1e-3)
    gain = lag_gain(1e-3, thr.time_constant)
    T = np.zeros(thr.count)
    cmd = thr.command(np.array([40.0, -20.0, 30.0, 2.0, -3.0, 4.0])).copy()
    for _ in range(50):
        T += gain * (cmd - T)
        assert np.allclose(thr.step(), thr.B @ T, rtol=0, atol=1e-12)
        assert np.allclose(thr.thrust, T, rtol=0, atol=1e-12)
    thr.safe()
    for _ in range(10**5):
        prev = thr.thrust.copy()
        thr.step()
        if not thr.thrust.any():
            break
    # at rest exactly at the first step that brings every |T_i| below 1e-9
    assert np.max(np.abs(prev)) >= 1e-9 and np.max(np.abs(prev - gain * prev)) < 1e-9
    assert not thr.wrench.any() and thr.core.idle
    thr.step()  # idle: nothing moves
    assert not thr.thrust.any() and not thr.wrench.any()


def test_the_allocation_refuses_a_non_finite_wrench(model):
    thr = Thrusters(model.plant.vehicle.thrusters, 1e-3)
    thr.command(np.array([2000.0, 0, 0, 0, 0, 0]))
    assert thr.saturated and thr.command_thrust.any()
    for bad in (np.array([np.nan, 0, 0, 0, 0, 0]), np.zeros(5)):
        assert not thr.command(bad).any() and not thr.saturated
    B_pinv = thr.B.T @ np.linalg.inv(thr.B @ thr.B.T + 1e-6 * np.eye(6))  # damping 1e-3
    tau = np.array([10.0, -5.0, 8.0, 1.0, -1.0, 2.0])
    np.testing.assert_allclose(thr.command(tau), B_pinv @ tau, rtol=1e-12, atol=1e-12)


def numpy_encoders(q_true, t, state, counts, omega_c):
    """The encoder reading and the filtered velocity, as sim/actuators.py wrote them in numpy."""
    res = 2 * math.pi / counts
    q = np.round(q_true / res) * res
    if state is None:
        return q, np.zeros_like(q), t
    q_prev, qdot, t_prev = state
    dt = t - t_prev
    if not dt > 0:
        return state
    alpha = 1 - math.exp(-omega_c * dt)
    return q, qdot + alpha * ((q - q_prev) / dt - qdot), t


def test_the_encoders_quantize_and_filter_as_their_formula(model):
    act = JointActuators(model.tau_max, counts_per_rev=2**10, velocity_cutoff_hz=30.0)
    rng = np.random.default_rng(1)
    state, t = None, 0.0
    for k in range(300):
        t += 0.0 if k % 17 == 5 else float(rng.uniform(1e-3, 5e-3))  # some repeats (dt = 0)
        q_true = np.sin(0.7 * t + np.arange(model.n)) + 1e-3 * rng.normal(size=model.n)
        act.sample(q_true, t)
        state = numpy_encoders(q_true, t, state, 2**10, 2 * math.pi * 30.0)
        assert np.array_equal(act.q, state[0]) and act.t == state[2]
        assert np.allclose(act.qdot, state[1], rtol=1e-12, atol=1e-12)
    act.sample(np.zeros(model.n + 1), t + 1.0)  # missized: ignored
    assert act.t == state[2]


def reference_read(plant, tau_m, T, thr, dist, t):
    """The backend's old Python loop over one read's plant steps (no sensors): the thruster
    lag in numpy, the disturbance at each step's midpoint rotated by R^T, the Verlet step."""
    gain = lag_gain(plant.dt, thr.time_constant)
    while plant.t + 0.5 * plant.dt <= t:
        T += gain * (thr.command_thrust - T)
        x, y, z, w = plant.qpin[3:7]
        Rt = pin.Quaternion(w, x, y, z).toRotationMatrix().T
        f = numpy_wrench(dist, plant.t + 0.5 * plant.dt)
        plant.step(tau_m, thr.B @ T, np.r_[Rt @ f[:3], Rt @ f[3:]])


def test_a_read_steps_the_plant_as_the_python_loop_did(model):
    """Thrusters commanded and then timed out, a wave, joint friction, 500 Hz and then 1 kHz
    reads across the vehicle messages' sample times: the compiled loop's state is the Python
    loop's to 1e-9 (measured: 7e-15, the same sums in another order)."""
    wave = WaveSpec(amplitude_m=0.1, period_s=3.0, direction=(1.0, 1.0, 0.0))
    backend = SimBackend(model, SimOptions(wave=wave, thruster_timeout_s=0.4), np.zeros(6), Q0)
    ref = Plant(model, backend.dt, "verlet", backend.plant.friction)
    tau_m = 0.3 * model.tau_max * np.sin(np.arange(model.n))
    worst = 0.0
    with backend:
        backend.read(0.0, 2e-3)
        ref.reset(np.zeros(6), Q0)
        T = np.zeros(backend.thrusters.count)
        times = np.r_[np.arange(1, 300) * 2e-3, 0.6 + np.arange(400) * 1e-3]
        for k, t in enumerate(times):
            tau_v = np.array([30.0, 0, -10.0, 0, 2.0, 1.0]) if k < 50 else None
            backend.write(t, 2e-3, Command(tau_m, tau_v))
            backend.read(t, 2e-3)
            reference_read(ref, backend.actuators.tau, T, backend.thrusters, backend.disturbance, t)
            assert ref.t == backend.plant.t
            worst = max(worst, np.max(np.abs(backend.plant.mu - ref.mu)),
                        np.max(np.abs(backend.plant.qpin - ref.qpin)))
        assert not backend.thrusters.command_thrust.any()  # the timeout fired
    assert worst < 1e-9


def test_advance_stops_where_a_message_is_due_and_refuses_bad_torques(model):
    plant = Plant(model, 1e-3)
    plant.reset(np.zeros(6), Q0)
    dist = Disturbance(None, None, 0.0, None).core
    tau = np.zeros(model.n)
    assert _core.advance(plant.core, None, dist, 0.0, 0.0104, 0.0035, tau) == pytest.approx(0.004)
    assert _core.advance(plant.core, None, dist, 0.004, 0.0104, 1.0, tau) == pytest.approx(0.010)
    assert _core.advance(plant.core, None, dist, 0.010, 0.0104, 1.0, tau) == 0.010  # < dt/2 left
    q, mu = plant.qpin.copy(), plant.mu.copy()
    assert _core.advance(plant.core, None, dist, 0.010, 1.0, 1.0, np.zeros(model.n + 1)) == 0.010
    bad = np.full(model.n, np.nan)  # a failed step keeps the state; the clock runs on
    assert _core.advance(plant.core, None, dist, 0.010, 0.0124, 1.0, bad) == pytest.approx(0.012)
    assert np.array_equal(plant.qpin, q) and np.array_equal(plant.mu, mu)
