"""A stop sent to the daemon's whole process group (Ctrl-C in a terminal: SIGINT to every
process of the foreground group; systemd's KillMode=control-group: SIGTERM to every process
of the unit): the telemetry child ignores it, the daemon ramps to the safe action, records the
stop and then stops the child. Exit 0, no traceback, the MCAP whole (footer and summary) with
every tick and the STOPPING states."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.support import wait_for
from tests.test_daemon_run import _Log
from tests.test_telemetry_support import free_port
from uvmsd.bench.procs import spawn, spawn_daemon
from uvmsd.commands import DEFAULT_CONFIG
from uvmsd.daemon.modes import Mode


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_sent_to_the_process_group_is_recorded_whole(tmp_path: Path, signum: int):
    config = tmp_path / "odin.yaml"  # the default config with zenoh on a free loopback port
    config.write_text(json.dumps({"extends": str(DEFAULT_CONFIG), "telemetry": {"zenoh": {
        "listen": [f"tcp/127.0.0.1:{free_port()}"], "multicast_scouting": False}}}))
    records = tmp_path / "records"
    proc = spawn_daemon("-c", str(config), "--mission", "demo", "--record", str(records),
                        "--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE, session=True)
    log = _Log(proc)
    try:
        log.wait("to=TRACK", timeout=60.0)  # tracking the mission (however long start-up takes)
        os.killpg(proc.pid, signum)  # the group: the daemon and its telemetry child
        proc.wait(timeout=30)
        out, err = proc.stdout.read(), log.text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["final_mode"] == "STOPPING" and summary["stop_reason"] == signum.name
    assert summary["telemetry_dropped"] == 0
    assert wait_for(lambda: _group_gone(proc.pid), timeout=10.0)  # no process left behind

    (path,) = records.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # footer and summary section written
        modes = [json.loads(m.data)["mode"] for _, _, m in reader.iter_messages(topics=["/state"])]
    assert len(modes) == summary["ticks"]  # every tick, the stop ramp included
    stopping = modes.index(Mode.STOPPING)
    assert Mode.TRACK in modes[:stopping]
    assert set(modes[stopping:]) == {Mode.STOPPING}
    # the hold and the ramp ticked through (a loaded machine skips some of their deadlines)
    ramp_ticks = summary["stop_s"] * summary["fast_rate_hz"]
    assert summary["stop_s"] >= 0.4 - 0.01 and len(modes) - stopping >= 0.5 * ramp_ticks


def _mask(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1], 16)
    raise AssertionError(f"no {field} in /proc/{pid}/status")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
def test_the_telemetry_child_ignores_the_stop_signals_and_the_parent_keeps_them(tmp_path):
    from tests.test_telemetry_support import telemetry_config
    from uvmsd.telemetry import TelemetryLink

    bits = (1 << (signal.SIGINT - 1)) | (1 << (signal.SIGTERM - 1))
    parent_blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    with TelemetryLink.start(telemetry_config(free_port(), commands=False), 6, tmp_path) as link:
        assert link.pid is not None
        assert _mask(link.pid, "SigIgn") & bits == bits  # ignored ...
        assert _mask(link.pid, "SigBlk") & bits == 0  # ... not left blocked
    assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == parent_blocked  # restored here


def test_ctrl_c_while_the_daemon_is_still_starting_is_quiet():
    proc = spawn("run", "--no-telemetry", stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                 session=True)
    time.sleep(0.3)  # importing, building the model: before the daemon handles signals
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert "Traceback" not in err, err
    # 130 after "uvmsd: interrupted"; or, now and then (1 in ~15 here, cause not found), the
    # same line and then death by the signal itself (-SIGINT), still quiet; 0 on a fast
    # machine where the daemon's own handler took it (a clean stop)
    interrupted = err.strip().endswith("uvmsd: interrupted")
    assert (proc.returncode in (130, -signal.SIGINT) and interrupted) \
        or proc.returncode == 0, (proc.returncode, err)


def test_ctrl_c_while_the_commands_are_imported_ends_the_process_at_once():
    """The guard itself, deterministically: a SIGINT that lands while ``_parser`` imports the
    commands (and with them the native modules) ends the process with the one line and 130,
    never a KeyboardInterrupt raised inside an import (the SIGSEGV at exit seen once in CI)."""
    code = ("import os, signal, time\n"
            "import uvmsd.cli as cli\n"
            "def importing():\n"
            "    os.kill(os.getpid(), signal.SIGINT)\n"
            "    time.sleep(10)\n"
            "cli._parser = importing\n"
            "cli._parser_uninterrupted()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 130 and r.stderr == "uvmsd: interrupted\n", (r.returncode, r.stderr)
