"""Config overlays (`extends: FILE`): mappings merged, everything else replaced, every problem
at the file and line where its key was written, cycles and missing bases reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from uvmsd.config import ConfigError, engine, load_config
from uvmsd.scenario import load_scenario
from uvmsd.telemetry.encode import dumps

CONFIG = Path(__file__).resolve().parents[1] / "config"

BASE = """\
name: base
vehicle:
  mass: 98.0
  inertia: [8, 8, 8]
  volume: 0.1
manipulator:
  mount: {xyz: [0, 0, 0.3]}
  links:
    - {dh: {a: 0.1}, mass: 1.0, inertia: [0.01, 0.01, 0.01], volume: 0.001}
    - {dh: {a: 0.2}, mass: 1.0, inertia: [0.01, 0.01, 0.01], volume: 0.001}
loop:
  fast_rate_hz: 500
  slow_rate_hz: 50
  watchdog: {joint_timeout_ticks: 5, vehicle_timeout_s: 2.0}
"""


def write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def problems(path: Path) -> list[str]:
    with pytest.raises(ConfigError) as e:
        load_config(path)
    return e.value.problems


def test_sections_merge_key_by_key_and_lists_and_scalars_are_replaced(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    top = write(tmp_path, "top.yaml", """\
extends: base.yaml
name: top
manipulator:
  links:
    - {dh: {a: 0.3}, mass: 2.0, inertia: [0.02, 0.02, 0.02], volume: 0.002}
loop:
  slow_rate_hz: 25
  watchdog: {joint_timeout_ticks: 9}
