"""Closed loop on the simulated ODIN (lock-step): the `reach` scenario converges, torques stay
within limits, and every controller runs through the same interface and CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uvmsd.cli import main
from uvmsd.closedloop import run
from uvmsd.scenario import load_scenario, scenario_names


@pytest.fixture(scope="module")
def reach(cfg):
    return run(cfg, load_scenario("reach"), "two_time_scale")


def test_reach_converges(reach, cfg):
    """0.3 m move in 2 s on a passive, noisy-sensed vehicle: the tool settles within 5 mm of the
    target (final second) and never strays more than 3 cm while moving."""
    summary, trace = reach
    assert summary["faults"] == 0
    assert summary["ee_final_error_m"] < 0.005  # measured 3.9 mm
    assert summary["ee_max_error_m"] < 0.03  # measured 11.5 mm
    err = trace.arrays()["ee_error"]
    # it settles after the move: the last 50 samples' mean is 0.26 of the peak (measured)
    assert err[-50:].mean() < 0.5 * err.max()


def test_torques_within_limits(reach, cfg):
    from uvmsd.model import build_model

    tau_max = build_model(cfg.plant).tau_max
    taus = reach[1].arrays()["tau_m"]
    assert np.all(np.abs(taus) <= tau_max + 1e-12)
    assert reach[0]["max_joint_torque_nm"] <= tau_max.max()


@pytest.mark.parametrize("controller", ["no_damping", "fixed_base"])
def test_baselines_run_through_the_same_interface(cfg, controller):
    summary, _ = run(cfg, load_scenario("reach"), controller, duration=1.0)
    assert summary["controller"] == controller
    assert summary["faults"] == 0
    assert np.isfinite(summary["ee_rms_error_m"])


def test_fixed_base_loses_the_tool_when_the_vehicle_moves(cfg, reach):
    """The fixed-base baseline tracks in the vehicle frame: the vehicle's recoil becomes tool
    error, which the paper's controller compensates."""
    fixed, _ = run(cfg, load_scenario("reach"), "fixed_base")
    # measured: 81 mm RMS against 4.3 mm (19x)
    assert fixed["ee_rms_error_m"] > 6.0 * reach[0]["ee_rms_error_m"]


def test_every_shipped_scenario_parses_and_states_its_purpose():
    names = scenario_names()
    assert {"reach", "circle", "arm-swing", "wave", "current"} <= set(names)
    for name in names:
        assert load_scenario(name).purpose


def test_cli_sim_json(capsys):
    assert main(["sim", "--scenario", "reach", "--duration", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("ee_rms_error_m", "ee_max_error_m", "ee_rms_orientation_error_rad",
                "vehicle_drift_rms_m", "vehicle_velocity_rms", "vehicle_attitude_rms_rad",
                "max_joint_torque_nm", "saturation_fraction", "real_time_factor"):
        assert key in out
