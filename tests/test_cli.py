"""The command line: --help everywhere, check-config, model (the docs/cli.md contract)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uvmsd.cli import DEFAULT_CONFIG, _parser, main

COMMANDS = [
    "bench", "canhub", "check-config", "model", "report", "run", "sim", "sim-server", "telemetry"
]


def test_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert all(c in out for c in COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_subcommand_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_every_registered_command_is_tested():
    sub = next(a for a in _parser()._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)


def test_check_config_ok_and_bad(tmp_path, capsys):
    assert main(["check-config", str(DEFAULT_CONFIG)]) == 0
    assert "6+6 DOF" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle: {mass: -1, volume: 0.1}\nmanipulator: {links: []}\n")
    assert main(["check-config", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "bad.yaml:1: vehicle.mass" in err and "manipulator.links" in err


def test_model_contract(tmp_path, capsys):
    states = [
        {"eta": [0, 0, 0, 0.1, -0.05, 0.3], "nu": [0.1, 0, 0, 0, 0, 0.1],
         "q": [0, -1.6, 1.2, 0, -0.8, 0], "qdot": [0, 0.1, 0, 0, 0, 0]},
        {"eta": [1, 2, 3, 0, 0, 0], "nu": [0] * 6, "q": [0] * 6, "qdot": [0] * 6},
    ]
    path = tmp_path / "state.json"
    path.write_text(json.dumps(states))
    assert main(["model", "--state", str(path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert isinstance(out, list) and len(out) == 2
    first = out[0]
    shapes = {"M": (12, 12), "h": (12,), "g": (12,), "J": (6, 12), "p_e": (3,), "R_e": (3, 3),
              "M11": (6, 6), "M12": (6, 6), "M22": (6, 6), "h1": (6,), "h2": (6,)}
    for key, shape in shapes.items():
        assert np.asarray(first[key]).shape == shape, key
    M = np.asarray(first["M"])
    np.testing.assert_allclose(np.asarray(first["M12"]), M[:6, 6:])
    np.testing.assert_allclose(np.asarray(first["h1"]), np.asarray(first["h"])[:6])
    path.write_text(json.dumps(states[0]))
    assert main(["model", "--state", str(path)]) == 0
    assert isinstance(json.loads(capsys.readouterr().out), dict)


def test_model_bad_state(tmp_path, capsys):
    path = tmp_path / "state.json"
    path.write_text(json.dumps({"eta": [0] * 5, "nu": [0] * 6, "q": [0] * 6, "qdot": [0] * 6}))
    assert main(["model", "--state", str(path)]) == 1
    assert "state.eta: expected 6 finite numbers" in capsys.readouterr().err
