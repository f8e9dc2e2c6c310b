"""The live view: `uvmsd run` seen by a Foxglove WebSocket client built from the protocol
specification (uvmsd.bench.wsclient: RFC 6455 over a socket, ws-protocol v1 messages; not the
SDK), commands from a client, the shipped layout, the scene."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.test_telemetry_support import fill, free_port, telemetry_config
from uvmsd.bench.wsclient import BINARY, TEXT, Closed, FoxgloveClient, frame
from uvmsd.commands import DEFAULT_CONFIG, load
from uvmsd.config import load_config
from uvmsd.errors import ConfigError
from uvmsd.model import build_model
from uvmsd.telemetry import TelemetryLink
from uvmsd.telemetry.live import TOPICS
from uvmsd.telemetry.recorder import CHANNELS, read_messages
from uvmsd.telemetry.scene import RobotScene, Trail
from uvmsd.telemetry.schemas import errors, load_schema

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "config" / "foxglove-layout.json"
N = 6
WINDOW_S = 2.0


def connect(port: int, timeout: float = 30.0) -> FoxgloveClient:
    """A client on 127.0.0.1:port once the server is up and /state, /tf, /scene advertised."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            client = FoxgloveClient("127.0.0.1", port)
            client.wait_for(("/state", "/tf", "/scene"))
            return client
        except (OSError, TimeoutError, Closed):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def collect(client: FoxgloveClient, seconds: float) -> dict[str, list[tuple[int, bytes]]]:
    """Message Data received for ``seconds``: topic -> [(receive ns, payload)]."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    end = time.monotonic() + seconds
    while (rest := end - time.monotonic()) > 0:
        try:
            got = client.handle(*client.recv(rest))
        except TimeoutError:
            break
        if got is not None:
            out.setdefault(got[0], []).append((got[1], got[2]))
    return out


@dataclasses.dataclass
class LiveRun:
    subprotocol: str
    server_info: dict[str, Any]
    channels: dict[str, dict[str, Any]]
    first_s: dict[str, float]
    received: dict[str, list[tuple[int, bytes]]]
    after_bad: dict[str, list[tuple[int, bytes]]]
    summary: dict[str, Any]
    mcap: list[Any]
    state_rate_hz: float


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> LiveRun:
    """`uvmsd run` on the default config (telemetry on, the zenoh and Foxglove ports moved to
    free ones), a spec client subscribed to /tf and /state, then malformed client frames."""
    tmp = tmp_path_factory.mktemp("live")
    port = free_port()
    text = DEFAULT_CONFIG.read_text()
    old = "foxglove: {enabled: true, host: 127.0.0.1, port: 8765}"
    assert old in text
    text = text.replace(old, f"foxglove: {{enabled: true, host: 127.0.0.1, port: {port}}}")
    text = text.replace(
        "telemetry:\n  enabled: true",
        f"telemetry:\n  enabled: true\n  zenoh: {{listen: [tcp/127.0.0.1:{free_port()}]}}",
    )
    config = tmp / "odin.yaml"
    config.write_text(text)
    records = tmp / "records"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvmsd.cli", "run", "-c", str(config), "--mission", "demo",
         "--record", str(records), "--duration", "14", "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        client = connect(port, timeout=40.0)
        start = time.monotonic()
        client.subscribe(["/tf", "/state"])
        first: dict[str, float] = {}
        received: dict[str, list[tuple[int, bytes]]] = {}
        while time.monotonic() - start < WINDOW_S + 1.0:
            try:
                got = client.handle(*client.recv(0.5))
            except TimeoutError:
                continue
            if got is not None:
                first.setdefault(got[0], time.monotonic() - start)
                received.setdefault(got[0], []).append((got[1], got[2]))
        info, channels, subprotocol = client.server_info, client.channels, client.subprotocol
        bad = [
            frame(TEXT, b"this is not json"),
            frame(TEXT, b'{"op": "frobnicate", "x": 1}'),
            frame(TEXT, b'{"op": "subscribe", "subscriptions": [{"id": "x"}]}'),
            frame(TEXT, json.dumps({"op": "advertise", "channels": [
                {"id": 1, "topic": "/cmd/mode", "encoding": "json", "schemaName": "m"}]}).encode()),
            frame(BINARY, b"\x01" + struct.pack("<I", 1) + b'{"mode": "stop"}'),
            frame(BINARY, b"\xff\x00garbage"),
            frame(TEXT, b'{"op": "subscribe", "subscriptions": [' + b" " * 3_000_000 + b"]}"),
        ]
        for data in bad:
            try:
                client.send_raw(data)
            except OSError:  # the server may drop a client that misbehaves
                break
        client.close()
        raw = FoxgloveClient("127.0.0.1", port)  # garbage below the WebSocket framing
        raw.send_raw(b"\x00\x01\x02 not a websocket frame" * 100)
        with contextlib.suppress(OSError, Closed, TimeoutError):
            for _ in range(50):  # serverInfo, advertise, then the server gives up on us
                raw.recv(1.0)
        raw.sock.close()
        with socket.create_connection(("127.0.0.1", port), timeout=2.0) as http:
            http.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # not an upgrade at all
            with contextlib.suppress(OSError):
                http.recv(1000)
        again = connect(port)
        again.subscribe(["/state"])
        after = collect(again, 1.0)
        again.close()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    (path,) = records.glob("*.mcap")
    return LiveRun(subprotocol, info, channels, first, received, after,
                   json.loads(out.strip().splitlines()[-1]), list(read_messages(path)),
                   load(None).telemetry.state_rate_hz)


def test_server_advertises_the_record_topics_with_their_schema_names(live: LiveRun) -> None:
    assert live.subprotocol in ("foxglove.websocket.v1", "foxglove.sdk.v1")
    assert live.server_info["op"] == "serverInfo"
    assert "clientPublish" not in live.server_info["capabilities"]  # commands are off by default
    names = {t: c["schemaName"] for t, c in live.channels.items()}
    assert names["/tf"] == "foxglove.FrameTransforms"
    assert names["/scene"] == "foxglove.SceneUpdate"
    assert names["/state"] == "uvms.State"
    assert set(live.channels) == set(TOPICS)
    for channel in live.channels.values():
        assert channel["encoding"] == "json"
        assert channel.get("schemaEncoding") == "jsonschema"
        assert json.loads(channel["schema"])["title"] == channel["schemaName"]


def test_tf_and_state_arrive_within_2_s_at_the_configured_rate(live: LiveRun) -> None:
    rate = live.state_rate_hz
    for topic in ("/tf", "/state"):
        assert live.first_s[topic] < 2.0
        stamps = np.array([ns for ns, _ in live.received[topic]], float) * 1e-9
        span = stamps[-1] - stamps[0]
        measured = (len(stamps) - 1) / span
        assert 0.6 * rate < measured < 1.4 * rate, (topic, measured)
    schema = load_schema("state")
    for _, data in live.received["/state"][:20]:
        assert errors(json.loads(data), schema) == []


def test_tf_is_the_chain_map_ned_vehicle_links_tool(live: LiveRun) -> None:
    msg = json.loads(live.received["/tf"][-1][1])
    assert errors(msg, load_schema("foxglove.FrameTransforms")) == []
    edges = [(t["parent_frame_id"], t["child_frame_id"]) for t in msg["transforms"]]
    links = [link.name for link in load(None).manipulator.links]
    assert edges[:2] == [("map", "ned"), ("ned", "vehicle")]
    assert edges[2:] == [("vehicle", child) for child in [*links, "tool"]]


def test_live_tf_is_byte_for_byte_the_recorded_tf(live: LiveRun) -> None:
    recorded = {m.data for m in live.mcap if m.topic == "/tf"}
    sent = [data for _, data in live.received["/tf"]]
    assert sum(data in recorded for data in sent) >= 0.9 * len(sent)


def test_bad_client_frames_neither_stop_the_server_nor_reach_the_loop(live: LiveRun) -> None:
    assert len(live.after_bad.get("/state", [])) >= 0.5 * live.state_rate_hz * 1.0 * 0.6
    s = live.summary
    assert s["refused_commands"] == 0 and s["faults"] == 0
    commands = [m for m in live.mcap if m.topic == "/commands"]
    assert commands == []  # commands off: nothing reached the gate, let alone the daemon
    kinds = {json.loads(m.data)["kind"] for m in live.mcap if m.topic == "/events"}
    assert "command_accepted" not in kinds and "live_view_started" in kinds


# ------------------------------------------------------------------ commands from a client


def _link(tmp_path: Path, **commands: Any) -> tuple[TelemetryLink, int, Any]:
    cfg = telemetry_config(free_port(), commands=True)
    t = cfg.telemetry
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(
        t, commands=dataclasses.replace(t.commands, **commands)))
    link = TelemetryLink.start(cfg, N, record_dir=tmp_path)
    return link, cfg.telemetry.foxglove.port, cfg


def _feed(link: TelemetryLink, k0: int, count: int) -> int:
    for k in range(k0, k0 + count):
        rec = link.claim()
        if rec is not None:
            fill(rec, k, N)
            link.commit()
    return k0 + count


def test_client_commands_go_through_the_gate_and_are_counted(tmp_path: Path) -> None:
    link, port, cfg = _link(tmp_path, max_rate_hz=100.0)
    try:
        k = _feed(link, 0, 50)
        client = connect(port)
        assert "clientPublish" in client.server_info["capabilities"]
        assert client.server_info["supportedEncodings"] == ["json"]
        client.subscribe(["/events"])
        client.advertise(1, "/cmd/mode", "uvms.cmd.Mode")
        client.advertise(2, "/cmd/target", "uvms.cmd.Target")
        client.advertise(3, "/somewhere/else", "x")
        time.sleep(0.3)
        eye = np.eye(3).tolist()
        sends = [
            (1, {"mode": "hold", "id": "m1"}),
            (1, {"mode": "dance", "id": "m2"}),
            (2, {"p": [50.0, 0, 1], "R": eye, "duration": 2.0, "id": 7}),
            (2, {"p": [0.5, 0.0, 1.3], "R": eye, "duration": 2.0, "id": 8}),
            (1, "x" * 1_000_000),
            (3, {"mode": "stop"}),  # not a command topic: ignored
        ]
        for channel, body in sends:
            data = body.encode() if isinstance(body, str) else json.dumps(body).encode()
            client.publish(channel, data)
            time.sleep(0.05)
        events: list[dict[str, Any]] = []
        delivered: list[dict[str, Any]] = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (len(events) < 5 or len(delivered) < 2):
            k = _feed(link, k, 5)
            for _, data in collect(client, 0.05).get("/events", []):
                event = json.loads(data)
                if event["kind"].startswith("command_"):
                    events.append(event)
            while (cmd := link.poll_command()) is not None:
                delivered.append(cmd)
        client.close()
        stats = link.stats()
    finally:
        link.close()
    assert [c["id"] for c in delivered] == ["m1", 8]
    assert delivered[0] == {"kind": "mode", "mode": "hold", "id": "m1"}
    by_id = {e["id"]: e for e in events}
    assert [e["kind"] for e in events].count("command_rejected") == 3
    assert "one of" in by_id["m2"]["reason"] and by_id["m2"]["command"]["mode"] == "dance"
    assert "workspace" in by_id[7]["reason"]
    big = by_id[None]
    assert "max_payload_bytes" in big["reason"] and big["truncated"] is True
    cap = cfg.telemetry.max_event_bytes
    for e in events:
        assert {"id", "reason", "command", "via", "key"} <= set(e) and e["via"] == "foxglove"
        assert "\n" not in e["reason"]
        assert len(json.dumps(e, separators=(",", ":"))) <= cap
    assert stats["rejected"] == 3 == link.rejected_commands  # kept after close


def test_commands_off_no_client_publish_and_nothing_delivered(tmp_path: Path) -> None:
    link, port, _ = _link(tmp_path, enabled=False)
    try:
        _feed(link, 0, 50)
        client = connect(port)
        assert "clientPublish" not in client.server_info["capabilities"]
        client.advertise(1, "/cmd/mode", "uvms.cmd.Mode")
        client.publish(1, b'{"mode": "stop"}')
        time.sleep(0.5)
        client.close()
        assert link.poll_command() is None
        assert link.rejected_commands == 0
    finally:
        link.close()


def test_a_taken_port_leaves_zenoh_and_mcap_running_and_says_why(tmp_path: Path) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        cfg = telemetry_config(free_port(), commands=False)
        t = cfg.telemetry
        taken = dataclasses.replace(t.foxglove, port=holder.getsockname()[1])
        cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(t, foxglove=taken))
        with TelemetryLink.start(cfg, N, record_dir=tmp_path) as link:
            _feed(link, 0, 100)
            time.sleep(0.3)
    (path,) = tmp_path.glob("*.mcap")
    messages = list(read_messages(path))
    assert sum(m.topic == "/state" for m in messages) == 100
    events = [json.loads(m.data) for m in messages if m.topic == "/events"]
    (why,) = [e for e in events if e["kind"] == "live_view_unavailable"]
    assert why["reason"]


# ------------------------------------------------------------------ the layout, the scene, config


def _paths(node: Any) -> list[str]:
    if isinstance(node, dict):
        out = []
        for key, value in node.items():
            if key in ("value", "topicPath") and isinstance(value, str):
                out.append(value)
            else:
                out += _paths(value)
        return out
    return [p for item in node for p in _paths(item)] if isinstance(node, list) else []


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_the_layout_shows_live_and_recorded_topics_by_fields_that_exist() -> None:
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    three_d = [v for k, v in panels.items() if k.startswith("3D!")]
    assert [p["followTf"] for p in three_d] == ["map"]
    schema_of = {"/state": "state", "/status": "status", "/events": "event"}
    paths = _paths(panels)
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic in TOPICS and topic in CHANNELS  # live and recorded alike
        field = fields.split(".")[0].split("[")[0]
        if field:
            assert field in load_schema(schema_of[topic])["properties"], path
    wanted = {"/state.ee_error", "/state.nu[0]", "/state.tau_m[5]", "/status.daemon.mode",
              "/status.daemon.faults"}
    assert wanted <= set(paths)


def test_scene_has_hull_links_target_and_paths_and_follows_its_schema() -> None:
    cfg = load(None)
    scene = RobotScene(build_model(cfg.plant))
    tool, target = Trail(spacing_s=0.1, age_s=1.0), Trail(spacing_s=0.1, age_s=1.0)
    for i in range(40):
        t = 0.05 * i
        tool.add(t, np.array([0.5, 0.0, 1.0 + 0.01 * i]))
        target.add(t, np.array([0.5, 0.0, 1.2]))
    assert len(tool.points) == 10  # one per 0.1 s, the last 1 s
    msg = scene.scene(123, np.array([0.5, 0.0, 1.2]), tool, target)
    assert errors(msg, load_schema("foxglove.SceneUpdate")) == []
    entities = {e["id"]: e for e in msg["entities"]}
    links = [link.name for link in cfg.manipulator.links]
    assert set(entities) == {"vehicle", "target", "tool", *links}
    goal = entities["target"]
    assert goal["frame_id"] == "ned"
    assert goal["spheres"][0]["pose"]["position"] == {"x": 0.5, "y": 0.0, "z": 1.2}
    strip = goal["lines"][0]
    assert strip["type"] == 0 and len(strip["points"]) == 10
    assert strip["points"][-1]["z"] == pytest.approx(1.39)
    tool.add(0.0, np.array([1.0, 1.0, 1.0]))  # time went back: a new trail
    assert list(tool.points) == [(1.0, 1.0, 1.0)]
    empty = scene.scene(1, np.full(3, np.nan))
    assert {e["id"]: e for e in empty["entities"]}["target"]["spheres"] == []


@pytest.mark.parametrize(
    "entry, needle",
    [
        ("foxglove: {enabled: true, prot: 8765}", "telemetry.foxglove.prot"),
        ("foxglove: {port: 70000}", "telemetry.foxglove.port"),
        ("foxglove: {host: '127.0.0.1:8765'}", "telemetry.foxglove.host"),
        ("foxglove: {enabled: maybe}", "telemetry.foxglove.enabled"),
    ],
)
def test_foxglove_config_is_strict_with_file_and_line(
    tmp_path: Path, entry: str, needle: str
) -> None:
    text = DEFAULT_CONFIG.read_text().replace(
        "foxglove: {enabled: true, host: 127.0.0.1, port: 8765}", entry
    )
    path = tmp_path / "odin.yaml"
    path.write_text(text)
    line = text.splitlines().index("  " + entry) + 1
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert f"{path}:{line}: {needle}" in str(exc.value)


def test_default_foxglove_config() -> None:
    f = load(None).telemetry.foxglove
    assert (f.enabled, f.host, f.port) == (True, "127.0.0.1", 8765)


def test_the_control_process_never_loads_the_sdk(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from tests.test_telemetry_support import free_port, telemetry_config\n"
        "import uvmsd.daemon\n"
        "from uvmsd.telemetry import TelemetryLink\n"
        "with TelemetryLink.start(telemetry_config(free_port()), 6, record_dir=sys.argv[1]):\n"
        "    pass\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'foxglove'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"
    (path,) = tmp_path.glob("*.mcap")
    kinds = {json.loads(m.data)["kind"] for m in read_messages(path) if m.topic == "/events"}
    assert "live_view_started" in kinds  # the telemetry process did start the server


def test_the_run_summary_counts_the_gate_rejections_of_client_commands(tmp_path: Path) -> None:
    port = free_port()
    text = DEFAULT_CONFIG.read_text().replace(
        "foxglove: {enabled: true, host: 127.0.0.1, port: 8765}",
        f"foxglove: {{enabled: true, host: 127.0.0.1, port: {port}}}\n"
        "  commands: {enabled: true}",
    ).replace(
        "telemetry:\n  enabled: true",
        f"telemetry:\n  enabled: true\n  zenoh: {{listen: [tcp/127.0.0.1:{free_port()}]}}",
    )
    config = tmp_path / "odin.yaml"
    config.write_text(text)
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvmsd.cli", "run", "-c", str(config), "--record",
         str(tmp_path / "records"), "--duration", "8", "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        client = connect(port, timeout=40.0)
        client.advertise(1, "/cmd/mode", "uvms.cmd.Mode")
        time.sleep(0.5)
        client.publish(1, b'{"mode": "dance", "id": "bad"}')  # the gate rejects it
        time.sleep(0.7)  # past the rate limit
        client.publish(1, b'{"mode": "hold", "id": "good"}')  # the daemon holds already: ok
        time.sleep(0.5)
        client.close()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    (path,) = (tmp_path / "records").glob("*.mcap")
    events = [json.loads(m.data) for m in read_messages(path) if m.topic == "/events"]
    # the daemon may refuse the valid hold itself (e.g. while it homes the arm at start): the
    # summary counts its refusals and the gate's one rejection
    refused_by_daemon = [e for e in events if e["kind"] == "command_refused"]
    assert all(e["id"] == "good" and e["reason"] for e in refused_by_daemon), refused_by_daemon
    assert summary["refused_commands"] == 1 + len(refused_by_daemon)
    verdicts = [json.loads(m.data) for m in read_messages(path) if m.topic == "/commands"]
    assert [(v["id"], v["accepted"], v["via"]) for v in verdicts] == [
        ("bad", False, "foxglove"), ("good", True, "foxglove")]
