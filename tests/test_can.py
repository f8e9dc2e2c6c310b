"""CAN joints: the MIT codec, the DBC, the bus load, the joint driver on python-can buses
(virtual, socketcand through the loopback hub, socketcan/vcan where it exists)."""

from __future__ import annotations

import dataclasses
import logging
import math
import socket
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can import (
    _BURST_MAX,
    ENTER_ACK_S,
    ENTER_MOTOR_MODE,
    ENTER_RETRY_S,
    EXIT_MOTOR_MODE,
    MOTOR_MODE_LOST_S,
    SPECIAL_FRAMES,
    BusLink,
    CanJoints,
    JointRanges,
    _socketcand_connect,
    bus_loads,
    check_bus_load,
    dbc_text,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    frame_bits,
    open_bus,
)
from sim.canhub import CanHub, parse_send
from tests.support import wait_for
from uvmsd.config import load_config
from uvmsd.errors import ConfigError, DriverError

ROOT = Path(__file__).resolve().parents[1]
CFG = load_config(ROOT / "config" / "odin.yaml")
FIELDS = ("position", "velocity", "kp", "kd", "torque")
BITS = {"position": 16, "velocity": 12, "kp": 12, "kd": 12, "torque": 12}



# ---------------------------------------------------------------------------------- codec


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("end", [0, 1])
def test_command_round_trip_at_both_range_ends(field, end):
    r = JointRanges.from_config(CFG.backend.can.joints[0])
    values = {f: float(np.mean(getattr(r, f))) for f in FIELDS}
    values[field] = getattr(r, field)[end]
    decoded = dict(zip(FIELDS, decode_command(r, encode_command(r, **values)), strict=True))
    for f in FIELDS:
        lo, hi = getattr(r, f)
        step = (hi - lo) / ((1 << BITS[f]) - 1)
        assert abs(decoded[f] - values[f]) <= step / 2 + 1e-12, f
    assert decoded[field] == getattr(r, field)[end]  # the ends are exact


@pytest.mark.parametrize("field", ["position", "velocity", "torque"])
@pytest.mark.parametrize("end", [0, 1])
def test_reply_round_trip_at_both_range_ends(field, end):
    r = JointRanges(position=(-3.0, 4.0), velocity=(-8.0, 6.0), torque=(-20.0, 25.0))
    values = {"position": 0.1, "velocity": -0.2, "torque": 0.3}
    values[field] = getattr(r, field)[end]
    data = encode_reply(r, 7, **values)
    assert len(data) == 6 and data[0] == 7
    decoded = dict(zip(("position", "velocity", "torque"), decode_reply(r, data), strict=True))
    assert decoded[field] == values[field]
    for f, v in values.items():
        lo, hi = getattr(r, f)
        assert abs(decoded[f] - v) <= (hi - lo) / ((1 << BITS[f]) - 1) / 2 + 1e-12


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-1e3, 1e3), st.floats(-10, 10),
       st.floats(-100, 100))
def test_command_values_are_clipped_into_range(p, v, kp, kd, t):
    r = JointRanges()
    dec = decode_command(r, encode_command(r, p, v, kp, kd, t))
    for x, f in zip(dec, FIELDS, strict=True):
        lo, hi = getattr(r, f)
        assert lo <= x <= hi


def test_nan_command_is_zero_and_no_command_is_a_special_frame():
    r = JointRanges()
    p, v, kp, kd, t = decode_command(r, encode_command(r, math.nan, 0, 0, 0, math.nan))
    assert abs(t) < 0.01 and abs(p) < 0.001
    # every field at its maximum except the torque LSB would be FF..FC-FE
    r0 = JointRanges(torque=(0.0, 4095.0))
    for low in (0xFC, 0xFD, 0xFE):
        data = encode_command(r0, 12.5, 10, 500, 5, float(0xF00 + low))
        assert data not in SPECIAL_FRAMES


def test_frame_bits_and_the_design_figures():
    assert (frame_bits(8), frame_bits(8, True)) == (111, 135)
    load = bus_loads(CFG.backend.can, 500.0)[0]
    assert load.joints == 6 and load.frames_per_s == 6000
    assert load.nominal == pytest.approx(0.618) and load.worst == pytest.approx(0.75)


def test_bus_load_warns_above_70_and_refuses_above_90(caplog):
    with caplog.at_level(logging.WARNING, logger="drivers.can"):
        check_bus_load(CFG.backend.can, 500.0)  # 75 % worst case
    assert "above 70 %" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="drivers.can"):
        check_bus_load(CFG.backend.can, 400.0)  # 60 %
    assert not caplog.text
    with pytest.raises(ConfigError, match="at most 90 %"):
        check_bus_load(CFG.backend.can, 1000.0)


