"""Telemetry without a network: the ring, record encoding, schemas, command validation, config."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.test_telemetry_support import fill
from uvmsd.config import ConfigError, parse_config
from uvmsd.config.telemetry import CommandsConfig
from uvmsd.telemetry import TelemetryLink, state_dtype
from uvmsd.telemetry.commands import CommandGate, CommandRejected
from uvmsd.telemetry.encode import dumps, state_dicts
from uvmsd.telemetry.ring import Ring
from uvmsd.telemetry.schemas import TOPIC_SCHEMAS, errors, load_schema

MINIMAL = """
vehicle: {mass: 10, inertia: [1, 1, 1], volume: 0.01}
manipulator:
  links:
    - {dh: {a: 0.1}, mass: 1, inertia: [0.01, 0.01, 0.01], volume: 0.001}
"""


def test_state_dtype_fields() -> None:
    dt = state_dtype(6)
    assert dt.names == (
        "t",
        "mode",
        "flags",
        "eta",
        "nu",
        "q",
        "qdot",
        "tau_m",
        "tau_v",
        "p_e",
        "R_e",
        "p_d",
        "R_d",
        "ee_error",
        "u_slow",
        "wake_us",
        "compute_us",
    )
    assert dt["q"].shape == (6,) and dt["R_e"].shape == (9,) and dt["mode"] == np.int32
    with pytest.raises(ValueError):
        state_dtype(0)


def test_ring_claim_commit_drop_and_wrap() -> None:
    ring = Ring.create(state_dtype(2), 16)
    consumer = Ring.attach(ring.shm.name, state_dtype(2), 16)
    try:
        seen = []
        for k in range(40):
            rec = ring.claim()
            assert rec is not None
            rec["t"] = k
            ring.commit()
            if k % 5 == 4:
                seq, block = consumer.read(lag=0)
                assert list(block["t"]) == list(range(seq, seq + len(block)))
                seen += list(block["t"])
                consumer.release(len(block))
        assert seen == list(range(40))
        for _ in range(16):
            assert ring.claim() is not None
            ring.commit()
        assert ring.claim() is None and ring.dropped == 1
        ring.commit()  # no claim: nothing published
        assert consumer.pending(lag=0) == 16 and consumer.pending(lag=1) == 15
    finally:
        consumer.close()
        ring.close(unlink=True)


def test_disabled_link_is_a_noop() -> None:
    cfg = parse_config(MINIMAL + "telemetry: {enabled: false}\n", "t.yaml")
    link = TelemetryLink.start(cfg, 1)
    assert link.claim() is None and link.poll_command() is None and link.pid is None
    link.commit()
    link.event("x", a=1)
    link.status({"a": 1})
    link.timing({})
    assert link.dropped == 0
    link.close()
    link.close()


def test_state_rows_match_the_schema_and_nan_becomes_null() -> None:
    ring = np.zeros(3, state_dtype(6))
    for k in range(3):
        fill(ring[k, ...], k, 6)
    ring["ee_error"][1] = np.nan
    ring["q"][2, 3] = np.inf
    rows = state_dicts(10, ring)
    assert [r["seq"] for r in rows] == [10, 11, 12]
    assert rows[1]["ee_error"] is None and rows[2]["q"][3] is None
    assert np.allclose(rows[0]["R_e"], np.eye(3))
    schema = load_schema("state")
    for row in rows:
        text = dumps(row)
        assert errors(json.loads(text), schema) == []
    assert b"NaN" not in dumps({"x": float("nan"), "y": np.float32(2)})


def test_every_shipped_schema_parses_and_rejects_garbage() -> None:
    for name in (
        *TOPIC_SCHEMAS.values(),
        "command",
        "foxglove.FrameTransforms",
        "foxglove.SceneUpdate",
    ):
        schema = load_schema(name)
        assert schema["title"]
        assert errors(42, schema)  # every schema is an object


def test_validator_subset() -> None:
    s = {
        "type": "object",
        "properties": {
            "a": {"type": "array", "items": {"type": "number"}, "minItems": 2},
            "b": {"enum": ["x", "y"]},
            "c": {"$ref": "#/$defs/pos"},
        },
        "required": ["a"],
        "additionalProperties": False,
        "$defs": {"pos": {"type": "integer", "minimum": 0}},
    }
    assert errors({"a": [1, 2.5]}, s) == []
    assert errors({"a": [1, True]}, s)  # a boolean is not a number
    assert errors({"a": [1]}, s)
    assert errors({"a": [1, 2], "b": "z"}, s)
    assert errors({"a": [1, 2], "c": -1}, s)
    assert errors({"a": [1, 2], "d": 0}, s)
    assert errors({}, s) == ["$: missing required key 'a'"]


# ---------------------------------------------------------------- commands

CMD = CommandsConfig(
    enabled=True, max_rate_hz=2.0, workspace_radius=1.0, min_duration=0.5, max_duration=10.0
)
EYE = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
ORIGIN = np.zeros(3)


def target(**kw: object) -> bytes:
    return json.dumps({"p": [0.5, 0, 0.3], "R": EYE, "duration": 2.0, **kw}).encode()


def test_good_commands_pass_and_are_normalized() -> None:
    gate = CommandGate(CMD)
    cmd, cid = gate.check("target", target(id="a1"), ORIGIN, 0.0)
    assert cmd == {
        "kind": "target",
        "p": [0.5, 0.0, 0.3],
        "R": np.eye(3).tolist(),
        "duration": 2.0,
        "id": "a1",  # the daemon names the command in its own events
    }
    assert cid == "a1"
    cmd, cid = gate.check("mode", b'{"mode": "stop"}', None, 1.0)
    assert cmd == {"kind": "mode", "mode": "stop", "id": None} and cid is None


@pytest.mark.parametrize(
    "kind, payload, why",
    [
        ("target", b"not json", "not JSON"),
        ("target", b"\xff\xfe", "not JSON"),
        (
            "target",
            b'{"p": [NaN, 0, 0], "R": [[1,0,0],[0,1,0],[0,0,1]], "duration": 1}',
            "not JSON",
        ),
        (
            "target",
            b'{"p": [1e400, 0, 0], "R": [[1,0,0],[0,1,0],[0,0,1]], "duration": 1}',
            "finite",
        ),
        ("target", json.dumps({"p": [0, 0], "R": EYE, "duration": 1}).encode(), "items"),
        ("target", json.dumps({"p": [0, 0, 0], "R": EYE}).encode(), "duration"),
        (
            "target",
            json.dumps({"p": [0, 0, 0], "R": EYE, "duration": 1, "x": 1}).encode(),
            "unexpected",
        ),
        (
            "target",
            json.dumps(
                {"p": [0, 0, 0], "R": [[2, 0, 0], [0, 1, 0], [0, 0, 1]], "duration": 1}
            ).encode(),
            "rotation",
        ),
        (
            "target",
            json.dumps(
                {"p": [0, 0, 0], "R": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]], "duration": 1}
            ).encode(),
            "rotation",
        ),
        ("target", target(duration=0.1), "duration"),
        ("target", target(duration=11.0), "duration"),
        ("target", target(p=[2.0, 0, 0]), "workspace"),
        ("mode", b'{"mode": "dance"}', "one of"),
        ("mode", b"[]", "expected object"),
        ("joints", b"{}", "unknown command"),
    ],
)
def test_bad_commands_are_rejected(kind: str, payload: bytes, why: str) -> None:
    with pytest.raises(CommandRejected, match=why):
        CommandGate(CMD).check(kind, payload, ORIGIN, 0.0)


def test_no_state_means_no_workspace() -> None:
    with pytest.raises(CommandRejected, match="no vehicle state"):
        CommandGate(CMD).check("target", target(), None, 0.0)


def test_rate_limit_counts_only_accepted_commands() -> None:
    gate = CommandGate(CMD)
    gate.check("mode", b'{"mode": "hold"}', None, 10.0)
    with pytest.raises(CommandRejected, match="rate limited"):
        gate.check("mode", b'{"mode": "hold"}', None, 10.2)
    with pytest.raises(CommandRejected, match="one of"):  # invalid: no budget used
        gate.check("mode", b'{"mode": "x"}', None, 10.6)
    gate.check("mode", b'{"mode": "track"}', None, 10.6)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_fuzzed_payloads_never_crash(payload: bytes) -> None:
    gate = CommandGate(CMD)
    for kind in ("target", "mode"):
        try:
            cmd, _ = gate.check(kind, payload, ORIGIN, 0.0)
        except CommandRejected as exc:
            assert exc.reason
        else:
            assert cmd["kind"] == kind
            if kind == "target":
                assert all(math.isfinite(x) for x in cmd["p"])


# ---------------------------------------------------------------- config


def test_telemetry_config_defaults() -> None:
    t = parse_config(MINIMAL, "t.yaml").telemetry
    assert t.enabled and t.state_rate_hz == 50.0 and t.timing_period_s == 1.0
    assert t.zenoh.mode == "peer" and t.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert t.zenoh.connect == () and not t.zenoh.multicast_scouting and not t.zenoh.gossip
    assert not t.commands.enabled and t.mcap.enabled and t.mcap.dir == "records"


@pytest.mark.parametrize(
    "text, where",
    [
        ("telemetry: {zenoh: {listen: [127.0.0.1:7447]}}", "telemetry.zenoh.listen"),
        ("telemetry: {zenoh: {mode: client}}", "telemetry.zenoh.connect"),
        ("telemetry: {zenoh: {mode: router}}", "telemetry.zenoh.mode"),
        (
            "telemetry: {commands: {min_duration: 5, max_duration: 1}}",
            "telemetry.commands.max_duration",
        ),
        ("telemetry: {mcap: {chunk: 1}}", "telemetry.mcap.chunk"),
        ("telemetry: {state_rate_hz: 0}", "telemetry.state_rate_hz"),
    ],
)
def test_telemetry_config_errors_name_the_key(text: str, where: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(MINIMAL + text + "\n", "t.yaml")
    assert any(where in p for p in exc.value.problems), exc.value.problems


def test_log_times_are_when_the_tick_happened_however_late_the_drain() -> None:
    from uvmsd.telemetry.publisher import log_offset_ns

    # a record of the daemon's loop (CLOCK_MONOTONIC) drained 3 or 30 s late: its log time is the
    # wall-clock moment of the tick, not the drain's
    for late in (3.0, 30.0):
        t = time.monotonic() - late
        log_ns = int(t * 1e9) + log_offset_ns(t, time.time_ns())
        assert abs(log_ns - (time.time_ns() - int(late * 1e9))) < 50_000_000
    # another loop clock (here one ahead of CLOCK_MONOTONIC): its newest time is mapped onto now
    now_ns, t = time.time_ns(), time.monotonic() + 1000.0
    assert int(t * 1e9) + log_offset_ns(t, now_ns) == now_ns
