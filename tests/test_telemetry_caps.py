"""Telemetry defects an independent client found: queryables answer under their own keys, no
event or command record is longer than the configured cap, command events are uniform, and
the gate's rejections are counted."""

from __future__ import annotations

import json
import time
from typing import Any

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.test_telemetry_support import fill, free_port, peer_json5, telemetry_config
from uvmsd.telemetry import TelemetryLink
from uvmsd.telemetry.commands import CommandGate, echo
from uvmsd.telemetry.encode import capped
from uvmsd.telemetry.recorder import read_messages
from uvmsd.telemetry.schemas import errors, load_schema

N = 6
KEEP = ("name", "stamp", "kind", "source")


@pytest.fixture(scope="module")
def flood(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A publisher with commands on, fed a 1 MB command and friends over zenoh, and a wildcard
    get on uvms/odin/*; returns what came back and what was recorded."""
    port = free_port()
    cfg = telemetry_config(port, commands=True)
    tmp = tmp_path_factory.mktemp("caps")
    link = TelemetryLink.start(cfg, N, record_dir=tmp)
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(peer_json5(port))))
    events: list[bytes] = []
    sub = session.declare_subscriber("uvms/odin/events", lambda s: events.append(
        s.payload.to_bytes()))
    try:
        for k in range(100):
            rec = link.claim()
            fill(rec, k, N)
            link.commit()
        time.sleep(1.0)  # the subscription and the state reach the publisher
        huge = "x" * 1_000_000
        sends = [
            ("mode", json.dumps({"mode": huge}).encode()),  # valid JSON, a 1 MB enum miss
            ("mode", huge.encode()),  # not JSON at all
            ("mode", json.dumps({"mode": "hold", "id": "i" * 1000}).encode()),  # id too long
            ("target", json.dumps({"p": [0, 0, 1], "R": [[1, 0, 0]] * 3, "duration": 1,
                                   "id": "short"}).encode()),
            ("mode", json.dumps({"mode": "hold", "id": 42}).encode()),  # accepted
        ]
        for kind, payload in sends:
            session.put(f"uvms/odin/cmd/{kind}", payload)
            time.sleep(0.1)
        replies = list(session.get("uvms/odin/*", timeout=5.0))
        deadline = time.monotonic() + 5.0
        delivered = []
        while time.monotonic() < deadline and not delivered:
            delivered = [c for c in iter(link.poll_command, None)]
            time.sleep(0.05)
        time.sleep(0.5)
        rejected = link.rejected_commands
    finally:
        sub.undeclare()
        session.close()
        link.close()
    (path,) = tmp.glob("*.mcap")
    return {
        "cap": cfg.telemetry.max_event_bytes,
        "replies": [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies if r.ok],
        "events": events,
        "messages": list(read_messages(path)),
        "delivered": delivered,
        "rejected": rejected,
        "rejected_after_close": link.rejected_commands,
    }


def test_a_wildcard_get_returns_every_queryable_under_its_own_key(flood: dict) -> None:
    keys = sorted(key for key, _ in flood["replies"])
    assert keys == ["uvms/odin/config", "uvms/odin/status"]
    by_key = dict(flood["replies"])
    assert errors(json.loads(by_key["uvms/odin/status"]), load_schema("status")) == []
    assert json.loads(by_key["uvms/odin/config"])["name"] == "odin"


def test_no_event_or_record_is_longer_than_the_cap(flood: dict) -> None:
    cap = flood["cap"]
    assert len(flood["events"]) >= 5
    assert max(len(e) for e in flood["events"]) <= cap
    recorded = [m for m in flood["messages"] if m.topic in ("/events", "/commands")]
    assert sum(m.topic == "/commands" for m in recorded) == 5
    assert max(len(m.data) for m in recorded) <= cap
    for m in recorded:
        schema = load_schema("event" if m.topic == "/events" else "command")
        assert errors(json.loads(m.data), schema) == []


def test_command_events_are_uniform_and_the_daemon_gets_the_id(flood: dict) -> None:
    events = [json.loads(e) for e in flood["events"]]
    commands = [e for e in events if e["kind"] in ("command_accepted", "command_rejected")]
    assert [e["kind"] for e in commands] == ["command_rejected"] * 4 + ["command_accepted"]
    for e in commands:
        assert {"id", "reason", "command", "key", "via"} <= set(e)
        assert isinstance(e["reason"], str) and "\n" not in e["reason"] and len(e["reason"]) < 300
    too_big, not_json, long_id, not_rotation, ok = commands
    assert "max_payload_bytes" in too_big["reason"] and too_big["truncated"]
    assert not_json["id"] is None and isinstance(not_json["command"], str)
    assert long_id["id"] == "i" * 128 and "at most 128" in long_id["reason"]
    assert not_rotation["id"] == "short" and not_rotation["command"]["R"] == [[1, 0, 0]] * 3
    assert ok["id"] == 42 and ok["command"] == {"kind": "mode", "mode": "hold", "id": 42}
    assert flood["delivered"] == [{"kind": "mode", "mode": "hold", "id": 42}]
    assert flood["rejected"] == 4 == flood["rejected_after_close"]


def test_a_schema_problem_line_stays_short_whatever_the_value() -> None:
    from uvmsd.config.telemetry import CommandsConfig

    gate = CommandGate(CommandsConfig(max_payload_bytes=1 << 20))
    payload = json.dumps({"mode": "y" * 500_000, "z" * 100_000: 1}).encode()
    with pytest.raises(Exception) as exc:
        gate.check("mode", payload, None, 0.0)
    assert len(exc.value.reason) < 300


def test_echo_shows_json_text_or_a_cut_prefix() -> None:
    assert echo(b'{"a": 1}', 100) == {"a": 1}
    assert echo(b"\xffnot json", 100) == "\ufffdnot json"
    assert echo(b"y" * 1000, 10) == "y" * 10


@settings(max_examples=200, deadline=None)
@given(
    fields=st.dictionaries(
        st.text(min_size=1, max_size=20).filter(lambda k: k not in (*KEEP, "truncated")),
        st.recursive(
            st.none() | st.booleans() | st.integers() | st.text(max_size=3000),
            lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=5),
                                                                          inner, max_size=5),
            max_leaves=20,
        ),
        max_size=6,
    ),
    cap=st.integers(min_value=512, max_value=5000),
)
def test_capped_is_valid_json_within_the_cap_keeping_what_it_must(
    fields: dict[str, Any], cap: int
) -> None:
    obj = {**fields, "name": "odin", "stamp": 1.5, "kind": "command_rejected", "source": "x"}
    data = capped(obj, cap, keep=KEEP)
    whole = json.dumps(obj, separators=(",", ":")).encode()
    value = json.loads(data)
    if len(whole) <= cap:
        assert data == whole
    else:
        assert len(data) <= cap and value["truncated"] is True
        assert {k: value[k] for k in KEEP} == {k: obj[k] for k in KEEP}
        assert set(value) == set(obj) | {"truncated"}


def test_capped_with_more_fields_than_fit_keeps_what_it_must() -> None:
    obj = {f"f{i}": "z" * 100 for i in range(200)}
    data = capped({**obj, "kind": "k"}, 600, keep=("kind",))
    assert json.loads(data) == {"kind": "k", "truncated": True}
    few = capped({**{f"f{i}": "z" * 100 for i in range(60)}, "kind": "k"}, 600, keep=("kind",))
    assert len(few) <= 600 and set(json.loads(few)) == {*(f"f{i}" for i in range(60)), "kind",
                                                         "truncated"}


def test_capped_refuses_when_the_kept_fields_alone_are_too_long() -> None:
    with pytest.raises(ValueError):
        capped({"name": "n" * 1000, "x": 1}, 512, keep=("name",))