# ---------------------------------------------------------------------------------- DBC


def test_shipped_dbc_is_the_generated_one():
    assert (ROOT / "config" / "uvms_mit.dbc").read_text() == dbc_text(CFG.backend.can)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 5), st.lists(st.integers(0, 4095), min_size=5, max_size=5),
       st.integers(0, 65535))
def test_cantools_decodes_the_codec_and_the_reverse(i, raws, p_raw):
    db = cantools.database.load_file(str(ROOT / "config" / "uvms_mit.dbc"))
    joint = CFG.backend.can.joints[i]
    r = JointRanges.from_config(joint)
    # physical values on the integer grid, so both encoders must agree bit for bit
    grid = {f: lo + raw * (hi - lo) / ((1 << BITS[f]) - 1)
            for f, raw, (lo, hi) in zip(FIELDS, [p_raw, *raws[1:]], (getattr(r, f) for f in FIELDS),
                                        strict=True)}
    data = encode_command(r, **grid)
    if data in SPECIAL_FRAMES:
        return
    decoded = db.decode_message(joint.node_id, data)
    for f in FIELDS:
        assert decoded[f"{f}_{i + 1}"] == pytest.approx(grid[f], abs=1e-9)
    msg = db.get_message_by_frame_id(joint.node_id)
    assert msg.encode({f"{f}_{i + 1}": grid[f] for f in FIELDS}) == data
    reply = encode_reply(r, joint.node_id, grid["position"], grid["velocity"], grid["torque"])
    dec = db.decode_message(CFG.backend.can.reply_id, reply)
    assert dec["node_id"] == joint.node_id
    assert dec[f"position_{i + 1}_reply"] == pytest.approx(grid["position"], abs=1e-9)
    assert dec[f"torque_{i + 1}_reply"] == pytest.approx(grid["torque"], abs=1e-9)
    back = db.get_message_by_frame_id(CFG.backend.can.reply_id).encode(dec)
    assert back == reply


# ---------------------------------------------------------------------------------- driver


def test_a_burst_of_frames_is_handled_whole_then_on_burst_even_under_a_flood():
    """Frames that arrived together are handled one by one, then ``on_burst`` once (the
    sim-server's nodes answer there in one write); a flood longer than ``_BURST_MAX`` still
    gets ``on_burst`` every ``_BURST_MAX`` frames, and no frame is lost."""
    channel = "burst-test"
    sender = can.Bus(interface="virtual", channel=channel)
    receiver = can.Bus(interface="virtual", channel=channel)
    seen, bursts = [], []
    link = BusLink("burst", None, lambda m: seen.append(m.arbitration_id), bus=receiver,
                   on_burst=lambda: bursts.append(len(seen)))
    try:
        n = 2 * _BURST_MAX + 10
        for i in range(n):
            sender.send(can.Message(arbitration_id=i, is_extended_id=False, data=b"x"))
        assert wait_for(lambda: len(seen) == n and bursts and bursts[-1] == n, 5.0)
        assert seen == list(range(n))
        assert all(b - a <= _BURST_MAX for a, b in zip([0, *bursts], bursts, strict=False))
    finally:
        link.close()
        receiver.shutdown()
        sender.shutdown()


def _virtual_cfg(channel: str):
    can_cfg = CFG.backend.can
    buses = (dataclasses.replace(can_cfg.buses[0], interface="virtual", channel=channel),)
    return dataclasses.replace(can_cfg, buses=buses, reply_timeout_s=0.05)


@pytest.fixture
def virtual_rig(request):
    channel = f"test-{request.node.name}-{time.monotonic_ns()}"
    cfg = _virtual_cfg(channel)
    joints = CanJoints(cfg)
    joints.open()
    node = can.Bus(interface="virtual", channel=channel)
    yield cfg, joints, node
    joints.close()
    joints.close()  # safe twice
    node.shutdown()


