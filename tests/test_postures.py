"""The config's postures: parsed, validated against the joint limits with file:line errors;
scenarios and missions name their start posture; `uvmsd run --posture` checks the name."""

from __future__ import annotations

import re

import numpy as np
import pytest

from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config, parse_config
from uvmsd.config.postures import postures
from uvmsd.daemon import Daemon, RunOptions
from uvmsd.daemon.mission import load_mission, mission_names
from uvmsd.errors import ConfigError, UvmsError
from uvmsd.scenario import load_scenario, scenario_names


@pytest.fixture(scope="module")
def text():
    with open(DEFAULT_CONFIG, encoding="utf-8") as f:
        return f.read()


def _with_postures(text: str, block: str) -> str:
    start = text.index("\npostures:\n")
    end = text.index("\n\n", start + 1)
    return text[:start] + "\n" + block.rstrip("\n") + text[end:]


def _line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


def test_shipped_postures_parse_and_lie_inside_the_limits(text):
    cfg = load_config(DEFAULT_CONFIG)
    q = postures(cfg)
    assert {"home", "stow"} <= set(q)
    margin = cfg.control.joint_position_margin
    lo = np.array([link.joint.min for link in cfg.manipulator.links]) + margin
    hi = np.array([link.joint.max for link in cfg.manipulator.links]) - margin
    for value in q.values():
        assert value.shape == (6,) and np.all(lo <= value) and np.all(value <= hi)


def test_home_defaults_to_q_0_or_zero(text):
    cfg = parse_config(_with_postures(text, "postures: {}\n"), "x.yaml")
    assert np.allclose(postures(cfg)["home"], 0.0)


@pytest.mark.parametrize(("block", "needle", "key", "what"), [
    ("postures:\n  home: [1, 2, 3]\n", "home:", "postures.home", "6 joint angles"),
    ("postures:\n  home: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]\n  stow: [0, 0, 3.0, 0, 0, 0]\n",
     "stow:", "postures.stow[2]", "an angle in [-2.85, 2.85] rad"),
    ("postures:\n  home: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]\n  up: [0, 0, x, 0, 0, 0]\n",
     "up:", "postures.up[2]", "a number"),
    ("postures: [1, 2]\n", "postures:", "postures", "a mapping of names"),
])
def test_posture_errors_name_key_file_and_line(text, block, needle, key, what):
    bad = _with_postures(text, block)
    with pytest.raises(ConfigError) as err:
        parse_config(bad, "bad.yaml")
    line = _line_of(bad, needle)
    messages = str(err.value)
    assert re.search(rf"bad\.yaml:{line}: {re.escape(key)}: expected {re.escape(what)}",
                     messages), messages


def test_scenarios_and_missions_name_a_known_start_posture():
    known = set(postures(load_config(DEFAULT_CONFIG)))
    for name in scenario_names():
        assert load_scenario(name).posture in known
    for name in mission_names():
        assert load_mission(name).posture in known


def test_run_refuses_an_unknown_posture():
    with pytest.raises(UvmsError, match="posture 'nowhere'"):
        Daemon(load_config(DEFAULT_CONFIG), RunOptions(posture="nowhere", telemetry=False,
                                                       signals=False))
