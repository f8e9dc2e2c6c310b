"""Strict typed config: the shipped ODIN file, defaults, and one test per class of error."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uvmsd.config import (
    Config,
    ConfigError,
    format_summary,
    load_config,
    parse_config,
    summary,
)

ODIN = Path(__file__).resolve().parents[1] / "config" / "odin.yaml"
F = "t.yaml"

# A minimal valid plant; the tests below edit one line and check the problem it causes.
MINIMAL = """\
vehicle:
  mass: 98.0
  inertia: [8, 8, 8]
  volume: 0.1
manipulator:
  links:
    - dh: {a: 0.1}
      mass: 1.0
      inertia: [0.01, 0.01, 0.01]
      volume: 0.001
"""


def edit(old: str, new: str, text: str = MINIMAL) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def problems(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(text, F)
    assert info.value.problems, "ConfigError without problems"
    return info.value.problems


def only_problem(text: str) -> str:
    found = problems(text)
    assert len(found) == 1, found
    return found[0]


# ---------------------------------------------------------------- valid files


@pytest.fixture(scope="module")
def odin() -> Config:
    return load_config(ODIN)


def test_odin_loads_and_is_trimmed(odin: Config) -> None:
    s = summary(odin)
    assert (s["dof"], s["n_joints"]) == (12, 6)
    assert s["dry_mass_kg"] == pytest.approx(108.95)
    assert abs(s["residual"]) < 1e-6
    assert s["buoyancy_mass_kg"] == pytest.approx(s["dry_mass_kg"], rel=1e-6)
    assert format_summary(odin) == (
        "odin: 6+6 DOF, dry mass 108.95 kg, weight in water +0.00 N (residual +0.0 %)"
    )
    assert odin.source == str(ODIN)
    assert len(odin.vehicle.thrusters) == 8
    assert len(odin.backend.can.joints) == len(odin.manipulator.links)


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st_, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st_ * ca, st_ * sa, a * ct],
            [st_, ct * ca, -ct * sa, a * st_],
            [0, sa, ca, d],
            [0, 0, 0, 1],
        ]
    )


def test_odin_mount_and_tool_fold_the_fixed_dh_rows(odin: Config) -> None:
    Tz = np.eye(4)
    Tz[2, 3] = 0.3
    np.testing.assert_allclose(
        odin.manipulator.mount.homogeneous, Tz @ _dh(0, 0.04145, 0.0675, math.pi), atol=1e-12
    )
    np.testing.assert_allclose(
        odin.manipulator.end_effector.homogeneous, _dh(-math.pi / 2, 0, 0.12, 0), atol=1e-12
    )


def test_odin_base_link_is_folded_into_the_vehicle(odin: Config) -> None:
    v, mount = odin.vehicle, odin.manipulator.mount.xyz
    assert v.mass == pytest.approx(98.0 + 1.85)
    np.testing.assert_allclose(
        v.center_of_gravity, (98.0 * np.array([0, 0, 0.05]) + 1.85 * mount) / 99.85, atol=1e-6
    )
    np.testing.assert_array_equal(v.center_of_buoyancy, np.zeros(3))


def test_minimal_plant_gets_defaults() -> None:
    cfg = parse_config(MINIMAL, F)
    assert cfg.name == "odin" and cfg.source == F
    assert cfg.environment.gravity == 9.81 and cfg.environment.water_density == 1025.0
    link = cfg.manipulator.links[0]
    assert link.name == "joint1"
    assert (link.joint.min, link.joint.max) == (-math.pi, math.pi)
    assert (link.joint.max_velocity, link.joint.max_torque) == (2.0, 20.0)
    assert (link.dh.a, link.dh.alpha, link.dh.d, link.dh.theta_offset) == (0.1, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(cfg.vehicle.inertia, 8 * np.eye(3))
    np.testing.assert_array_equal(link.added_mass, np.zeros((6, 6)))
    np.testing.assert_array_equal(cfg.manipulator.mount.homogeneous, np.eye(4))
    assert cfg.vehicle.thrusters == ()
    assert cfg.backend.kind == "sim" and cfg.backend.mavlink.url == "udpin:0.0.0.0:14550"
    assert cfg.loop.slow_every == 10 and cfg.control.controller == "two_time_scale"
    assert cfg.telemetry.enabled is True
    assert cfg.plant.manipulator is cfg.manipulator


def test_arrays_are_read_only_float64() -> None:
    cfg = parse_config(MINIMAL, F)
    for a in (cfg.environment.current, cfg.vehicle.inertia, cfg.vehicle.added_mass):
        assert a.dtype == np.float64 and not a.flags.writeable
    with pytest.raises(ValueError):
        cfg.vehicle.inertia[0, 0] = 1.0


def test_numbers_accept_ints_and_plain_exponents_and_thrusters_are_normalized() -> None:
    text = edit(
        "  volume: 0.1\n",
        "  volume: 1e-1\n"
        "  thrusters: [{position: [0, 0.3, 0], direction: [2, 0, 0], max_thrust: 150}]\n",
    )
    cfg = parse_config(text, F)
    assert cfg.vehicle.volume == 0.1 and isinstance(cfg.vehicle.mass, float)
    thruster = cfg.vehicle.thrusters[0]
    np.testing.assert_array_equal(thruster.direction, [1, 0, 0])
    assert thruster.time_constant == 0.2


def test_empty_file_names_the_required_sections() -> None:
    assert problems("") == [
        f"{F}:1: vehicle: expected a mapping, found nothing (required key is missing)",
        f"{F}:1: manipulator: expected a mapping, found nothing (required key is missing)",
    ]


def test_unreadable_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="expected a readable UTF-8 YAML file"):
        load_config(tmp_path / "absent.yaml")


# ---------------------------------------------------------------- one test per error class


def test_unknown_key() -> None:
    assert only_problem(edit("  volume: 0.1\n", "  volume: 0.1\n  colour: red\n")) == (
        f"{F}:5: vehicle.colour: unknown key (expected one of: mass, center_of_gravity, inertia,"
        " volume, center_of_buoyancy, added_mass, linear_damping, quadratic_damping, thrusters)"
    )


def test_wrong_type() -> None:
    assert only_problem(edit("mass: 98.0", "mass: heavy")) == (
        f"{F}:2: vehicle.mass: expected a number > 0 (kg), found a string 'heavy'"
    )
    assert only_problem(edit("mass: 98.0", "mass: true")) == (
        f"{F}:2: vehicle.mass: expected a number > 0 (kg), found a boolean true"
    )


def test_wrong_shape() -> None:
    assert only_problem(edit("inertia: [8, 8, 8]", "inertia: [8, 8]")) == (
        f"{F}:3: vehicle.inertia: expected 3 numbers or a 3x3 matrix (kg m^2), found 2 numbers"
    )


def test_non_finite_number() -> None:
    assert only_problem(edit("inertia: [8, 8, 8]", "inertia: [8, .nan, 8]")) == (
        f"{F}:3: vehicle.inertia[1]: expected a finite number, found .nan"
    )


def test_non_positive_mass() -> None:
    assert only_problem(edit("      mass: 1.0", "      mass: 0")) == (
        f"{F}:8: manipulator.links[0].mass: expected a number > 0 (kg), found 0"
    )


def test_non_positive_volume() -> None:
    assert only_problem(edit("volume: 0.001", "volume: -0.001")) == (
        f"{F}:10: manipulator.links[0].volume: expected a number > 0 (m^3), found -0.001"
    )


def test_missing_required_key_names_the_parent_line() -> None:
    assert only_problem(edit("  mass: 98.0\n", "")) == (
        f"{F}:1: vehicle.mass: expected a number > 0 (kg),"
        " found nothing (required key is missing)"
    )


def test_inertia_not_positive_definite() -> None:
    text = edit("inertia: [8, 8, 8]", "inertia: [[8, 0, 0], [0, -8, 0], [0, 0, 8]]")
    assert only_problem(text) == (
        f"{F}:3: vehicle.inertia: expected a symmetric positive definite matrix,"
        " found principal moments [-8, 8, 8]"
    )
    text = edit("inertia: [8, 8, 8]", "inertia: [[8, 1, 0], [0, 8, 0], [0, 0, 8]]")
    assert only_problem(text) == (
        f"{F}:3: vehicle.inertia: expected a symmetric matrix, found an asymmetry of 1"
    )


def test_inertia_breaks_triangle_inequality() -> None:
    assert only_problem(edit("inertia: [0.01, 0.01, 0.01]", "inertia: [0.01, 0.01, 0.03]")) == (
        f"{F}:9: manipulator.links[0].inertia: expected principal moments obeying the triangle"
        " inequality I1 + I2 >= I3, found principal moments [0.01, 0.01, 0.03]"
    )


def test_added_mass_not_symmetric_psd() -> None:
    text = edit("  volume: 0.1\n", "  volume: 0.1\n  added_mass: [49, 49, 49, 0, 0, -1]\n")
    assert only_problem(text) == (
        f"{F}:5: vehicle.added_mass: expected a symmetric positive semi-definite matrix,"
        " found eigenvalues [-1, 0, 0, 49, 49, 49]"
    )
    rows = [[0.0] * 6 for _ in range(6)]
    rows[0][1] = 2.0
    text = edit("  volume: 0.1\n", f"  volume: 0.1\n  added_mass: {rows}\n")
    assert only_problem(text) == (
        f"{F}:5: vehicle.added_mass: expected a symmetric matrix, found an asymmetry of 2"
    )


def test_joint_min_not_below_max() -> None:
    text = edit("      volume: 0.001\n", "      volume: 0.001\n      joint: {min: 1.5, max: 1.5}\n")
    assert only_problem(text) == (
        f"{F}:11: manipulator.links[0].joint.max: expected a number > min (1.5), found 1.5"
    )


def test_links_must_not_be_empty() -> None:
    text = MINIMAL.split("    - dh")[0].replace("  links:\n", "  links: []\n")
    assert only_problem(text) == (
        f"{F}:6: manipulator.links: expected a list of at least 1 item, found an empty list"
    )


def test_yaml_syntax_error() -> None:
    found = only_problem(edit("inertia: [8, 8, 8]", "inertia: [8, 8, 8"))
    assert found.startswith(f"{F}:4: expected valid YAML, found ")


def test_duplicate_key() -> None:
    assert only_problem(edit("  volume: 0.1\n", "  volume: 0.1\n  mass: 97\n")) == (
        f"{F}:5: vehicle.mass: expected each key once, found a repeat (first on line 2)"
    )


def test_several_problems_reported_at_once_in_line_order() -> None:
    text = edit("mass: 98.0", "mass: -1")
    text = edit("inertia: [0.01, 0.01, 0.01]", "inertia: [0.01, 0.01]", text)
    text = edit("dh: {a: 0.1}", "dh: {a: 0.1, alfa: 0}", text)
    assert problems(text) == [
        f"{F}:2: vehicle.mass: expected a number > 0 (kg), found -1",
        f"{F}:7: manipulator.links[0].dh.alfa: unknown key (expected one of: a, alpha, d,"
        " theta_offset)",
        f"{F}:9: manipulator.links[0].inertia: expected 3 numbers or a 3x3 matrix (kg m^2),"
        " found 2 numbers",
    ]


BACKEND = """\
backend:
  kind: {kind}
  can:
    buses: [{{name: arm, interface: socketcand, channel: can0}}]
    joints:
      - {{bus: {bus}, node_id: {node}}}