def test_replies_update_state_and_everything_else_is_counted(virtual_rig):
    cfg, joints, node = virtual_rig
    joints.start(wait_s=0.0)  # ask for motor mode: a reply soon after acknowledges it
    r = JointRanges.from_config(cfg.joints[2])
    good = encode_reply(r, 3, 0.25, -0.5, 1.5)
    frames = [
        can.Message(arbitration_id=0, is_extended_id=False, data=good),
        can.Message(arbitration_id=0, is_extended_id=False, data=good[:4]),  # short
        can.Message(arbitration_id=0x123, is_extended_id=False, data=good),  # unknown id
        can.Message(arbitration_id=0, is_extended_id=False, data=bytes([42]) + good[1:]),
        can.Message(arbitration_id=2, is_extended_id=False, data=bytes(8)),  # foreign command
        can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)),  # bus-off
    ]
    for f in frames:
        node.send(f)
    assert wait_for(lambda: joints.counters["bus_off"] == 1)
    q, qd, tau, stamp = (np.zeros(6) for _ in range(4))
    joints.copy_state(q, qd, tau, stamp)
    assert abs(q[2] - 0.25) < 1e-3 and abs(qd[2] + 0.5) < 1e-2 and abs(tau[2] - 1.5) < 0.02
    assert np.isfinite(stamp[2]) and np.isnan(stamp[[0, 1, 3, 4, 5]]).all()
    c = joints.counters
    assert (c["replies"], c["short_frames"], c["unknown_ids"], c["unknown_nodes"],
            c["foreign_commands"], c["error_frames"]) == (1, 1, 1, 1, 1, 1)


def test_motor_mode_commands_and_silence(virtual_rig):
    cfg, joints, node = virtual_rig
    silent = joints.start(wait_s=0.1)
    assert silent == list(range(6))  # nobody answers
    got = [node.recv(1.0) for _ in range(12)]  # sent twice: once, then once more after 50 ms
    assert all(m is not None and bytes(m.data) == ENTER_MOTOR_MODE for m in got)
    assert joints.send_torques(np.zeros(6))  # nothing to joints not in motor mode
    assert joints.counters["commands"] == 0
    for cfg_joint in cfg.joints:  # the nodes come up and answer an enter frame
        joints._enter_motor_mode([cfg_joint.node_id - 1])
        node.send(can.Message(arbitration_id=0, is_extended_id=False, data=encode_reply(
            JointRanges.from_config(cfg_joint), cfg_joint.node_id, 0.0, 0.0, 0.0)))
    assert wait_for(lambda: joints.in_motor_mode.all())
    # past reply_timeout_s: the acknowledgements are old by the checks below
    assert wait_for(lambda: joints.timed_out() == list(range(6)))
    assert joints.send_torques(np.array([1.0, -2.0, 0, 0, 0, 30.0]))
    cmds = {m.arbitration_id: m for m in _frames(node, 6)}
    assert sorted(cmds) == [1, 2, 3, 4, 5, 6]
    r = JointRanges.from_config(cfg.joints[0])
    p, v, kp, kd, t = decode_command(r, bytes(cmds[1].data))
    assert kp == 0 and kd == 0 and abs(t - 1.0) < 0.01
    assert decode_command(r, bytes(cmds[6].data))[4] == 30.0
    joints.send_torques(np.zeros(6))
    assert joints.counters["unanswered"] == 6  # the first round got no reply
    assert joints.timed_out() == list(range(6))  # silence: stale stamps, timed out
    joints.stop()  # zero torque, then exit motor mode
    tail = _frames(node, 18)  # the zeros above, stop's zeros, the exits
    assert all(decode_command(r, bytes(m.data))[4] == pytest.approx(0, abs=0.01)
               for m in tail[6:12])
    assert [bytes(m.data) for m in tail[12:]] == [EXIT_MOTOR_MODE] * 6


def test_a_joint_that_never_entered_motor_mode_is_asked_again_and_stays_stale(virtual_rig):
    """A node that boots late (or missed the enter frame) is asked again at every tick past
    ENTER_RETRY_S, and until it answers one its replies do not make its state fresh: its
    torque commands are not being applied."""
    cfg, joints, node = virtual_rig
    assert joints.start(wait_s=0.06) == list(range(6))
    r = JointRanges.from_config(cfg.joints[0])
    time.sleep(ENTER_ACK_S + 0.05)  # too late to count as an answer to those enter frames
    node.send(can.Message(arbitration_id=0, is_extended_id=False,
                          data=encode_reply(r, 1, 0.1, 0.0, 0.0)))
    assert wait_for(lambda: joints.counters["replies_outside_motor_mode"] == 1)
    stamp = np.zeros(6)
    joints.copy_state(np.zeros(6), np.zeros(6), np.zeros(6), stamp)
    assert np.isnan(stamp).all()
    while node.recv(0.05) is not None:  # drain the start-up frames
        pass

    def ask_and_answer() -> bool:
        joints.send_torques(np.zeros(6))  # asks every silent joint again, commands none
        node.send(can.Message(arbitration_id=0, is_extended_id=False,
                              data=encode_reply(r, 1, 0.1, 0.0, 0.0)))  # answers in time now
        return wait_for(lambda: joints.in_motor_mode[0], 2 * ENTER_ACK_S)

    # once on an idle machine; again when a starved receiver thread took the answer late
    assert wait_for(ask_and_answer, 30.0, poll=0.0)
    again = []
    while (m := node.recv(0.2)) is not None:
        again.append(bytes(m.data))
    assert again and set(again) == {ENTER_MOTOR_MODE} and len(again) % 6 == 0, again
    joints.copy_state(np.zeros(6), np.zeros(6), np.zeros(6), stamp)
    assert np.isfinite(stamp[0]) and np.isnan(stamp[1:]).all()


