"""The publisher process end to end over zenoh on tcp/127.0.0.1 (free ports, no scouting).

One module-scoped run: a TelemetryLink fed 1.3 s of synthetic 500 Hz records, events, status,
timing and shore commands; a second zenoh session records every sample; `uvmsd telemetry` runs
beside it as a subprocess. Then the link is closed and its MCAP file read back.
"""

from __future__ import annotations

import collections
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from tests.support import wait_for
from tests.test_telemetry_support import fill, free_port, peer_json5, telemetry_config
from uvmsd.telemetry import TelemetryError, TelemetryLink
from uvmsd.telemetry.recorder import CHANNELS, read_messages
from uvmsd.telemetry.schemas import TOPIC_SCHEMAS, errors, load_schema

N = 6
TICKS = 650  # 1.3 s at 500 Hz
EYE = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


class Run:
    """What the scenario produced."""

    samples: dict[str, list[Any]]
    encodings: set[str]
    commands: list[dict[str, Any]]
    replies: dict[str, Any]
    alive: list[str]
    cli: str
    files: list[Path]
    dropped: int


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    port = free_port()
    cfg = telemetry_config(port, commands=True)
    record_dir = tmp_path_factory.mktemp("records")
    link = TelemetryLink.start(cfg, N, record_dir=record_dir)
    cli = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvmsd.cli",
            "telemetry",
            "--json",
            "--count",
            "30",
            "--duration",
            "120",
            "--connect",
            f"tcp/127.0.0.1:{port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(peer_json5(port))))
    out = Run()
    out.samples = collections.defaultdict(list)
    out.encodings = set()
    lock = threading.Lock()

    def collect(sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr).removeprefix("uvms/odin/")
        with lock:
            out.samples[topic].append(json.loads(sample.payload.to_bytes()))
            if not topic.startswith("cmd/"):  # the test's own commands are plain bytes
                out.encodings.add(str(sample.encoding))

    sub = session.declare_subscriber("uvms/odin/**", collect)
    cli_lines: list[str] = []
    cli_reader = threading.Thread(target=lambda: cli_lines.extend(cli.stdout), daemon=True)
    cli_reader.start()

    def answered() -> int:  # commands the publisher has accepted or rejected (events)
        with lock:
            return sum(e["kind"] in ("command_accepted", "command_rejected")
                       for e in out.samples["events"])

    try:
        # subscriptions propagate and the CLI connects (its start-up takes seconds on a
        # loaded machine): status until both the CLI and this session have seen one
        def connected() -> bool:
            link.status({"mode": "hold", "ok": True})
            return bool(cli_lines) and bool(out.samples["status"])

        assert wait_for(connected, timeout=60.0, poll=0.1), "the CLI never received a sample"
        out.commands = []
        puts = {
            50: ("cmd/mode", {"mode": "hold", "id": 1}),
            100: ("cmd/target", {"p": [0.5, 0.0, 1.3], "R": EYE, "duration": 2.0, "id": 2}),
            150: ("cmd/target", {"p": [0.5, 0.0, 1.3], "R": EYE, "duration": float("nan")}),
            200: ("cmd/target", {"p": [9.0, 0.0, 1.0], "R": EYE, "duration": 2.0, "id": 4}),
            250: ("cmd/mode", {"mode": "fly", "id": 5}),
            300: ("cmd/target", {"p": [0.5, 0.0, 1.3], "R": EYE, "duration": 999.0, "id": 6}),
        }
        next_t = time.perf_counter()
        for k in range(TICKS):
            rec = link.claim()
            assert rec is not None
            fill(rec, k, N)
            link.commit()
            if k == 10:
                link.event("mode_changed", mode="track", tick=np.int64(k))
                link.timing({"wake_p99_us": 150.0})
            if k in (20, 400):
                link.status({"mode": "track" if k == 20 else "hold", "ok": True})
            if k in puts:
                key, payload = puts[k]
                before = answered()
                session.put(f"uvms/odin/{key}", json.dumps(payload).encode())
                # one at a time: a stalled publisher must not see two at once (rate limit)
                assert wait_for(lambda b=before: answered() > b, timeout=30.0)
            if (cmd := link.poll_command()) is not None:
                out.commands.append(cmd)
            next_t += 0.002
            time.sleep(max(0.0, next_t - time.perf_counter()))
        deadline = time.monotonic() + 30.0
        while len(out.commands) < 2 and time.monotonic() < deadline:
            if (cmd := link.poll_command()) is not None:
                out.commands.append(cmd)
            time.sleep(0.01)
        out.replies = {}
        for topic in ("status", "config"):
            replies = list(session.get(f"uvms/odin/{topic}", timeout=10.0))
            assert replies and replies[0].ok is not None
            out.replies[topic] = (
                json.loads(replies[0].ok.payload.to_bytes()),
                str(replies[0].ok.encoding),
            )
        out.alive = [
            str(r.ok.key_expr) for r in session.liveliness().get("uvms/odin/alive", timeout=10.0)
        ]
        last = (TICKS - 1) * 0.002 - 0.02  # the last decimated state has arrived
        wait_for(lambda: any(x["t"] >= last for x in list(out.samples["state"])), timeout=30.0)
        out.dropped = link.dropped
    finally:
        link.close()
        link.close()
        sub.undeclare()
        session.close()
        try:
            cli.wait(timeout=30)
        finally:
            if cli.poll() is None:
                cli.kill()
                cli.wait()
        cli_reader.join(10.0)
    out.cli = "".join(cli_lines)
    out.files = sorted(record_dir.glob("*.mcap"))
    return out