"""


def test_can_joint_names_unknown_bus() -> None:
    text = MINIMAL + BACKEND.format(kind="sim", bus="arn", node=1)
    assert only_problem(text) == (
        f"{F}:16: backend.can.joints[0].bus: expected a bus of backend.can.buses (arm), found 'arn'"
    )


def test_can_cross_checks() -> None:
    text = MINIMAL + BACKEND.format(kind="hardware", bus="arm", node=1)
    cfg = parse_config(text, F)
    np.testing.assert_array_equal(cfg.backend.can.joints[0].torque, [-30, 30])
    text += "      - {bus: arm, node_id: 1}\n"
    assert problems(text) == [
        f"{F}:15: backend.can.joints: expected 1 joints (one per manipulator link) for"
        " backend.kind hardware, found 2",
        f"{F}:17: backend.can.joints[1].node_id: expected a node id unique on bus 'arm',"
        " found 1 (as joints[0])",
    ]


def test_loop_rates_must_divide() -> None:
    assert only_problem(MINIMAL + "loop: {slow_rate_hz: 30}\n") == (
        f"{F}:11: loop.slow_rate_hz: expected fast_rate_hz (500) divided by an integer >= 1,"
        " found 30 (ratio 16.67)"
    )


def test_literal_choices() -> None:
    assert only_problem(MINIMAL + "backend: {kind: simulator}\n") == (
        f"{F}:11: backend.kind: expected one of: sim, hardware, found a string 'simulator'"
    )


# ---------------------------------------------------------------- fuzzing

_ODIN_DOC = yaml.safe_load(ODIN.read_text())
_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(),
    st.text(max_size=6),
    st.lists(st.floats(), max_size=7),
    st.lists(st.lists(st.integers(-3, 3), max_size=4), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _mutate(doc: dict, data: st.DataObject) -> None:
    """Walk into ``doc`` and replace, delete or add one entry."""
    node = doc
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        if not keys:
            return
        key = data.draw(st.sampled_from(keys))
        child = node[key]
        if isinstance(child, dict | list) and child and data.draw(st.booleans()):
            node = child
            continue
        action = data.draw(st.sampled_from(["replace", "delete", "add"]))
        if action == "replace":
            node[key] = data.draw(_leaf)
        elif action == "delete":
            del node[key]
        elif isinstance(node, dict):
            node[data.draw(st.text(min_size=1, max_size=6))] = data.draw(_leaf)
        else:
            node.append(data.draw(_leaf))
        return


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_config_raises_only_config_error(data: st.DataObject) -> None:
    doc = copy.deepcopy(_ODIN_DOC)
    for _ in range(data.draw(st.integers(1, 3))):
        _mutate(doc, data)
    try:
        parse_config(yaml.safe_dump(doc), "fuzz.yaml")
    except ConfigError as e:
        assert e.problems and all(p.startswith("fuzz.yaml:") for p in e.problems)
        assert all("\n" not in p for p in e.problems)


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=80))
def test_arbitrary_text_raises_only_config_error(text: str) -> None:
    try:
        parse_config(MINIMAL + text, "fuzz.yaml")
    except ConfigError as e:
        assert e.problems and all(p.startswith("fuzz.yaml:") for p in e.problems)


def test_volume_defaults_to_no_buoyancy_when_absent():
    """Hydrostatic keys default sensibly (docs/config.md): a body without a volume has none."""
    cfg = parse_config(
        "vehicle: {mass: 10, inertia: [1, 1, 1]}\n"
        "manipulator: {links: [{dh: {a: 0.1}, mass: 1, inertia: [0.01, 0.01, 0.01]}]}\n",
        "dry.yaml",
    )
    assert cfg.vehicle.volume == 0.0 and cfg.manipulator.links[0].volume == 0.0