def _frames(node, k: int) -> list:
    """The next ``k`` frames the node receives that are not enter-motor-mode retries."""
    out = []
    while len(out) < k:
        m = node.recv(1.0)
        assert m is not None
        if bytes(m.data) != ENTER_MOTOR_MODE:
            out.append(m)
    return out


def test_send_failures_are_counted_not_raised(virtual_rig):
    _, joints, _ = virtual_rig
    joints.in_motor_mode[:] = True  # as after start() with every node answering
    for bus in joints.buses:
        bus.shutdown()
    assert joints.send_torques(np.zeros(6)) is False
    assert joints.counters["send_errors"] >= 6


def test_a_failed_bus_is_reopened_and_its_joints_asked_to_enter_motor_mode(virtual_rig):
    _, joints, node = virtual_rig
    joints.start(wait_s=0.0)
    joints.in_motor_mode[:] = True  # as if every node had answered
    while node.recv(0.05) is not None:  # the start-up enter frames
        pass
    joints.buses[0].shutdown()  # the bus fails under the driver
    assert joints.send_torques(np.zeros(6)) is False
    assert wait_for(lambda: joints.counters["reconnects"] == 1)
    assert joints.counters["bus_failures"] == 1 and joints.bus_ok == [True]
    assert not joints.in_motor_mode.any()
    joints.send_torques(np.zeros(6))  # on the new bus: asks every joint again, no torque
    got = [node.recv(1.0) for _ in range(6)]
    assert all(m is not None and bytes(m.data) == ENTER_MOTOR_MODE for m in got)
    assert node.recv(0.05) is None


def test_a_joint_that_answers_no_command_for_motor_mode_lost_s_is_asked_again(virtual_rig):
    cfg, joints, node = virtual_rig
    joints.start(wait_s=0.0)
    while node.recv(0.05) is not None:
        pass
    time.sleep(ENTER_RETRY_S)  # the enter frames of start() are old enough to be repeated
    joints.in_motor_mode[:] = True  # as if every node had answered
    ranges = [JointRanges.from_config(j) for j in cfg.joints]

    def reply(node_id: int) -> None:
        node.send(can.Message(arbitration_id=0, is_extended_id=False,
                              data=encode_reply(ranges[node_id - 1], node_id, 0.0, 0.0, 0.0)))

    time.sleep(MOTOR_MODE_LOST_S)  # silence while nothing is sent is no sign of a reboot
    joints.send_torques(np.ones(6))
    assert joints.in_motor_mode.all()
    t_asked = time.monotonic()
    assert len(_frames(node, 6)) == 6
    for node_id in (1, 3, 4, 5, 6):  # node 2 answers none of its commands
        reply(node_id)
    assert wait_for(lambda: np.isfinite(joints.stamp).sum() == 5)
    time.sleep(max(t_asked + MOTOR_MODE_LOST_S - time.monotonic(), 0.0) + 0.01)
    joints.send_torques(np.ones(6))
    assert joints.counters["motor_mode_lost"] == 1
    assert list(joints.in_motor_mode) == [True, False, True, True, True, True]
    got = {m.arbitration_id: bytes(m.data) for m in (node.recv(1.0) for _ in range(6))}
    assert got[2] == ENTER_MOTOR_MODE and sum(d == ENTER_MOTOR_MODE for d in got.values()) == 1
    reply(2)  # answers the enter frame: back in motor mode, fresh state
    assert wait_for(lambda: joints.in_motor_mode[1])
    assert joints.stamp[1] > t_asked


def test_unreachable_socketcand_server_is_a_driver_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there once closed
    bus_cfg = dataclasses.replace(CFG.backend.can.buses[0], port=port)
    with pytest.raises(DriverError, match="no socketcand server"):
        open_bus(bus_cfg, connect_timeout_s=0.5)


