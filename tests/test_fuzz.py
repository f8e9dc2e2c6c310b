"""Fuzzing (issue 7): the CAN MIT codec and frame handler, the MAVLink state fusion, the shore
command gate and the config loader take arbitrary input without crashing; bad input ends in a
clear error (ConfigError, CommandRejected) or a counted drop, never in a non-finite state."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from drivers.can import (
    COMMAND_BITS,
    REPLY_BITS,
    SPECIAL_FRAMES,
    CanJoints,
    JointRanges,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
)
from drivers.mavlink import MavlinkLink, quaternion_from_rpy
from uvmsd.config import ConfigError, load_config, parse_config
from uvmsd.telemetry.commands import ORTHONORMAL_TOL, CommandGate, CommandRejected

ROOT = Path(__file__).resolve().parents[1]
CFG = load_config(ROOT / "config" / "odin.yaml")
CAN_CFG = CFG.backend.can
MAV_CFG = CFG.backend.mavlink
CMD_CFG = CFG.telemetry.commands
RANGES = [JointRanges.from_config(j) for j in CAN_CFG.joints]
CMD_FIELDS = ("position", "velocity", "kp", "kd", "torque")
REPLY_FIELDS = ("position", "velocity", "torque")

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

any_float = st.floats(allow_nan=True, allow_infinity=True)
wild_float = st.one_of(any_float, st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300,
                                                   3.4e38, -0.0, 5e-324]))


def _step(lo_hi: tuple[float, float], bits: int) -> float:
    lo, hi = lo_hi
    return (hi - lo) / ((1 << bits) - 1)


# ---------------------------------------------------------------------------------- CAN codec


@st.composite
def in_range(draw: Any, r: JointRanges, fields: tuple[str, ...]) -> dict[str, float]:
    return {f: draw(st.floats(*getattr(r, f))) for f in fields}


@FUZZ
@given(st.data(), st.sampled_from(range(len(RANGES))))
def test_command_round_trip_within_quantization(data: st.DataObject, j: int) -> None:
    r = RANGES[j]
    values = data.draw(in_range(r, CMD_FIELDS))
    frame = encode_command(r, **values)
    assert len(frame) == 8 and frame not in SPECIAL_FRAMES
    decoded = dict(zip(CMD_FIELDS, decode_command(r, frame), strict=True))
    for f in CMD_FIELDS:
        step = _step(getattr(r, f), COMMAND_BITS[f])
        # the torque LSB is lowered where the frame would equal a special one
        slack = 1.5 if f == "torque" and frame[:7] == b"\xff" * 7 else 0.5
        assert abs(decoded[f] - values[f]) <= slack * step * (1 + 1e-9), f


@FUZZ
@given(st.data(), st.sampled_from(range(len(RANGES))), st.integers(0, 255))
def test_reply_round_trip_within_quantization(data: st.DataObject, j: int, node: int) -> None:
    r = RANGES[j]
    values = data.draw(in_range(r, REPLY_FIELDS))
    frame = encode_reply(r, node, **values)
    assert len(frame) == 6 and frame[0] == node
    decoded = dict(zip(REPLY_FIELDS, decode_reply(r, frame), strict=True))
    for f in REPLY_FIELDS:
        assert abs(decoded[f] - values[f]) <= 0.5 * _step(getattr(r, f), REPLY_BITS[f]) * (
            1 + 1e-9), f


@FUZZ
@given(st.sampled_from(range(len(RANGES))), st.tuples(*[wild_float] * 5))
def test_encode_any_float_is_clipped_never_special(j: int, values: tuple[float, ...]) -> None:
    r = RANGES[j]
    frame = encode_command(r, *values)
    assert len(frame) == 8 and frame not in SPECIAL_FRAMES
    for f, x, y in zip(CMD_FIELDS, values, decode_command(r, frame), strict=True):
        lo, hi = getattr(r, f)
        step = _step((lo, hi), COMMAND_BITS[f])
        assert lo - 1e-9 <= y <= hi + 1e-9
        target = 0.0 if math.isnan(x) else x  # NaN: the value nearest 0 N m / rad
        slack = 1.5 if f == "torque" else 0.5
        assert abs(y - min(max(target, lo), hi)) <= slack * step * (1 + 1e-9), f


@FUZZ
@given(st.sampled_from(range(len(RANGES))), st.binary(min_size=8, max_size=8))
def test_decode_any_bytes_is_finite_and_in_range(j: int, frame: bytes) -> None:
    r = RANGES[j]
    for f, y in zip(CMD_FIELDS, decode_command(r, frame), strict=True):
        lo, hi = getattr(r, f)
        assert math.isfinite(y) and lo - 1e-9 <= y <= hi + 1e-9
    for f, y in zip(REPLY_FIELDS, decode_reply(r, frame[:6]), strict=True):
        lo, hi = getattr(r, f)
        assert math.isfinite(y) and lo - 1e-9 <= y <= hi + 1e-9


# ---------------------------------------------------------------------------------- CAN frames

# the counters of which every received frame increments exactly one (bus_off is a sub-count of
# error_frames)
FRAME_COUNTERS = ("replies", "error_frames", "short_frames", "unknown_ids", "unknown_nodes",
                  "foreign_commands", "replies_outside_motor_mode")
_NODE_IDS = sorted({j.node_id for j in CAN_CFG.joints})
_special_ids = [CAN_CFG.reply_id, *_NODE_IDS, 0x40, 0x04, 0x44, 0x7FF]


@st.composite
def can_frames(draw: Any) -> can.Message:
    if draw(st.integers(0, 2)) == 0:  # a well-formed reply of one of our nodes
        payload = bytes([draw(st.sampled_from(_NODE_IDS))]) + draw(st.binary(min_size=5,
                                                                              max_size=7))
        return can.Message(arbitration_id=CAN_CFG.reply_id, is_extended_id=False, data=payload)
    extended = draw(st.booleans())
    ident = draw(st.one_of(st.sampled_from(_special_ids),
                           st.integers(0, (1 << 29) - 1 if extended else 0x7FF)))
    if draw(st.booleans()):  # a reply-shaped payload, maybe truncated or padded
        node = draw(st.one_of(st.sampled_from(_NODE_IDS), st.integers(0, 255)))
        payload = bytes([node]) + draw(st.binary(min_size=5, max_size=5))
        payload = (payload + draw(st.binary(max_size=2)))[: draw(st.integers(0, 8))]
    else:
        payload = draw(st.binary(max_size=8))
    return can.Message(
        arbitration_id=ident, is_extended_id=extended,
        is_remote_frame=draw(st.booleans()) and draw(st.booleans()),
        is_error_frame=draw(st.booleans()) and draw(st.booleans()),
        data=payload, dlc=draw(st.one_of(st.none(), st.integers(0, 15))),
    )


@FUZZ
@given(
    frames=st.lists(can_frames(), min_size=1, max_size=40),
    motor=st.lists(st.booleans(), min_size=len(RANGES), max_size=len(RANGES)),
    enter_age=st.floats(-1.0, 1.0),
    t0=st.floats(-1e6, 1e6),
    gaps=st.lists(st.floats(-0.01, 0.1), min_size=40, max_size=40),
)
def test_on_frame_never_raises_and_counts_every_frame_once(
    frames: list[can.Message], motor: list[bool], enter_age: float, t0: float,
    gaps: list[float]
) -> None:
    joints = CanJoints(CAN_CFG)  # no buses: _on_frame is what the Notifier thread calls
    joints.in_motor_mode[:] = motor
    joints._enter_sent[:] = t0 - enter_age
    nows = np.cumsum(gaps) + t0  # arrival times, sometimes going back a little
    n_buses = len(CAN_CFG.buses)
    for k, msg in enumerate(frames):
        before = {c: joints.counters[c] for c in (*FRAME_COUNTERS, "bus_off")}
        joints._on_frame(k % n_buses, msg, nows[k])
        delta = {c: joints.counters[c] - v for c, v in before.items()}
        assert sum(delta[c] for c in FRAME_COUNTERS) == 1, (msg, delta)
        event(next(c for c in FRAME_COUNTERS if delta[c]))
        assert delta["bus_off"] <= delta["error_frames"]
        if delta["replies"]:
            assert not msg.is_error_frame and not msg.is_remote_frame
            assert msg.arbitration_id == CAN_CFG.reply_id and len(msg.data) >= 6
    q, qd, tau, stamp = (np.zeros(joints.n) for _ in range(4))
    joints.copy_state(q, qd, tau, stamp)
    assert np.isfinite(q).all() and np.isfinite(qd).all() and np.isfinite(tau).all()
    for i, r in enumerate(RANGES):
        assert r.position[0] - 1e-9 <= q[i] <= r.position[1] + 1e-9
        assert r.torque[0] - 1e-9 <= tau[i] <= r.torque[1] + 1e-9
        if np.isfinite(stamp[i]):  # fresh state only from a joint in motor mode
            assert joints.in_motor_mode[i]
    assert joints.counters["replies"] >= int(np.isfinite(stamp).sum())


# ---------------------------------------------------------------------------------- MAVLink

_SYS = MAV_CFG.target_system
_COMP = MAV_CFG.target_component
sysids = st.one_of(st.just(_SYS), st.just(_SYS), st.just(_SYS), st.integers(0, 255))
compids = st.one_of(st.just(_COMP), st.just(_COMP), st.just(_COMP), st.integers(0, 255))
boot_ms = st.one_of(st.integers(0, 2**32 - 1), st.integers(0, 20_000))
unit_ish = st.one_of(st.floats(-1.2, 1.2), wild_float)


@st.composite
def quaternions(draw: Any, clean: bool = False) -> list[float]:
    if clean or draw(st.booleans()):  # a unit quaternion (random angles), maybe one field broken
        q = list(quaternion_from_rpy(*(draw(st.floats(-3.2, 3.2)) for _ in range(3))))
        if not clean and draw(st.booleans()):
            q[draw(st.integers(0, 3))] = draw(wild_float)
        return q
    return [draw(unit_ish) for _ in range(4)]


def _field(draw: Any, sane: st.SearchStrategy, clean: bool) -> float:
    return draw(sane if clean else st.one_of(sane, sane, wild_float))


@st.composite
def mav_messages(draw: Any) -> Any:
    kind = draw(st.sampled_from(["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                                 "ODOMETRY", "SCALED_PRESSURE2", "HEARTBEAT"]))
    clean = draw(st.booleans())  # every field plausible (the rest: each maybe wild)

    def field(sane: st.SearchStrategy) -> float:
        return _field(draw, sane, clean)

    angle = st.floats(-3.3, 3.3)
    rate = st.floats(-40, 40)
    pos = st.floats(-50, 50)
    vel = st.floats(-25, 25)
    rates = [field(rate) for _ in range(3)]
    if kind == "ATTITUDE":
        m = mavlink2.MAVLink_attitude_message(
            draw(boot_ms), *(field(angle) for _ in range(3)), *rates)
    elif kind == "ATTITUDE_QUATERNION":
        m = mavlink2.MAVLink_attitude_quaternion_message(draw(boot_ms), *draw(quaternions(clean)),
                                                         *rates)
    elif kind == "LOCAL_POSITION_NED":
        m = mavlink2.MAVLink_local_position_ned_message(
            draw(boot_ms), *(field(pos) for _ in range(3)),
            *(field(vel) for _ in range(3)))
    elif kind == "ODOMETRY":
        frames = st.one_of(st.sampled_from([mavlink2.MAV_FRAME_LOCAL_NED,
                                            mavlink2.MAV_FRAME_LOCAL_FRD,
                                            mavlink2.MAV_FRAME_BODY_FRD]), st.integers(0, 255))
        usec = st.one_of(st.integers(0, 2**64 - 1), st.integers(0, 20_000_000))
        m = mavlink2.MAVLink_odometry_message(
            draw(usec), draw(frames), draw(frames), *(field(pos) for _ in range(3)),
            draw(quaternions(clean)), *(field(vel) for _ in range(3)), *rates,
            [math.nan] * 21, [math.nan] * 21)
    elif kind == "SCALED_PRESSURE2":  # hPa: 1013 at the surface, ~2000 at 10 m
        m = mavlink2.MAVLink_scaled_pressure2_message(
            draw(boot_ms), field(st.floats(0, 1.3e6)), draw(any_float),
            draw(st.integers(-32768, 32767)))
    else:
        m = mavlink2.MAVLink_heartbeat_message(
            draw(st.integers(0, 255)), draw(st.integers(0, 255)), draw(st.integers(0, 255)),
            draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 255)), 3)
    m._header = mavlink2.MAVLink_header(m.id, srcSystem=draw(sysids), srcComponent=draw(compids))
    return m


REJECTIONS = ("rejected_nonfinite", "rejected_range", "unsupported_frames")


def _used_fields(m: Any) -> list[float]:
    kind = m.get_type()
    rates = [getattr(m, k, 0.0) for k in ("rollspeed", "pitchspeed", "yawspeed")]
    if kind == "ATTITUDE":
        return [m.roll, m.pitch, m.yaw, *rates]
    if kind == "ATTITUDE_QUATERNION":
        return [m.q1, m.q2, m.q3, m.q4, *rates]
    if kind == "LOCAL_POSITION_NED":
        return [m.x, m.y, m.z, m.vx, m.vy, m.vz]
    if kind == "ODOMETRY":
        return [*m.q, m.x, m.y, m.z, m.vx, m.vy, m.vz, *rates]
    if kind == "SCALED_PRESSURE2":
        return [m.press_abs]
    return []


def _check_fused(link: MavlinkLink, now: float) -> None:
    eta, nu = np.zeros(6), np.zeros(6)
    att, pos = link.copy_state(eta, nu)
    assert np.isfinite(eta).all() and np.isfinite(nu).all(), (eta, nu)
    assert abs(eta[3]) <= math.pi + 1e-9 and abs(eta[5]) <= math.pi + 1e-9
    assert abs(eta[4]) <= math.pi / 2 + 0.01 + 1e-9
    assert np.abs(nu[3:]).max() <= 35.0 + 1e-9
    for stamp in (att, pos):
        assert math.isnan(stamp) or stamp <= now


@FUZZ
@given(st.lists(mav_messages(), min_size=1, max_size=40), st.floats(0, 1e6),
       st.lists(st.floats(0, 0.5), min_size=40, max_size=40), st.booleans())
def test_state_fusion_never_raises_and_stays_finite(
    msgs: list[Any], t0: float, gaps: list[float], ordered: bool
) -> None:
    link = MavlinkLink(MAV_CFG, 1025.0, 9.81)  # not opened: _handle is the rx thread's fold
    now = t0
    for k, (m, gap) in enumerate(zip(msgs, gaps, strict=False)):
        now += gap
        if ordered:  # a well-behaved autopilot clock (otherwise: random, jumping, going back)
            if hasattr(m, "time_boot_ms"):
                m.time_boot_ms = 20 * (k + 1)
            if hasattr(m, "time_usec"):
                m.time_usec = 20_000 * (k + 1)
        before = dict(link.counters)
        link._handle(m, now)
        after = link.counters
        assert after["messages"] == before["messages"] + 1
        ours = m.get_srcSystem() == _SYS and (not _COMP or m.get_srcComponent() == _COMP)
        if not ours:
            assert after["other_systems"] + after["other_components"] == (
                before["other_systems"] + before["other_components"] + 1)
        elif not all(math.isfinite(x) for x in _used_fields(m)):
            # bad input is counted: non-finite, out of range (e.g. a quaternion far from unit,
            # checked before the rates), or an ODOMETRY frame we do not take
            grew = sum(after[k] - before[k] for k in REJECTIONS)
            assert grew >= 1, (m.to_dict(), before, after)
        _check_fused(link, now)
    event(f"attitude accepted: {link.attitude_time > -math.inf}")
    event(f"position accepted: {link.position_time > -math.inf}")
    if any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == _SYS
           and (not _COMP or m.get_srcComponent() == _COMP) for m in msgs):
        assert link.link_ok


def _float32(x: float) -> float:
    return math.copysign(math.inf, x) if math.isfinite(x) and abs(x) > 3.4e38 else x


@st.composite
def mav_streams(draw: Any) -> bytes:
    """Random bytes spliced with packed (float32-representable) messages, maybe corrupted."""
    mav = mavlink2.MAVLink(None, srcSystem=_SYS, srcComponent=_COMP)
    parts = []
    for _ in range(draw(st.integers(0, 6))):
        if draw(st.booleans()):
            parts.append(draw(st.binary(max_size=40)))
            continue
        m = draw(mav_messages())
        for name in m.get_fieldnames():  # float32 cannot pack a larger value: make it inf
            value = getattr(m, name)
            if isinstance(value, float):
                setattr(m, name, _float32(value))
            elif isinstance(value, list):
                setattr(m, name, [_float32(x) if isinstance(x, float) else x for x in value])
        mav.srcSystem, mav.srcComponent = m.get_srcSystem(), m.get_srcComponent()
        packet = bytearray(m.pack(mav))
        if packet and draw(st.booleans()):
            packet[draw(st.integers(0, len(packet) - 1))] ^= draw(st.integers(1, 255))
        parts.append(bytes(packet))
    return b"".join(parts)


@FUZZ
@given(mav_streams(), st.integers(1, 64))
def test_random_bytes_through_the_parser_are_counted(stream: bytes, chunk: int) -> None:
    link = MavlinkLink(MAV_CFG, 1025.0, 9.81)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True  # as mavutil's connections
    bad = got = 0
    now = 1000.0
    for i in range(0, len(stream) + 1, chunk):  # arrives in pieces, as from a socket
        for m in parser.parse_buffer(stream[i:i + chunk]) or []:
            now += 0.01
            link._handle(m, now)
            got += 1
            bad += m.get_type() == "BAD_DATA"
            _check_fused(link, now)
    assert link.counters["bad_data"] == bad
    event(f"parsed {min(got - bad, 3)}+ messages, {min(bad, 3)}+ bad")
    assert link.counters["messages"] == got - bad


# ---------------------------------------------------------------------------------- commands

# JSON integers well beyond float range (rejected as "number out of range") included
json_numbers = st.one_of(st.integers(-(2**1100), 2**1100), any_float,
                         st.sampled_from([1e308, -1e308, 1e-320, 0.0]))
json_leaf = st.one_of(st.none(), st.booleans(), json_numbers, st.text(max_size=8),
                      st.sampled_from(["hold", "track", "stop", "p", "R", "duration", "id"]))
json_values = st.recursive(
    json_leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.sampled_from(["p", "R", "duration", "id", "mode"]),
                                  st.text(max_size=4)), inner, max_size=5),
    ),
    max_leaves=20,
)


def _rotation(draw: Any) -> list[list[float]]:
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0, 0, 0])
    w, x, y, z = q / np.linalg.norm(q)
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def _sometimes(draw: Any, one_in: int) -> bool:
    return draw(st.integers(0, one_in - 1)) == 0


@st.composite
def target_commands(draw: Any) -> dict[str, Any]:
    """Near-valid targets, each part broken now and then: non-finite, huge, wrong shape."""
    number = st.one_of(st.floats(-1.5, 1.5), json_numbers)
    value: dict[str, Any] = {
        "p": draw(st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3)),
        "R": _rotation(draw),
        "duration": draw(st.floats(0.5, 120)),
    }
    if _sometimes(draw, 4):
        value["p"] = draw(st.one_of(st.lists(number, max_size=4), json_values))
    if _sometimes(draw, 4):
        value["duration"] = draw(st.one_of(st.floats(0, 150), number, json_values))
    if _sometimes(draw, 4):
        value["R"][draw(st.integers(0, 2))][draw(st.integers(0, 2))] += draw(
            st.one_of(st.floats(-1e-3, 1e-3), any_float))  # float + float: no int overflow
    if _sometimes(draw, 6):
        value["R"] = draw(st.one_of(json_values, st.lists(st.lists(number, max_size=4),
                                                          max_size=4)))
    if draw(st.booleans()):
        value["id"] = draw(st.one_of(st.text(max_size=6), st.integers(), json_values))
    if _sometimes(draw, 8):
        value[draw(st.sampled_from(["p", "R", "duration", "extra"]))] = draw(json_values)
    return value


def _dumps(value: Any) -> bytes:
    return json.dumps(value).encode()  # NaN/Infinity appear as such: not strict JSON


modes = st.one_of(st.sampled_from(["hold", "track", "stop"]), json_leaf)
payloads = st.one_of(
    st.binary(max_size=64),
    json_values.map(_dumps),
    target_commands().map(_dumps),
    target_commands().map(_dumps),
    st.fixed_dictionaries({"mode": modes}, optional={"id": json_leaf}).map(_dumps),
    st.text(max_size=40).map(lambda s: s.encode("utf-8", "surrogatepass")),
)


def _check_accepted(kind: str, command: dict[str, Any], xyz: np.ndarray | None) -> None:
    if kind == "mode":
        extra = {"name": command["name"]} if command["mode"] == "posture" else {}
        assert command == {"kind": "mode", "mode": command["mode"], "id": command["id"], **extra}
        assert command["mode"] in ("hold", "track", "stop", "home", "stow", "posture")
        return
    assert command["kind"] == "target" and xyz is not None
    assert set(command) == {"kind", "p", "R", "duration", "id"}
    p, R, duration = np.array(command["p"]), np.array(command["R"]), command["duration"]
    assert p.shape == (3,) and R.shape == (3, 3)
    assert np.isfinite(p).all() and np.isfinite(R).all() and math.isfinite(duration)
    assert np.abs(R.T @ R - np.eye(3)).max() <= ORTHONORMAL_TOL and np.linalg.det(R) > 0
    assert CMD_CFG.min_duration <= duration <= CMD_CFG.max_duration
    assert np.linalg.norm(p - xyz) <= CMD_CFG.workspace_radius
    json.dumps(command, allow_nan=False)  # publishable as an event


@FUZZ
@given(
    kinds=st.lists(st.sampled_from(["target", "mode", "target", "mode", "bogus", ""]),
                   min_size=1, max_size=8),
    bodies=st.lists(payloads, min_size=8, max_size=8),
    xyz=st.one_of(st.none(), st.just(np.zeros(3)),
                  st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3).map(np.array),
                  st.lists(st.floats(-5, 5), min_size=3, max_size=3).map(np.array)),
    gaps=st.lists(st.floats(0, 2), min_size=8, max_size=8),
)
def test_command_gate_rejects_cleanly_and_accepts_only_valid(
    kinds: list[str], bodies: list[bytes], xyz: np.ndarray | None, gaps: list[float]
) -> None:
    gate = CommandGate(CMD_CFG)
    now = 0.0
    last_accept = -math.inf
    with np.errstate(all="ignore"):
        for kind, body, gap in zip(kinds, bodies, gaps, strict=False):
            now += gap
            try:
                command, _ = gate.check(kind, body, xyz, now)
            except CommandRejected as e:
                assert e.reason and "\n" not in e.reason
                event(f"rejected: {e.reason[:20]}")
                continue
            event(f"accepted {kind}")
            assert kind in ("target", "mode")
            assert now - last_accept >= 1.0 / CMD_CFG.max_rate_hz
            last_accept = now
            _check_accepted(kind, command, xyz)


@FUZZ
@given(target_commands(), st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3))
def test_near_valid_targets(value: dict[str, Any], xyz: list[float]) -> None:
    gate = CommandGate(CMD_CFG)
    with np.errstate(all="ignore"):
        try:
            command, command_id = gate.check("target", _dumps(value), np.array(xyz), 0.0)
        except CommandRejected as e:
            assert e.reason and "\n" not in e.reason
            event(f"rejected: {e.reason[:20]}")
            return
    event("accepted")
    _check_accepted("target", command, np.array(xyz))
    assert command_id == value.get("id")


def test_the_near_valid_strategy_reaches_acceptance() -> None:
    """A sanity check of the generator above: a well-formed target is accepted."""
    gate = CommandGate(CMD_CFG)
    body = _dumps({"p": [0.3, 0.0, 0.2], "R": np.eye(3).tolist(), "duration": 2.0, "id": 7})
    command, command_id = gate.check("target", body, np.zeros(3), 0.0)
    _check_accepted("target", command, np.zeros(3))
    assert command_id == 7


# ---------------------------------------------------------------------------------- config

_SECTIONS = ["name", "environment", "vehicle", "manipulator", "control", "loop", "backend",
             "telemetry", "mass", "inertia", "volume", "links", "dh", "a", "kind", "can",
             "mavlink", "joints", "buses"]
_tokens = st.sampled_from([
    ":", ": ", "- ", "-", "\n", "\n  ", "\n    ", "  ", "\t", "[", "]", "{", "}", ",", "&a ",
    "*a", "&b ", "*b", "<<: *a", "!!int ", "!!float ", "!!str ", "!!binary ", "!!map ",
    "!!seq ", "!!python/object:os.system ", "!tag ", "? ", "|", ">", "'", '"', "#", "---",
    "...", "%YAML 1.1", "%TAG ! x", "~", "null", "true", "no", "1e999", ".nan", "-.inf", "0x1F",
    "0o17", "1_000", "2001-12-14", "9" * 400, "\x00", "\ufeff", "\x85", "\u2028", "\\",
])
yamlish = st.lists(st.one_of(_tokens, st.sampled_from(_SECTIONS), st.text(max_size=4),
                             st.from_regex(r"-?[0-9]{1,4}(\.[0-9]{1,3})?", fullmatch=True)),
                   max_size=60).map("".join)
_doc_leaf = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(),
                      st.text(max_size=6), st.sampled_from(["sim", "hardware", "arm"]))
yaml_docs = st.recursive(
    _doc_leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5),
        st.dictionaries(st.one_of(st.sampled_from(_SECTIONS), st.text(max_size=4), st.integers()),
                        inner, max_size=5),
    ),
    max_leaves=30,
)
_ODIN_LINES = (ROOT / "config" / "odin.yaml").read_text().splitlines(keepends=True)


def _parse(text: str) -> None:
    try:
        parse_config(text, "fuzz.yaml")
    except ConfigError as e:
        assert e.problems, text
        for problem in e.problems:
            assert problem.startswith("fuzz.yaml:") and "\n" not in problem, problem


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=120), yamlish))
def test_random_yaml_text_raises_only_config_error(text: str) -> None:
    _parse(text)


@FUZZ
@given(yamlish, st.integers(0, 10_000))
def test_yamlish_text_spliced_into_a_valid_config(noise: str, at: int) -> None:
    k = at % (len(_ODIN_LINES) + 1)
    _parse("".join(_ODIN_LINES[:k]) + noise + "".join(_ODIN_LINES[k:]))


@FUZZ
@given(yaml_docs)
def test_random_yaml_documents_raise_only_config_error(doc: Any) -> None:
    _parse(yaml.safe_dump(doc))
    _parse(yaml.safe_dump({"vehicle": doc, "manipulator": doc}))


# deeper than ~450 levels PyYAML's composer raises RecursionError through parse_yaml (a known
# bug, reported, not covered here until it is fixed)
@pytest.mark.parametrize("depth", [1, 50, 300])
def test_nested_yaml_within_pyyaml_depth(depth: int) -> None:
    _parse("vehicle: " + "[" * depth + "]" * depth)
    _parse("vehicle: " + "{a: " * depth + "1" + "}" * depth)


# ---------------------------------------------------------------- examples the fuzzing found


def test_deeply_nested_json_is_rejected_not_raised() -> None:
    gate = CommandGate(CMD_CFG)
    for kind in ("target", "mode"):
        with pytest.raises(CommandRejected, match="nested too deep"):
            gate.check(kind, b"[" * 1000 + b"]" * 1000, None, 0.0)


def test_json_integer_beyond_float_range_is_rejected_not_raised() -> None:
    gate = CommandGate(CMD_CFG)
    body = '{"p": [1' + "0" * 400 + ', 0, 0], "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], '
    body += '"duration": 1}'
    with pytest.raises(CommandRejected, match="out of range"):
        gate.check("target", body.encode(), None, 0.0)


def test_deeply_nested_yaml_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as info:
        parse_config("vehicle: " + "[" * 500 + "]" * 500, "fuzz.yaml")
    assert info.value.problems == ["fuzz.yaml:1: expected valid YAML, found nesting too deep"]
