"""The MCAP recorder: rotation, reading torn files, and what survives a SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from tests.support import wait_for
from tests.test_telemetry_support import fill, free_port, telemetry_config
from uvmsd.config.telemetry import McapConfig
from uvmsd.telemetry import TelemetryLink
from uvmsd.telemetry.recorder import CHANNELS, Recorder, read_messages


def _write(path_dir: Path, count: int, **cfg: float) -> Recorder:
    rec = Recorder(McapConfig(**cfg), path_dir, "t")
    rec.open()
    for i in range(count):
        rec.write(
            "/events",
            1_000_000_000 + i,
            {"name": "t", "stamp": i, "kind": "k", "source": "daemon", "i": i},
        )
        if rec.due():
            rec.open()
    rec.close()
    rec.close()
    return rec


def test_rotation_by_size_gives_complete_files(tmp_path: Path) -> None:
    rec = _write(tmp_path, 3000, rotate_mb=0.02, chunk_kb=4)
    assert len(rec.paths) >= 3
    seen = []
    for path in rec.paths:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        assert {c.topic for c in summary.channels.values()} == set(CHANNELS)
        seen += [json.loads(m.data)["i"] for m in read_messages(path)]
    assert seen == list(range(3000))


def test_a_torn_file_reads_as_a_prefix(tmp_path: Path) -> None:
    rec = _write(tmp_path, 400, chunk_kb=1)
    data = rec.paths[0].read_bytes()
    torn = tmp_path / "torn.mcap"
    previous = -1
    for cut in range(0, len(data), max(1, len(data) // 150)):
        torn.write_bytes(data[:cut])
        got = [json.loads(m.data)["i"] for m in read_messages(torn)]
        assert got == list(range(len(got)))
        assert len(got) >= previous  # more file, never fewer messages
        previous = len(got)
    assert previous >= 390


def test_sigkill_of_the_recording_process_keeps_all_but_the_last_chunk(tmp_path: Path) -> None:
    cfg = telemetry_config(free_port(), commands=False, flush_s=0.2)
    link = TelemetryLink.start(cfg, 6, record_dir=tmp_path)
    try:
        for k in range(500):
            rec = wait_claim(link)
            fill(rec, k, 6)
            link.commit()
        # the publisher drains the ring and closes chunks every flush_s: wait (on a loaded
        # machine, as long as it takes) until the file holds the first 450 records
        assert wait_for(lambda: len(_states(tmp_path)) >= 450, timeout=30.0, poll=0.05)
        pid = link.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert wait_for(lambda: not _alive(pid), timeout=10.0)
    finally:
        link.close(timeout=5.0)
        link.close()
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as f, pytest.raises(McapError):  # killed: no footer, no summary
        make_reader(f).get_summary()
    seqs = _states(tmp_path)
    assert seqs == list(range(len(seqs)))
    assert len(seqs) >= 450  # everything written before the kill is readable


def _states(directory: Path) -> list[int]:
    """``seq`` of the ``/state`` messages readable from the (torn) recording in ``directory``."""
    paths = list(directory.glob("*.mcap"))
    if not paths:
        return []
    return [json.loads(m.data)["seq"] for m in read_messages(paths[0]) if m.topic == "/state"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie until its parent reaps it: dead for this test
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_claim(link: TelemetryLink):
    """A free ring slot: the publisher frees them as it drains (wait for one, generously)."""
    deadline = time.monotonic() + 10.0
    while (rec := link.claim()) is None:
        assert time.monotonic() < deadline, "the telemetry ring never drained"
        time.sleep(0.001)
    return rec