def test_a_mute_or_vanished_socketcand_server_fails_fast():
    """python-can alone would wait for the greeting forever, and retry a refused connect in a
    busy loop for 10 s (a server that accepted open_bus's probe and then went away)."""
    from can.interfaces.socketcand import socketcand as client

    with socket.socket() as listener:  # accepts (the kernel does) but never greets
        listener.bind(("127.0.0.1", 0))
        listener.listen(4)
        cfg = dataclasses.replace(CFG.backend.can.buses[0], port=listener.getsockname()[1])
        t0 = time.monotonic()
        with pytest.raises(DriverError):
            open_bus(cfg, connect_timeout_s=0.3)
        assert time.monotonic() - t0 < 3.0
    original = client.connect_to_server
    with _socketcand_connect(0.3), pytest.raises(OSError):  # the port is closed now
        can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=cfg.port)
    assert time.monotonic() - t0 < 3.0
    assert client.connect_to_server is original  # python-can's own again


# ---------------------------------------------------------------------------------- hub


def test_parse_send():
    assert parse_send(["1", "2", "a", "ff"]) == ("001", b"\x0a\xff")
    assert parse_send(["12345678", "0"]) == ("12345678", b"")
    assert parse_send(["800", "0"]) is None  # 11-bit id too large
    assert parse_send(["1", "3", "1", "2"]) is None  # LEN does not match
    assert parse_send(["1", "9"] + ["0"] * 9) is None
    assert parse_send(["x", "1", "0"]) is None


def test_hub_forwards_to_every_other_client_on_its_channel():
    with CanHub(port=0) as hub:
        kw = dict(interface="socketcand", host="127.0.0.1", port=hub.port)
        a, b, c = (can.Bus(channel="can0", **kw) for _ in range(3))
        other = can.Bus(channel="can1", **kw)
        try:
            time.sleep(2 * hub.grace_s)
            a.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x01\x02"))
            a.send(can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b""))
            for bus in (b, c):
                m1, m2 = bus.recv(2.0), bus.recv(2.0)
                assert (m1.arbitration_id, bytes(m1.data), m1.is_extended_id) == (
                    0x7FF, b"\x01\x02", False)
                assert (m2.arbitration_id, len(m2.data), m2.is_extended_id) == (
                    0x1ABCDEF, 0, True)
            assert a.recv(0.2) is None and other.recv(0.2) is None  # no echo, other channel
            raw = socket.create_connection(("127.0.0.1", hub.port))
            raw.recv(64)
            raw.sendall(b"< open can0 >< rawmode >< send zz 1 0 >< bogus >")
            assert wait_for(lambda: hub.malformed >= 2)
            raw.close()
            assert hub.stats()["frames_in"] == 2
        finally:
            for bus in (a, b, c, other):
                bus.shutdown()


def test_joint_driver_through_the_hub_with_a_node_in_the_same_process():
    with CanHub(port=0) as hub:
        can_cfg = CFG.backend.can
        buses = (dataclasses.replace(can_cfg.buses[0], port=hub.port),)
        cfg = dataclasses.replace(can_cfg, buses=buses)
        joints = CanJoints(cfg)
        node = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=hub.port)
        joints.open()
        try:
            time.sleep(2 * hub.grace_s)
            r = JointRanges.from_config(cfg.joints[0])

            def answer(msg: can.Message) -> None:
                if msg.arbitration_id in range(1, 7):
                    node.send(can.Message(arbitration_id=0, is_extended_id=False,
                                          data=encode_reply(r, msg.arbitration_id, 0.1, 0, 0)))

            notifier = can.Notifier(node, [answer], timeout=0.1)
            try:
                assert joints.start(wait_s=3.0) == []
                joints.send_torques(np.ones(6))
                assert wait_for(lambda: joints.counters["replies"] >= 12)
            finally:
                notifier.stop()
        finally:
            joints.close()
            node.shutdown()


def _has_vcan() -> bool:
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _has_vcan(), reason="no SocketCAN vcan0 on this machine (no AF_CAN "
                    "in the kernel or `ip link add dev vcan0 type vcan` not done)")
def test_joint_driver_on_vcan0():
    can_cfg = CFG.backend.can
    buses = (dataclasses.replace(can_cfg.buses[0], interface="socketcan", channel="vcan0"),)
    cfg = dataclasses.replace(can_cfg, buses=buses)
    joints = CanJoints(cfg)
    node = can.Bus(interface="socketcan", channel="vcan0")
    joints.open()
    try:
        r = JointRanges.from_config(cfg.joints[0])
        node.send(can.Message(arbitration_id=0, is_extended_id=False,
                              data=encode_reply(r, 1, 0.5, 0, 0)))
        assert wait_for(lambda: joints.counters["replies"] == 1)
        joints.send_torques(np.zeros(6))
        assert node.recv(1.0).arbitration_id == 1
    finally:
        joints.close()
        node.shutdown()