def test_every_topic_arrives_with_json_encoding_and_valid_payloads(run: Run) -> None:
    for topic in ("state", "timing", "status", "events"):
        assert run.samples[topic], f"nothing on {topic}"
        schema = load_schema(TOPIC_SCHEMAS[topic])
        for payload in run.samples[topic]:
            assert errors(payload, schema) == [], (topic, payload)
    assert run.encodings == {"application/json"}


def test_state_is_decimated_to_the_configured_rate(run: Run) -> None:
    ts = np.array([s["t"] for s in run.samples["state"]])
    assert 55 <= len(ts) <= 70  # 1.3 s at 50 Hz
    assert np.allclose(np.diff(ts), 0.02, atol=0.0021)


def test_timing_status_and_events_carry_the_daemon_values(run: Run) -> None:
    assert run.samples["timing"][-1]["loop"] == {"wake_p99_us": 150.0}
    daemon = [s["daemon"] for s in run.samples["status"]]
    assert {"mode": "track", "ok": True} in daemon and daemon[-1] == {"mode": "hold", "ok": True}
    kinds = [e["kind"] for e in run.samples["events"]]
    ev = next(e for e in run.samples["events"] if e["kind"] == "mode_changed")
    assert ev["source"] == "daemon" and ev["tick"] == 10 and ev["mode"] == "track"
    assert "telemetry_stopped" in kinds
    assert run.samples["status"][-1]["dropped"] == 0 == run.dropped


def test_commands_are_validated_acknowledged_and_delivered(run: Run) -> None:
    assert run.commands == [  # each with the id its sender gave
        {"kind": "mode", "mode": "hold", "id": 1},
        {"kind": "target", "p": [0.5, 0.0, 1.3], "R": EYE, "duration": 2.0, "id": 2},
    ]
    events = run.samples["events"]
    accepted = [e["id"] for e in events if e["kind"] == "command_accepted"]
    rejected = {e["id"]: e["reason"] for e in events if e["kind"] == "command_rejected"}
    assert accepted == [1, 2]
    assert "not JSON" in rejected[None]  # NaN is not JSON
    assert "workspace" in rejected[4] and "one of" in rejected[5] and "duration" in rejected[6]


def test_queryables_and_liveliness(run: Run) -> None:
    status, enc = run.replies["status"]
    assert enc == "application/json" and errors(status, load_schema("status")) == []
    config, enc = run.replies["config"]
    assert enc == "application/json" and config["name"] == "odin"
    assert config["telemetry"]["commands"]["enabled"] is True
    assert len(config["manipulator"]["links"]) == N
    assert run.alive == ["uvms/odin/alive"]


def test_cli_prints_json_lines(run: Run) -> None:
    lines = [json.loads(line) for line in run.cli.splitlines()]
    assert len(lines) == 30
    assert {line["key"] for line in lines} >= {"uvms/odin/state"}
    state = next(line["value"] for line in lines if line["key"] == "uvms/odin/state")
    assert errors(state, load_schema("state")) == []


def test_mcap_channels_schemas_and_every_tick(run: Run) -> None:
    from mcap.reader import make_reader

    assert len(run.files) == 1
    with open(run.files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None  # closed cleanly: summary and footer
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert set(topics) == set(CHANNELS)
        for channel in summary.channels.values():
            assert channel.message_encoding == "json"
        for _topic, schema in topics.items():
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == schema.name
        assert topics["/tf"].name == "foxglove.FrameTransforms"
        assert topics["/scene"].name == "foxglove.SceneUpdate"
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
    assert counts["/state"] == TICKS
    assert 60 <= counts["/tf"] <= 70  # 50 Hz
    assert counts["/commands"] == 6 and counts["/scene"] >= 1
    schemas = {topic: load_schema(name) for topic, name in CHANNELS.items()}
    seqs = []
    for m in read_messages(run.files[0]):
        payload = json.loads(m.data)
        assert errors(payload, schemas[m.topic]) == [], m.topic
        if m.topic == "/state":
            seqs.append(payload["seq"])
        if m.topic == "/tf":
            frames = {t["child_frame_id"] for t in payload["transforms"]}
            assert {"ned", "vehicle", "tool"} <= frames and len(frames) == N + 3
    assert seqs == list(range(TICKS))


def test_a_taken_port_fails_start_with_a_reason(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        cfg = telemetry_config(s.getsockname()[1])
        with pytest.raises(TelemetryError, match="did not start"):
            TelemetryLink.start(cfg, N, record_dir=tmp_path)


def test_example_acl_config_is_accepted_by_zenoh() -> None:
    import dataclasses

    from uvmsd.commands import DEFAULT_CONFIG
    from uvmsd.telemetry.session import open_session

    acl = DEFAULT_CONFIG.parent / "zenoh-acl.json5"
    z = dataclasses.replace(telemetry_config(free_port()).telemetry.zenoh, config_file=str(acl))
    session = open_session(z)  # zenoh checks the access_control section when it opens
    try:
        assert str(session.info.zid())
    finally:
        session.close()
