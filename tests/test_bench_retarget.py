"""`uvmsd bench retarget`: targets every 0.5 s through the real daemon and zenoh, judged on the
recorded reference; and the divided differences it judges with."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from uvmsd.bench.retarget import angular_rates, rate_steps, run
from uvmsd.control.linalg import so3_exp


def test_divided_differences_give_the_derivatives_on_jittered_ticks():
    """On a cubic sampled at jittered tick times the steps over their spacing are exactly the
    acceleration and the jerk (Hermite-Genocchi: an average of a constant)."""
    rng = np.random.default_rng(7)
    t = 1e4 + np.cumsum(0.002 + rng.uniform(-4e-4, 4e-4, 400))  # a loop clock far from 0
    a0, j = np.array([0.1, -0.2, 0.05]), np.array([0.6, 0.0, -0.8])  # |j| = 1
    s = (t - t[0])[:, None]
    p = 0.3 + 0.05 * s + a0 * s**2 / 2 + j * s**3 / 6
    steps = rate_steps(t, np.diff(p, axis=0) / np.diff(t)[:, None])
    assert math.isclose(steps["jerk"], 1.0, rel_tol=1e-5)
    assert steps["acceleration"] <= np.linalg.norm(a0 + j * s[-1]) * (1 + 1e-6)
    # a rotation at constant angular velocity: w recovered, no acceleration
    w = np.array([0.1, -0.3, 0.2])
    R = np.array([so3_exp(w * x) for x in s[:, 0]])
    rates = angular_rates(t, R)
    assert np.allclose(rates, w, atol=1e-9)
    assert rate_steps(t, rates)["acceleration"] < 1e-5


def test_retargeting_through_the_daemon_is_continuous_without_fault(tmp_path: Path):
    """4 s of targets, one every 0.5 s, over zenoh to the real daemon: every target answered,
    no fault, no abort, the reference's velocity continuous and its acceleration steps within
    the jerk limit x the tick spacing, no torque saturation; exit 0 on SIGINT."""
    r = run(seconds=4.0, interval=0.5, seed=3, workdir=tmp_path)  # the record kept on failure
    assert r["targets_sent"] == 8
    assert r["commands_accepted"] + r["commands_refused"] == r["targets_sent"], r
    assert r["commands_accepted"] >= 4, r  # random targets within 0.1 m / 0.2 rad: reachable
    assert r["faults"] == 0 and not r["fault_reasons"], r
    assert r["aborted_moves"] == 0, r
    # (a joint hold, the arm walked near a limit by a re-target's detour, is allowed: the
    # continuity is judged on the ticks under the tool controller; docs/motion.md)
    assert r["ended_in_hold"] and r["exit_code"] == 0 and not r["traceback"], r
    assert r["tool_ticks"] >= 1000, r  # of ~2,300 in the window: judged on 2 s at least
    assert r["ref_speed_max"] > 0.3 * r["limits"]["max_speed"], r  # the moves really ran
    assert r["acceleration_step_ratio"] <= 1.0 + 1e-4, r  # measured 1.0000002
    assert r["velocity_step_ratio"] <= math.sqrt(2.0), r  # measured 1.008
    assert r["angular_velocity_step_ratio"] <= math.sqrt(2.0), r  # measured 0.99
    # the angular acceleration of R_d itself (measured 0.94 over 30 s; 1.007-1.015 when ruckig
    # got the angular limits for phi unchanged)
    assert r["angular_acceleration_step_ratio"] <= 1.0 + 1e-3, r
    assert r["peak_torque_ratio"] < 0.8, r  # measured 0.36-0.48
