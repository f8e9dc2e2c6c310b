"""The daemon's last line before the actuators and its mode machine, entry by entry (the
behaviour the lock-step tests of tests/test_daemon.py reach only in aggregate)."""

from __future__ import annotations

import math
import warnings

import numpy as np

from uvmsd.daemon import Mode, ModeMachine
from uvmsd.daemon.safety import clamp_torque, safe_torque

TAU_MAX = np.array([5.0, 5.0, 3.0, 3.0, 1.5, 1.5])


def test_clamp_sets_every_non_finite_entry_to_zero_and_clips_the_rest():
    out = np.empty(6)
    tau = np.array([math.nan, math.inf, -math.inf, 2.0, -7.0, 1e300])
    assert clamp_torque(tau, TAU_MAX, out) is False
    np.testing.assert_array_equal(out, [0.0, 0.0, 0.0, 2.0, -1.5, 1.5])
    assert clamp_torque(np.array([6.0, -6.0, 0.5, -0.5, 0.0, 1.5]), TAU_MAX, out) is True
    np.testing.assert_array_equal(out, [5.0, -5.0, 0.5, -0.5, 0.0, 1.5])


def test_safe_torque_damping_on_fresh_finite_joints_only():
    out = np.empty(6)
    qdot = np.array([0.5, -0.5, math.nan, 2.0, 1.0, -1.0])
    fresh = np.array([True, True, True, True, True, False])
    for K in (1.0, 2.0):  # K = 1 is damping too, not a special case
        safe_torque("damping", qdot, fresh, K, TAU_MAX, out)
        expected = np.clip(np.where(np.isfinite(qdot) & fresh, -K * qdot, 0.0), -TAU_MAX,
                           TAU_MAX)
        np.testing.assert_array_equal(out, expected)
    assert not np.all(out == 0.0)
    for kind, K in (("zero", 2.0), ("damping", 0.0)):
        safe_torque(kind, qdot, fresh, K, TAU_MAX, out)
        np.testing.assert_array_equal(out, np.zeros(6))


def test_safe_torque_never_warns_on_the_real_time_path():
    """An overflowing ``-K qdot`` (1e308 rad/s) counts as non-finite (zero torque), silently:
    no RuntimeWarning (the loop must not spend time in the warnings machinery, nor turn one
    into an error)."""
    out = np.empty(6)
    qdot = np.array([1e308, -1e308, math.inf, -math.inf, math.nan, 0.1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        safe_torque("damping", qdot, np.ones(6, bool), 10.0, TAU_MAX, out)
    np.testing.assert_array_equal(out, [0.0, 0.0, 0.0, 0.0, 0.0, -1.0])


def test_mode_machine_starts_in_startup_and_counts_every_refusal():
    m = ModeMachine()
    assert (m.mode, m.since, m.reason, m.refused, m.history) == (
        Mode.STARTUP, 0.0, "start-up", 0, [])
    for k in range(3):
        assert not m.go(Mode.TRACK, 0.1 * k, "not from STARTUP")
    assert m.refused == 3 and m.mode is Mode.STARTUP and m.history == []


def test_mode_history_keeps_the_first_1000_transitions():
    m = ModeMachine()
    assert m.go(Mode.WAIT_INPUTS, 0.0, "a") and m.go(Mode.HOLD, 0.0, "b")
    for k in range(1200):
        assert m.go(Mode.TRACK if k % 2 == 0 else Mode.HOLD, float(k), "c")
    assert len(m.history) == 1000
    assert m.history[-1] == (997.0, Mode.TRACK, Mode.HOLD, "c")
    assert m.mode is Mode.HOLD and m.since == 1199.0  # the mode itself goes on changing


def test_safe_gains_keep_every_joint_within_its_step_bound_at_any_posture(model):
    """``K_j dt / M*_jj`` <= SAFE_STEP at 2,000 other random postures, with the vehicle
    anywhere (the least inertia is searched, not only sampled: measured, it is below the least
    of 20,000 samples for every joint); no gain above the configured K."""
    from uvmsd.daemon.safety import SAFE_STEP, safe_gains
    from uvmsd.model import ModelData, configuration, evaluate

    dt, K = 1 / 250, 2.0
    gains = safe_gains(model, K, dt)
    assert np.all(gains <= K) and np.all(gains > 0) and np.any(gains < K)
    np.testing.assert_allclose(safe_gains(model, K, dt / 2), np.minimum(K, 2 * gains), rtol=1e-12)
    data, rng, worst = ModelData(model), np.random.default_rng(7), 0.0
    for _ in range(2000):
        q = rng.uniform(model.q_min, model.q_max)
        eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-0.5, 0.5, 3)])
        evaluate(model, data, configuration(eta, q), np.zeros(model.nv))
        worst = max(worst, float(np.max(gains * dt / np.diag(data.M_star))))
    assert worst <= SAFE_STEP * (1 + 1e-12)
