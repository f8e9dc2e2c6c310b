"""The MIT-mode CAN codec against frames written out by hand (docs/protocols.md), socket-free.

The round-trip tests (tests/test_can.py, tests/test_fuzz.py) hold for any consistent pair of
encoder and decoder; these golden frames pin the byte layout and the scaling themselves.
"""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.can import (
    SPECIAL_FRAMES,
    JointRanges,
    TorqueFrames,
    bus_loads,
    check_bus_load,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    float_to_uint,
    frame_bits,
    socketcand_ascii,
    uint_to_float,
)
from uvmsd.cli import DEFAULT_CONFIG
from uvmsd.config import load_config
from uvmsd.errors import ConfigError

R = JointRanges()  # position +-12.5, velocity +-10, torque +-30, kp 0..500, kd 0..5


@pytest.mark.parametrize(
    ("values", "frame"),
    [
        # p 65535 = FFFF, v 0 = 000, kp 0 = 000, kd 4095 = FFF, t 4095 = FFF
        ((12.5, -10.0, 0.0, 5.0, 30.0), "ffff000000ffffff"),
        # p 0, v FFF, kp FFF, kd 000, t 000
        ((-12.5, 10.0, 500.0, 0.0, -30.0), "0000ffffff000000"),
        # mid-range: round(32767.5) = 32768 = 8000, 2048 = 800 (round half to even)
        ((0.0, 0.0, 250.0, 2.5, 0.0), "8000800800800800"),
        # beyond the ranges: clipped; NaN torque: the raw value nearest 0 N m
        ((99.0, -99.0, 1e9, -1.0, math.nan), "ffff000fff000800"),
        # v 0x123 = 291 -> -10 + 291 * 20 / 4095; kp 0x456; kd 0x789; t 0xabc
        ((-12.5 + 0x1234 * 25 / 65535, -10 + 0x123 * 20 / 4095, 0x456 * 500 / 4095,
          0x789 * 5 / 4095, -30 + 0xABC * 60 / 4095), "1234123456789abc"),
    ],
)
def test_command_frames_written_out(values, frame):
    data = encode_command(R, *values)
    assert data.hex() == frame
    decoded = decode_command(R, bytes.fromhex(frame))
    for x, lo_hi, y in zip(values, (R.position, R.velocity, R.kp, R.kd, R.torque), decoded,
                           strict=True):
        lo, hi = lo_hi
        target = 0.0 if math.isnan(x) else min(max(x, lo), hi)
        assert abs(y - target) <= (hi - lo) / 4095 / 2 + 1e-12


def test_reply_frames_written_out():
    assert encode_reply(R, 7, 12.5, -10.0, 30.0).hex() == "07ffff000fff"
    assert encode_reply(R, 0x1FF, -12.5, 10.0, -30.0).hex() == "ff0000fff000"  # id & 0xFF
    p, v, t = decode_reply(R, bytes.fromhex("071234123456"))
    assert p == pytest.approx(-12.5 + 0x1234 * 25 / 65535, abs=1e-12)
    assert v == pytest.approx(-10 + 0x123 * 20 / 4095, abs=1e-12)
    assert t == pytest.approx(-30 + 0x456 * 60 / 4095, abs=1e-12)


def test_scaling_ends_and_rounding():
    assert float_to_uint(-1.0, -1.0, 1.0, 12) == 0
    assert float_to_uint(1.0, -1.0, 1.0, 12) == 4095
    assert float_to_uint(math.inf, -1.0, 1.0, 12) == 4095
    assert float_to_uint(-math.inf, -1.0, 1.0, 12) == 0
    assert float_to_uint(math.nan, -1.0, 3.0, 12) == round(4095 / 4)  # nearest 0
    assert float_to_uint(math.nan, 2.0, 3.0, 8) == 0  # 0 outside the range: its nearer end
    assert float_to_uint(-1.0 + 2.0 / 4095 * 0.49, -1.0, 1.0, 12) == 0
    assert float_to_uint(-1.0 + 2.0 / 4095 * 0.51, -1.0, 1.0, 12) == 1
    assert uint_to_float(0, -2.0, 6.0, 8) == -2.0
    assert uint_to_float(255, -2.0, 6.0, 8) == 6.0
    assert uint_to_float(51, -2.0, 6.0, 8) == pytest.approx(-2.0 + 51 * 8 / 255, abs=1e-15)


def test_the_special_frame_corner_lowers_the_torque_lsb():
    r0 = JointRanges(torque=(0.0, 4095.0))
    top = (12.5, 10.0, 500.0, 5.0)
    for low in (0xFC, 0xFD, 0xFE):
        frame = bytes.fromhex("ffffffffffffff") + bytes((low,))
        assert frame in SPECIAL_FRAMES
        assert encode_command(r0, *top, float(0xF00 + low)).hex() == "ffffffffffffff" + "fb"
    assert encode_command(r0, *top, float(0xFFF)).hex() == "ffffffffffffffff"  # not special
    assert encode_command(r0, *top, float(0xFFB)).hex() == "ffffffffffffff" + "fb"


