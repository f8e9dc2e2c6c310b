"""The systemd units: the keys the deployment relies on, and `systemd-analyze verify`."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNITS = Path(__file__).resolve().parents[1] / "systemd"


def _unit(name: str) -> configparser.ConfigParser:
    p = configparser.ConfigParser(strict=False, interpolation=None)
    p.optionxform = str  # keys are case-sensitive
    p.read(UNITS / name)
    return p


def test_daemon_unit_has_notify_watchdog_limits_and_hardening():
    s = _unit("uvmsd.service")["Service"]
    assert s["Type"] == "notify"
    assert s["ExecStart"] == "uvmsd run -c /etc/uvmsd/uvmsd.yaml --record /var/log/uvmsd"
    assert s["LogsDirectory"] == "uvmsd"  # /var/log/uvmsd, the one writable place it records to
    assert s["KillMode"] == "mixed"  # SIGTERM to the daemon; it stops its telemetry child
    assert s["Restart"] == "on-failure"
    assert float(s["WatchdogSec"].rstrip("s")) > 0
    assert int(s["LimitRTPRIO"]) >= 80  # loop.realtime.priority default
    assert s["LimitMEMLOCK"] == "infinity"
    assert s["User"] == "uvmsd" and s["NoNewPrivileges"] == "yes"
    assert s["ProtectSystem"] == "strict"
    assert s["StateDirectory"] and s["LogsDirectory"]


def test_sim_unit_runs_the_sim_server():
    s = _unit("uvmsd-sim.service")["Service"]
    assert s["ExecStart"].startswith("uvmsd sim-server")
    unit = _unit("uvmsd-sim.service")["Unit"]
    assert "uvmsd.service" in unit["After"].split() and "Before" not in unit  # the daemon first


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze not installed (apt-get install systemd)")
def test_systemd_analyze_verify(tmp_path):
    """The units as written, but with ExecStart on this checkout's Python (verify insists the
    command exists, and `uvmsd` need not be on PATH here)."""
    for unit in UNITS.glob("*.service"):
        text = unit.read_text().replace(
            "ExecStart=uvmsd ", f"ExecStart={sys.executable} -m uvmsd.cli ")
        (tmp_path / unit.name).write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", *map(str, tmp_path.glob("*.service"))],
                       capture_output=True, text=True, timeout=60)
    problems = [line for line in (r.stdout + r.stderr).splitlines() if "uvmsd" in line]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr
