"""Bad input never kills a run with a traceback: every command that reads a scenario, mission
or config file, on each malformed one, prints one clear line per problem on stderr (the file and
line where it was written) and exits non-zero. Each case is a real `uvmsd` process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from uvmsd.cli import main
from uvmsd.commands import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.config.joints import joint_angle_issues

ROOT = Path(__file__).resolve().parents[1]
HOLD = "steps:\n  - {kind: hold, duration: 1}\n"

# name -> (text, a fragment of the one expected problem); None = no file at that path
SCENARIOS = {
    "q-count": ("purpose: x\ninitial:\n  q: [0.1, 0.2, 0.3]\n",
                ":3: initial.q: expected 6 joint angles (one per manipulator link, rad), "
                "found 3 numbers"),
    "q-limit": ("purpose: x\ninitial: {q: [9, 0, 0, 0, 0, 0]}\n",
                ":2: initial.q[0]: expected an angle in [-3.05, 3.05] rad"),
    "q-nan": ("purpose: x\ninitial: {q: [.nan, 0, 0, 0, 0, 0]}\n",
              ":2: initial.q[0]: expected a finite number"),
    "eta-5": ("purpose: x\ninitial: {eta: [0, 0, 0, 0, 0]}\n", ":2: initial.eta: expected 6"),
    "unknown-key": ("purpose: x\nwings: 2\n", ":2: wings: unknown key"),
    "syntax": ("purpose: x\nreference: [\n", ": expected valid YAML, found a syntax error"),
    "type": ("purpose: x\nduration: abc\n", ":2: duration: expected a number > 0 (s)"),
    "required": ("duration: 3\n", ":1: purpose: expected a string, found nothing"),
    "top-list": ("- 1\n- 2\n", ":1: (top level): expected a mapping"),
    "binary": ("purpose: x\n\udcff\n", ":1: expected a readable UTF-8 YAML file"),
    "extends-missing": ("extends: nowhere.yaml\npurpose: x\n",
                        ":1: extends: expected a readable UTF-8 YAML file, found No such file"),
    "absent": (None, ": no such scenario (shipped: "),
}
MISSIONS = {
    "q-count": ("purpose: x\ninitial: {q: [0.1, 0.2, 0.3]}\n" + HOLD,
                ":2: initial.q: expected 6 joint angles"),
    "q-limit": ("purpose: x\ninitial: {q: [0, 0, 0, 0, 0, -9]}\n" + HOLD,
                ":2: initial.q[5]: expected an angle in [-3.05, 3.05] rad"),
    "no-steps": ("purpose: x\nsteps: []\n", ":2: steps: expected a list of at least 1 item"),
    "hold-0": ("purpose: x\nsteps:\n  - {kind: hold}\n", ":3: steps[0].duration: expected a "
               "hold duration > 0"),
    "kind": ("purpose: x\nsteps:\n  - {kind: jump, duration: 1}\n", ":3: steps[0].kind"),
    "offset-2": ("purpose: x\nsteps:\n  - {kind: move, offset: [0, 0]}\n",
                 ":3: steps[0].offset: expected 3 numbers (m), found 2 numbers"),
    "syntax": ("purpose: x\nsteps: {\n", ": expected valid YAML, found a syntax error"),
    "binary": ("purpose: x\n\udcff\n" + HOLD, ":1: expected a readable UTF-8 YAML file"),
    "absent": (None, ": no such mission (shipped: "),
}
CONFIGS = {  # laid over the default config
    "q_0-count": ("control: {q_0: [0, 0, 0]}\n", ":2: control.q_0: expected 6 joint angles"),
    "q_0-limit": ("control: {q_0: [0, 0, 0, 0, 0, 7]}\n",
                  ":2: control.q_0[5]: expected an angle in [-3.05, 3.05] rad"),
    "gains": ("control: {K_P: [1, 2, 3, 4, 5]}\n", ":2: control.K_P: expected 1 or 6 numbers"),
    "mavlink-url": ("backend: {mavlink: {url: bogus}}\n", ":2: backend.mavlink.url: expected "
                    "udpin|udpout|udp|udpbcast|tcp|tcpin:HOST:PORT or a serial device"),
    "zenoh": ("telemetry: {zenoh: {listen: [bogus]}}\n", ":2: telemetry.zenoh.listen"),
}

SCENARIO_COMMANDS = {
    "sim": ["sim", "--duration", "0.1", "--scenario"],
    "run": ["run", "--no-telemetry", "--duration", "0.5", "--scenario"],
    "sim-server": ["sim-server", "--duration", "0.5", "--scenario"],
    "check-config": ["check-config", str(DEFAULT_CONFIG), "--no-shipped", "--scenario"],
}
MISSION_COMMANDS = {
    "run": ["run", "--no-telemetry", "--duration", "0.5", "--mission"],
    "check-config": ["check-config", str(DEFAULT_CONFIG), "--no-shipped", "--mission"],
}
CONFIG_COMMANDS = {
    "check-config": ["check-config"],
    "sim": ["sim", "--scenario", "reach", "--duration", "0.1", "-c"],
    "run": ["run", "--no-telemetry", "--duration", "0.5", "-c"],
    "sim-server": ["sim-server", "--duration", "0.5", "-c"],
    "model": ["model", "--state", "STATE", "-c"],
    "telemetry": ["telemetry", "--duration", "0.5", "-c"],
}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("malformed")
    for kind, table in (("scenario", SCENARIOS), ("mission", MISSIONS)):
        for name, (text, _) in table.items():
            if text is not None:
                (tmp / f"{kind}-{name}.yaml").write_bytes(text.encode("utf-8", "surrogateescape"))
    for name, (text, _) in CONFIGS.items():
        (tmp / f"config-{name}.yaml").write_text(f"extends: {DEFAULT_CONFIG}\n{text}")
    state = {"eta": [0] * 6, "nu": [0] * 6, "q": [0] * 6, "qdot": [0] * 6}
    (tmp / "state.json").write_text(json.dumps(state))
    return tmp


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uvmsd.cli", *args], cwd=ROOT, text=True,
                          capture_output=True, timeout=120)


def _one_clear_line(r: subprocess.CompletedProcess, path: Path, fragment: str) -> None:
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.splitlines()
    assert lines == [lines[0]] and lines[0].startswith(str(path)), r.stderr
    assert fragment in lines[0], lines[0]


@pytest.mark.parametrize("command", SCENARIO_COMMANDS)
@pytest.mark.parametrize("name", SCENARIOS)
def test_every_command_on_a_malformed_scenario(files: Path, name: str, command: str):
    path = files / f"scenario-{name}.yaml"
    _one_clear_line(_run([*SCENARIO_COMMANDS[command], str(path)]), path, SCENARIOS[name][1])


@pytest.mark.parametrize("command", MISSION_COMMANDS)
@pytest.mark.parametrize("name", MISSIONS)
def test_every_command_on_a_malformed_mission(files: Path, name: str, command: str):
    path = files / f"mission-{name}.yaml"
    _one_clear_line(_run([*MISSION_COMMANDS[command], str(path)]), path, MISSIONS[name][1])


@pytest.mark.parametrize("command", CONFIG_COMMANDS)
@pytest.mark.parametrize("name", CONFIGS)
def test_every_command_on_a_malformed_config(files: Path, name: str, command: str):
    path = files / f"config-{name}.yaml"
    args = [str(files / "state.json") if a == "STATE" else a for a in CONFIG_COMMANDS[command]]
    _one_clear_line(_run([*args, str(path)]), path, CONFIGS[name][1])


@pytest.mark.parametrize("args", [
    ["sim", "--scenario", "reach", "--duration", "nan"],
    ["run", "--duration", "-1"],
    ["canhub", "--port", "99999"],
    ["sim-server", "--can-port", "70000"],
])
def test_a_bad_number_on_the_command_line_is_a_usage_error(args: list[str]):
    r = _run(args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"uvmsd {args[0]}: error: argument {args[-2]}: expected " in r.stderr


def test_check_config_checks_the_shipped_and_named_files_against_the_plant(files, capsys):
    for config in ("odin.yaml", "odin-hil.yaml"):
        assert main(["check-config", str(ROOT / "config" / config), "--json"]) == 0
        checked = json.loads(capsys.readouterr().out)["checked"]
        assert checked["scenarios"] == ["arm-swing", "circle", "current", "reach", "wave"]
        assert checked["missions"] == ["demo", "inspect"]
    # a 2-joint plant: the shipped 6-joint scenario initial postures do not fit it
    plant = files / "two-joints.yaml"
    plant.write_text(f"extends: {DEFAULT_CONFIG}\nmanipulator:\n  links:\n"
                     "    - {dh: {a: 0.1}, mass: 1.0, inertia: [0.01, 0.01, 0.01]}\n"
                     "    - {dh: {a: 0.1}, mass: 1.0, inertia: [0.01, 0.01, 0.01]}\n"
                     "postures: {home: [0.0, 0.5], stow: [0.0, -0.5]}\n"
                     "backend: {kind: sim, can: {joints: []}}\n")
    assert main(["check-config", str(plant)]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err and all(": initial.q: expected 2 joint angles" in line for line in err), err
    assert main(["check-config", str(plant), "--no-shipped"]) == 0
    capsys.readouterr()
    bad = files / "mission-q-count.yaml"
    assert main(["check-config", str(DEFAULT_CONFIG), "--mission", str(bad), "--mission",
                 "demo"]) == 1
    assert capsys.readouterr().err.splitlines() == [
        f"{bad}:2: initial.q: expected 6 joint angles (one per manipulator link, rad), "
        "found 3 numbers"]
    looped = files / "looped.yaml"  # the mission loop.mission names is checked too
    looped.write_text(f"extends: {DEFAULT_CONFIG}\nloop: {{mission: {bad}}}\n")
    assert main(["check-config", str(looped), "--no-shipped"]) == 1
    assert capsys.readouterr().err.startswith(f"{bad}:2: initial.q")


def test_joint_angles_against_the_limits_with_a_margin():
    """The check a named posture uses: count, limits, and a margin inside them."""
    manipulator = load_config(DEFAULT_CONFIG).manipulator
    lo, hi = manipulator.links[1].joint.min, manipulator.links[1].joint.max
    assert list(joint_angle_issues([0.0] * 6, manipulator, ("q",))) == []
    (count,) = joint_angle_issues([0.0] * 5, manipulator, ("q",))
    assert count.at == ("q",) and count.found == "5 numbers"
    q = [0.0, hi - 0.1, 0.0, 0.0, 0.0, 0.0]
    assert list(joint_angle_issues(q, manipulator, ("q",))) == []
    (near,) = joint_angle_issues(q, manipulator, ("postures", "home"), margin=0.2,
                                 margin_name="control.joint_position_margin")
    assert near.at == ("postures", "home", 1)
    assert near.expected == (f"an angle in [{lo + 0.2:g}, {hi - 0.2:g}] rad, the limits of "
                             f"manipulator.links[1] ({manipulator.links[1].name}) (0.2 rad "
                             "inside: control.joint_position_margin)")