""")
    cfg = load_config(top)
    assert cfg.name == "top" and cfg.source == str(top)
    assert [link.dh.a for link in cfg.manipulator.links] == [0.3]  # the list replaced whole
    assert list(cfg.manipulator.mount.xyz) == [0, 0, 0.3]  # the section merged: mount kept
    assert (cfg.loop.fast_rate_hz, cfg.loop.slow_rate_hz) == (500, 25)
    assert cfg.loop.watchdog.joint_timeout_ticks == 9  # merged two levels down
    assert cfg.loop.watchdog.vehicle_timeout_s == 2.0
    assert cfg.vehicle.mass == 98.0


def test_a_chain_of_bases_in_other_directories(tmp_path):
    write(tmp_path, "plants/base.yaml", BASE)
    write(tmp_path, "plants/mid.yaml", "extends: base.yaml\nloop: {slow_rate_hz: 100}\n")
    top = write(tmp_path, "site/top.yaml",
                "extends: ../plants/mid.yaml\nloop: {fast_rate_hz: 1000}\n")
    cfg = load_config(top)
    assert (cfg.loop.fast_rate_hz, cfg.loop.slow_rate_hz) == (1000, 100)
    mid = json.dumps(str(tmp_path / "plants" / "mid.yaml"))
    absolute = write(tmp_path, "abs.yaml", f"extends: {mid}\n")
    assert load_config(absolute).loop.slow_rate_hz == 100


def test_an_error_in_the_base_and_one_in_the_overlay_each_name_their_own_file_and_line(tmp_path):
    base = write(tmp_path, "base.yaml", BASE.replace("  mass: 98.0", "  mass: -1"))
    top = write(tmp_path, "top.yaml", "extends: base.yaml\nloop:\n  slow_rate_hz: 30\n")
    assert problems(top) == [
        f"{top}:3: loop.slow_rate_hz: expected fast_rate_hz (500) divided by an integer >= 1, "
        "found 30 (ratio 16.67)",
        f"{base}:3: vehicle.mass: expected a number > 0 (kg), found -1",
    ]


def test_a_key_the_overlay_writes_is_located_in_the_overlay(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    top = write(tmp_path, "top.yaml", "extends: base.yaml\n\nvehicle:\n  mass: zero\n  wings: 2\n")
    assert problems(top) == [
        f"{top}:4: vehicle.mass: expected a number > 0 (kg), found a string 'zero'",
        f"{top}:5: vehicle.wings: unknown key (expected one of: mass, center_of_gravity, "
        "inertia, volume, center_of_buoyancy, added_mass, linear_damping, quadratic_damping, "
        "thrusters)",
    ]


def test_a_key_repeated_in_the_overlay_is_still_a_repeat(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    top = write(tmp_path, "top.yaml", "extends: base.yaml\nname: a\nname: b\n")
    assert problems(top) == [f"{top}:3: name: expected each key once, found a repeat "
                             "(first on line 2)"]


def test_a_syntax_error_in_the_base_names_the_base(tmp_path):
    base = write(tmp_path, "base.yaml", BASE + "loop: [\n")
    top = write(tmp_path, "top.yaml", "extends: base.yaml\n")
    (problem,) = problems(top)
    assert problem.startswith(f"{base}:") and "expected valid YAML" in problem


@pytest.mark.parametrize("files", [
    {"a.yaml": "extends: a.yaml\n"},
    {"a.yaml": "extends: b.yaml\n", "b.yaml": "extends: ./a.yaml\n"},
])
def test_an_extends_cycle_is_one_clear_problem(tmp_path, files, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name, text in files.items():
        write(tmp_path, name, text)
    (problem,) = problems(Path("a.yaml"))
    last = list(files)[-1]
    assert problem.startswith(f"{last}:1: extends: expected a file that does not extend itself, "
                              "found a cycle (a.yaml -> "), problem
    assert problem.endswith("-> a.yaml)")


def test_a_missing_or_malformed_base_is_a_problem_at_the_extends_line(tmp_path):
    top = write(tmp_path, "top.yaml", "# site config\nextends: nowhere.yaml\n")
    assert problems(top) == [
        f"{top}:2: extends: expected a readable UTF-8 YAML file, found No such file or directory "
        f"({tmp_path / 'nowhere.yaml'})"]
    write(tmp_path, "list.yaml", "- 1\n- 2\n")
    top = write(tmp_path, "top.yaml", "extends: list.yaml\n")
    assert problems(top) == [f"{tmp_path / 'list.yaml'}:1: (top level): expected a mapping "
                             f"(the base of {top}), found 2 numbers"]
    for value, found in (("[a.yaml]", "a list of 1 item"), ("''", "a string ''"),
                         ("3", "an integer 3")):
        top = write(tmp_path, "top.yaml", f"extends: {value}\n")
        assert problems(top)[0] == (
            f"{top}:1: extends: expected a file name (relative to this file), found {found}")


def test_extends_is_a_top_level_key_only(tmp_path):
    write(tmp_path, "base.yaml", BASE)
    top = write(tmp_path, "top.yaml", "extends: base.yaml\nloop: {extends: base.yaml}\n")
    (problem,) = problems(top)
    assert problem.startswith(f"{top}:2: loop.extends: unknown key")


def test_scenarios_extend_too(tmp_path):
    write(tmp_path, "base.yaml",
          "purpose: a base\nduration: 7\nreference: {kind: circle, radius: 0.2}\n")
    top = write(tmp_path, "top.yaml", "extends: base.yaml\nreference: {radius: 0.05}\n")
    s = load_scenario(str(top))
    assert (s.duration, s.reference.kind, s.reference.radius, s.name) == (7, "circle", 0.05, "top")


def test_the_hil_config_is_the_odin_config_with_its_backend_joint_watchdog_and_no_spin():
    hil, odin = (json.loads(dumps(load_config(CONFIG / f))) for f in ("odin-hil.yaml", "odin.yaml"))
    assert hil["backend"]["kind"] == "hardware"
    assert hil["backend"]["mavlink"]["url"] == "udpin:127.0.0.1:14550"
    assert hil["loop"]["watchdog"]["joint_timeout_ticks"] == 250
    assert hil["loop"]["realtime"]["spin_us"] == 0 < odin["loop"]["realtime"]["spin_us"]
    for d in (hil, odin):
        d.pop("source")
        d["backend"].pop("kind")
        d["backend"]["mavlink"].pop("url")
        d["loop"]["watchdog"].pop("joint_timeout_ticks")
        d["loop"]["realtime"].pop("spin_us")
    assert hil == odin
    assert len((CONFIG / "odin-hil.yaml").read_text().splitlines()) < 40


# ------------------------------------------------------------------ the merge rule, fuzzed

_KEYS = st.sampled_from(["a", "b", "c", "d"])
_LEAF = st.one_of(st.integers(-5, 5), st.none(), st.lists(st.integers(0, 3), max_size=3))
_TREE = st.recursive(_LEAF, lambda inner: st.dictionaries(_KEYS, inner, max_size=4),
                     max_leaves=12)


def _reference(base: object, over: object) -> object:
    """The documented rule on plain values: mappings merge key by key, the rest is replaced."""
    if isinstance(base, dict) and isinstance(over, dict):
        return {**base, **{k: _reference(base[k], v) if k in base else v
                           for k, v in over.items()}}
    return over


@settings(max_examples=200, deadline=None)
@given(base=st.dictionaries(_KEYS, _TREE, max_size=4),
       over=st.dictionaries(_KEYS, _TREE, max_size=4))
def test_the_merge_is_the_documented_rule(base: dict, over: dict):
    nodes = [engine._compose(yaml.safe_dump(d), name) for d, name in ((base, "b"), (over, "o"))]
    merged = yaml.SafeLoader("").construct_document(engine._merge(*nodes))
    assert merged == _reference(base, over)
