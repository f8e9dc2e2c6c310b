"""Vehicle state estimator tests: prediction between messages, latency-aware correction."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.reference_laws import nu_dot_eq51
from uvmsd.backend import VehicleMeasurement
from uvmsd.config import load_config
from uvmsd.control import ControlSettings, VehicleEstimator
from uvmsd.model import ModelData, build_model, configuration, evaluate
from uvmsd.model.kinematics import J_v

ROOT = Path(__file__).resolve().parents[1]
FAST = 0.002  # s, 500 Hz
ATT_EVERY, POS_EVERY = 25, 50  # attitude 20 Hz, position 10 Hz
LATENCY = 0.03  # s between a message's stamp and its arrival


def _messages(times, etas, nus, k, latency_ticks):
    """What the backend holds at tick k: the newest message of each kind that has arrived."""
    meas = VehicleMeasurement()
    arrived = k - latency_ticks
    if arrived < 0:
        return meas
    a = arrived - arrived % ATT_EVERY
    p = arrived - arrived % POS_EVERY
    meas.eta[3:], meas.nu[3:], meas.attitude_stamp = etas[a][3:], nus[a][3:], times[a]
    meas.eta[:3], meas.nu[:3], meas.position_stamp = etas[p][:3], nus[p][:3], times[p]
    return meas


def _track(mode, times, etas, nus, **kwargs):
    est = VehicleEstimator(mode, **kwargs)
    latency_ticks = round(LATENCY / FAST)
    errors = []
    for k, t in enumerate(times):
        out = est.update(t, _messages(times, etas, nus, k, latency_ticks), np.zeros(6), np.zeros(6))
        if k > 2 * POS_EVERY:
            e = out.eta - etas[k]
            e[3:] = (e[3:] + math.pi) % (2 * math.pi) - math.pi
            errors.append(np.linalg.norm(e))
    return np.sqrt(np.mean(np.square(errors))), out


def _constant_velocity_trajectory(T=3.0):
    nu = np.array([0.3, -0.1, 0.05, 0.0, 0.0, 0.2])  # surge, sway, heave; yaw rate
    times = np.arange(0.0, T, FAST)
    etas, eta = [], np.array([1.0, 2.0, 5.0, 0.0, 0.0, 0.5])
    for _ in times:
        etas.append(eta.copy())
        for _ in range(10):  # fine integration of Eq. 1
            eta = eta + J_v(eta) @ nu * (FAST / 10)
    return times, etas, [nu] * len(times)


def test_constant_velocity_prediction_beats_hold():
    times, etas, nus = _constant_velocity_trajectory()
    rms_hold, _ = _track("hold", times, etas, nus)
    rms_cv, out = _track("constant_velocity", times, etas, nus)
    assert rms_cv < 0.05 * rms_hold, (rms_cv, rms_hold)
    assert rms_cv < 2e-3
    assert out.attitude_age <= LATENCY + ATT_EVERY * FAST + 1e-9
    assert out.vehicle_age == max(out.attitude_age, out.position_age)
    assert out.nu_dot is None


def test_correction_at_messages_is_latency_aware():
    est = VehicleEstimator("constant_velocity")
    meas = VehicleMeasurement()
    first = est.update(0.0, meas, np.zeros(6), np.zeros(6))
    assert math.isinf(first.vehicle_age) and np.all(first.eta == 0.0)  # nothing seen: hold
    est.update(1.0, meas, np.zeros(6), np.zeros(6))
    assert np.all(est.eta == 0.0)  # no message: no extrapolation
    meas.eta[:] = [10.0, 0, 0, 0, 0, 0]
    meas.nu[:] = [1.0, 0, 0, 0, 0, 0]
    meas.position_stamp = 0.95  # stamped 50 ms ago
    meas.attitude_stamp = 0.98
    out = est.update(1.0, meas, np.zeros(6), np.zeros(6))
    assert out.eta[0] == pytest.approx(10.05)  # predicted forward from the stamp
    assert out.position_age == pytest.approx(0.05) and out.attitude_age == pytest.approx(0.02)
    out = est.update(1.01, meas, np.zeros(6), np.zeros(6))  # same message: only predicted
    assert out.eta[0] == pytest.approx(10.06)
    hold = VehicleEstimator("hold")
    assert hold.update(1.0, meas, np.zeros(6), np.zeros(6)).eta[0] == 10.0
    blended = VehicleEstimator("hold", blend=0.5)
    blended.update(0.0, VehicleMeasurement(), np.zeros(6), np.zeros(6))
    assert blended.update(1.0, meas, np.zeros(6), np.zeros(6)).eta[0] == pytest.approx(5.0)


def test_prediction_stops_after_max_prediction_and_rejects_nan():
    est = VehicleEstimator("constant_velocity", max_prediction=0.2)
    meas = VehicleMeasurement()
    meas.nu[0] = 1.0
    meas.position_stamp = meas.attitude_stamp = 0.0
    est.update(0.0, meas, np.zeros(6), np.zeros(6))
    assert est.update(5.0, meas, np.zeros(6), np.zeros(6)).eta[0] == pytest.approx(0.2)
    bad = VehicleMeasurement()
    bad.eta[0] = math.nan
    bad.position_stamp = 6.0
    out = est.update(6.0, bad, np.zeros(6), np.zeros(6))
    assert est.rejected == 1 and np.isfinite(out.eta).all()


def test_model_prediction_beats_constant_velocity():
    """The arm accelerates a passive vehicle (Eq. 51); the model mode predicts nu with it."""
    model = build_model(load_config(ROOT / "config" / "odin.yaml").plant)
    q = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0])
    qdot = np.zeros(6)
    eta, nu = np.zeros(6), np.zeros(6)
    times = np.arange(0.0, 1.0, FAST)
    etas, nus, datas, q_ddots = [], [], [], []
    for t in times:
        q_ddot = 3.0 * np.sin(2 * math.pi * 1.5 * t + np.arange(6))  # rad/s^2
        data = ModelData(model)
        evaluate(model, data, configuration(eta, q), np.concatenate([nu, qdot]))
        etas.append(eta.copy())
        nus.append(nu.copy())
        nu_dot = nu_dot_eq51(data, q_ddot, None)
        datas.append(data)
        q_ddots.append(q_ddot)
        nu = nu + nu_dot * FAST
        eta = eta + J_v(eta) @ nu * FAST
        qdot = qdot + q_ddot * FAST
        q = q + qdot * FAST
    latency_ticks = round(LATENCY / FAST)
    rms = {}
    for mode in ("constant_velocity", "model"):
        est = VehicleEstimator(mode)
        errors = []
        for k, t in enumerate(times):
            prev = max(k - 1, 0)
            out = est.update(t, _messages(times, etas, nus, k, latency_ticks), q, qdot,
                             data=datas[prev], q_ddot=q_ddots[prev])
            if k > 2 * POS_EVERY:
                errors.append(np.linalg.norm(out.nu - nus[k]))
        rms[mode] = math.sqrt(np.mean(np.square(errors)))
    assert out.nu_dot is not None
    assert rms["model"] < 0.3 * rms["constant_velocity"], rms


def test_from_settings():
    est = VehicleEstimator.from_settings(
        ControlSettings(vehicle_prediction="model", prediction_blend=0.5, max_prediction=0.3)
    )
    assert (est.mode, est.blend, est.max_prediction) == ("model", 0.5, 0.3)
    default = VehicleEstimator()
    assert (default.mode, default.blend, default.max_prediction) == (
        "constant_velocity", 1.0, ControlSettings().max_prediction)
    with pytest.raises(ValueError) as err:
        VehicleEstimator("kalman")  # type: ignore[arg-type]
    assert str(err.value) == "mode: expected hold, constant_velocity or model, found 'kalman'"
    for blend in (0.0, 1.5, math.nan):
        with pytest.raises(ValueError) as err:
            VehicleEstimator(blend=blend)
        assert str(err.value) == f"blend: expected (0, 1], found {blend}"
    assert VehicleEstimator(blend=1.0).blend == 1.0


def test_update_passes_the_joints_and_eq51_takes_the_vehicle_wrench():
    """``update`` hands the joints and their age through untouched (age 0 by default); in
    ``model`` mode ``nu_dot`` is Eq. 51 with the previous tick's model, joint acceleration and
    vehicle wrench, and without a model (the first tick) no prediction is made, nothing
    raises."""
    model = build_model(load_config(ROOT / "config" / "odin.yaml").plant)
    q, qdot = np.array([0.1, 1.8, 1.0, 1.3, 1.3, -1.0]), np.linspace(-0.3, 0.2, 6)
    data = evaluate(model, ModelData(model), configuration(np.zeros(6), q), np.zeros(12))
    meas = VehicleMeasurement()
    meas.attitude_stamp = meas.position_stamp = 0.0
    q_ddot, tau_v = np.full(6, 2.0), np.array([5.0, -3.0, 1.0, 0.0, 0.5, 1.0])
    est = VehicleEstimator("model")
    out = est.update(0.0, meas, q, qdot)
    np.testing.assert_array_equal(out.q, q)
    np.testing.assert_array_equal(out.qdot, qdot)
    assert out.joint_age == 0.0
    out = est.update(0.002, meas, q, qdot, 0.004, data=None, q_ddot=q_ddot, tau_v=tau_v)
    assert out.joint_age == 0.004
    np.testing.assert_array_equal(out.nu_dot, np.zeros(6))
    for wrench in (None, tau_v):
        out = est.update(0.004, meas, q, qdot, data=data, q_ddot=q_ddot, tau_v=wrench)
        want = nu_dot_eq51(data, q_ddot, None if wrench is None
                           else np.linalg.solve(data.M11, wrench))
        np.testing.assert_allclose(out.nu_dot, want, atol=1e-12)
    assert np.abs(np.linalg.solve(data.M11, tau_v)).max() > 1e-3  # the wrench shows