def test_joint_ranges_from_config_takes_each_of_the_five_ranges():
    joint = SimpleNamespace(position=np.array([-1.0, 2.0]), velocity=np.array([-3.0, 4.0]),
                            torque=np.array([-5.0, 6.0]), kp=np.array([7.0, 8.0]),
                            kd=np.array([9.0, 10.0]))
    r = JointRanges.from_config(joint)
    assert r == JointRanges((-1.0, 2.0), (-3.0, 4.0), (-5.0, 6.0), (7.0, 8.0), (9.0, 10.0))
    assert all(type(x) is float for pair in vars(r).values() for x in pair)


_TORQUE_RANGES = [R, JointRanges(torque=(-7.5, 12.25)), JointRanges(torque=(0.0, 4095.0)),
                  JointRanges((-1.0, 0.0), (-1.0, 0.0), (0.0, 4095.0), (-1.0, 0.0), (-1.0, 0.0))]


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64),
                min_size=len(_TORQUE_RANGES), max_size=len(_TORQUE_RANGES)))
def test_torque_frames_are_encode_commands_byte_for_byte(tau):
    """The per-tick vector encoder against the scalar codec, NaN, inf, the range ends and the
    special-frame corner (the last range: p = v = kp = kd = 0 at their tops) included."""
    frames = TorqueFrames(_TORQUE_RANGES)
    frames.prepare(np.array(tau))
    for i, r in enumerate(_TORQUE_RANGES):
        assert bytes(frames.data(i)) == encode_command(r, 0.0, 0.0, 0.0, 0.0, tau[i])
    corner = TorqueFrames(_TORQUE_RANGES[-1:])
    for raw in (0xFFC, 0xFFD, 0xFFE, 0xFFF):
        corner.prepare(np.array([float(raw)]))
        assert bytes(corner.data(0)) == encode_command(_TORQUE_RANGES[-1], 0, 0, 0, 0, raw)
        assert bytes(corner.data(0)) not in SPECIAL_FRAMES


@given(st.integers(0, 0x1FFFFFFF), st.booleans(), st.binary(max_size=8))
def test_socketcand_ascii_is_python_cans_character_for_character(ident, extended, data):
    import can
    from can.interfaces.socketcand.socketcand import convert_can_message_to_ascii_message

    msg = can.Message(arbitration_id=ident if extended else ident & 0x7FF, data=data,
                      is_extended_id=extended)
    assert socketcand_ascii(msg) == convert_can_message_to_ascii_message(msg)


def test_frame_bits():
    """``47 + 8 dlc`` bits, plus ``(34 + 8 dlc - 1) // 4`` stuff bits in the worst case (that
    numerator is 1 mod 4, so +-1 in it changes nothing: docs/mutation.md)."""
    assert [frame_bits(d) for d in range(9)] == [47 + 8 * d for d in range(9)]
    assert [frame_bits(d, True) for d in range(9)] == [55 + 10 * d for d in range(9)]


def test_bus_load_figures_and_messages(caplog):
    """ODIN's one bus of 6 joints at 1 Mbit/s: (111 + 95) / (135 + 115) bits per joint and
    tick; the warning and the refusal name the bus and its loads; the thresholds are
    strict (exactly 70 % or 90 % passes: 466.67 Hz and 600 Hz give exactly those)."""
    can_cfg = load_config(DEFAULT_CONFIG).backend.can
    (load,) = bus_loads(can_cfg, 500.0)
    assert (load.bus, load.joints, load.frames_per_s, load.bitrate) == ("arm", 6, 6000.0, 10**6)
    assert load.nominal == 6 * 500.0 * 206 / 1e6 and load.worst == 6 * 500.0 * 250 / 1e6
    with caplog.at_level(logging.WARNING, logger="drivers.can"):
        assert check_bus_load(can_cfg, 500.0) == [load]
    assert caplog.messages == [
        "backend.can bus 'arm': 6 joints at 500 Hz load 1 Mbit/s to 62 % (75 % with "
        "worst-case stuffing): above 70 %"]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="drivers.can"):
        assert bus_loads(can_cfg, 0.7e6 / 1500)[0].worst == 0.7
        check_bus_load(can_cfg, 0.7e6 / 1500)
        assert bus_loads(can_cfg, 600.0)[0].worst == 0.9
        check_bus_load(can_cfg, 600.0)  # warns, does not refuse
    assert len(caplog.messages) == 1 and "600 Hz" in caplog.messages[0]  # 70 %: silent
    with pytest.raises(ConfigError) as e:
        check_bus_load(can_cfg, 1000.0)
    assert e.value.problems == [
        "backend.can bus 'arm': 6 joints at 1000 Hz load 1 Mbit/s to 124 % (150 % with "
        "worst-case stuffing): expected at most 90 %"]
