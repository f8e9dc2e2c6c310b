"""Edges of the controllers' Python shells that `make mutate` showed untested: the held vehicle
wrench before the first reset, an overflow in the baseline's null-space posture, the
reachability check's documented tolerances and limits, and the rejoin of an attitude that
comes back fresh across +-pi. Socket-free."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from tests.test_oracles import Q_NOMINAL, _data, _settings
from uvmsd.backend import JointMeasurement, Measurements, VehicleMeasurement
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.control import ControlSettings, StateEstimate, ToolReference, make_controller
from uvmsd.control.reach import Reach
from uvmsd.control.step import ControlStep
from uvmsd.model import build_model


@pytest.fixture(scope="module")
def model():
    return build_model(load_config(DEFAULT_CONFIG).plant)


def _state(q=Q_NOMINAL):
    return StateEstimate(eta=np.array([0.5, -0.2, 1.0, 0.05, -0.04, 0.3]), nu=np.zeros(6),
                         q=np.array(q, float), qdot=np.zeros(6))


@pytest.mark.parametrize("passive", [True, False])
def test_before_the_first_reset_the_baseline_holds_no_vehicle_wrench(model, passive):
    """Nothing commanded before a reset: no wrench at all for a passive vehicle, a zero 6-D one
    for an actuated one (the daemon reads ``tau_v`` from the first tick)."""
    c = make_controller("fixed_base", model, _settings(K_v=(0.0 if passive else 40.0,) * 6))
    if passive:
        assert c.tau_v is None
    else:
        np.testing.assert_array_equal(c.tau_v, np.zeros(6))


def test_an_overflowing_posture_is_a_non_finite_torque_not_a_warning(model):
    """A finite joint angle so large that the posture term ``-K (q - q_0)`` overflows (the 3-D
    task leaves the posture a null space): the baseline's safe output for a non-finite
    torque, with no numpy warning escaping (warnings are errors here)."""
    est = _state()
    data = _data(model, est)
    ref = ToolReference(p=data.p_e.copy(), R=data.R_e.copy())
    c = make_controller("fixed_base", model, _settings(task="position", posture_K=10.0))
    c.reset(est, ref)
    c.update_slow(0.0, est, data)
    q = est.q.copy()
    q[0] = 1e308  # finite, and so is the sum the finite check takes
    huge = StateEstimate(est.eta, est.nu, q, est.qdot)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = c.update_fast(0.002, huge, ref, data)
    assert out.fault and c.last_fault == "non-finite torque" and c.fault_count == 1


def test_the_reachability_check_keeps_its_documented_tolerances(model):
    """The daemon's check (``Reach(model)``): within 2 mm and 0.01 rad, damping 0.05, steps of
    at most 0.2 rad per joint, 60 iterations."""
    r = Reach(model)
    assert (r.tol_m, r.tol_rad, r.lam, r.max_step, r.iterations) == (2e-3, 0.01, 0.05, 0.2, 60)


def _meas(t: float, eta: np.ndarray) -> Measurements:
    v = VehicleMeasurement(eta=eta.copy(), nu=np.zeros(6), attitude_stamp=t, position_stamp=t)
    n = Q_NOMINAL.size
    return Measurements(t, v, JointMeasurement(Q_NOMINAL.copy(), np.zeros(n), np.zeros(n),
                                               np.full(n, t)))


def test_an_attitude_rejoining_across_pi_jumps_by_the_wrapped_angle(model):
    """Held at a yaw of 3.1 rad, fresh again at -3.1 rad: the rejoin is the 0.083 rad the
    vehicle turned through +-pi, not 6.2 rad."""
    step = ControlStep(model, ControlSettings())
    eta = np.array([0.0, 0.0, 1.0, 0.02, -0.03, 3.1])
    step.state(0.0, _meas(0.0, eta), stale_attitude=True)
    turned = eta.copy()
    turned[5] = -3.1
    step.state(0.002, _meas(0.002, turned))
    assert step.rejoin_step[1] == pytest.approx(2 * math.pi - 6.2, abs=1e-9)
    assert step.rejoin_step[0] == 0.0
