"""What a crash leaves: SIGKILL the running daemon and read back the MCAP record it wrote."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.test_telemetry_support import free_port
from uvmsd.commands import DEFAULT_CONFIG
from uvmsd.telemetry.recorder import read_messages

ROOT = Path(__file__).resolve().parents[1]


def _config(tmp_path: Path) -> Path:
    """The default ODIN config with zenoh on a free loopback port and 0.2 s MCAP flushes."""
    text = DEFAULT_CONFIG.read_text().replace(
        "telemetry:\n  enabled: true",
        "telemetry:\n  enabled: true\n"
        f"  zenoh: {{listen: [tcp/127.0.0.1:{free_port()}], multicast_scouting: false}}\n"
        "  mcap: {flush_s: 0.2}",
    )
    path = tmp_path / "odin.yaml"
    path.write_text(text)
    return path


def test_sigkill_of_the_daemon_leaves_a_readable_record(tmp_path: Path) -> None:
    records = tmp_path / "records"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvmsd.cli", "run", "-c", str(_config(tmp_path)),
         "--mission", "demo", "--record", str(records), "--duration", "60"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not list(records.glob("*.mcap")):
            time.sleep(0.1)
        time.sleep(2.0)  # a couple of seconds of records, several flushed chunks
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    time.sleep(1.0)  # the publisher notices its parent is gone and exits
    (path,) = records.glob("*.mcap")
    states = [json.loads(m.data) for m in read_messages(path) if m.topic == "/state"]
    assert len(states) >= 250  # > 0.5 s of 500 Hz ticks survived
    seqs = [s["seq"] for s in states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # a gap-free prefix
