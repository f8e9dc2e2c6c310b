"""`uvmsd report`: plots and a summary from a recorded run (written with the recorder)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.test_telemetry_support import fill
from uvmsd.cli import main
from uvmsd.config.telemetry import McapConfig
from uvmsd.telemetry import state_dtype
from uvmsd.telemetry.encode import state_dicts
from uvmsd.telemetry.recorder import Recorder
from uvmsd.telemetry.report import load_run, summarize

N, TICKS = 6, 1500


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s run at 500 Hz with two dropped records, events, a command and a status."""
    block = np.zeros(TICKS, state_dtype(N))
    for k in range(TICKS):
        fill(block[k, ...], k, N)
    block["ee_error"][7] = np.nan
    rows = [r for r in state_dicts(0, block) if r["seq"] not in (100, 101)]
    rec = Recorder(McapConfig(), tmp_path_factory.mktemp("run"), "odin")
    rec.open()
    t0 = 1_700_000_000 * 10**9
    for row in rows:
        rec.write("/state", t0 + int(row["t"] * 1e9), row)
    for kind in ("mode_changed", "mode_changed", "limit"):
        rec.write("/events", t0, {"name": "odin", "stamp": 1.0, "kind": kind, "source": "daemon"})
    rec.write(
        "/commands",
        t0,
        {
            "stamp": 1.0,
            "key": "uvms/odin/cmd/mode",
            "accepted": False,
            "reason": "x",
            "payload": "{}",
        },
    )
    rec.write(
        "/status",
        t0,
        {
            "name": "odin",
            "stamp": 1.0,
            "daemon": {},
            "dropped": 2,
            "commands_enabled": False,
            "recording": None,
            "queue_dropped": 0,
        },
    )
    rec.close()
    return rec.paths[0]


def test_summary_numbers(log: Path) -> None:
    s = summarize(load_run([log]))
    assert s["records"] == TICKS - 2 and s["missing_records"] == 2 and s["dropped_records"] == 2
    assert s["duration_s"] == pytest.approx((TICKS - 1) * 0.002)
    assert s["rate_hz"] == pytest.approx(500, rel=0.01)
    assert s["ee_error_max_m"] == pytest.approx(0.01, rel=1e-3)
    assert len(s["joint_torque_peak_nm"]) == N and max(s["joint_torque_peak_nm"]) <= 1.0
    assert 100 <= s["wake_p50_us"] <= 106 and s["wake_max_us"] == 106
    assert s["events"] == {"mode_changed": 2, "limit": 1}
    assert s["commands_rejected"] == 1 and s["commands_accepted"] == 0


def test_report_command_writes_plots_and_markdown(
    log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "report"
    assert main(["report", str(log), "-o", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    names = {Path(p).name for p in result["images"]}
    assert names == {"tool_error.png", "vehicle.png", "joint_torques.png", "timing.png"}
    for name in names:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "summary.md").read_text()
    assert "| ee_error_rms_m |" in text and "![timing](timing.png)" in text


def test_report_of_a_missing_file_fails(tmp_path: Path) -> None:
    assert main(["report", str(tmp_path / "nope.mcap")]) == 1
