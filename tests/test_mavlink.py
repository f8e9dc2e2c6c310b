"""The MAVLink driver against real ArduSub logs replayed over UDP by another process, and against
a scripted autopilot: fusion, frames, filtering, rejection, link loss, MANUAL_CONTROL."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.backend import HardwareBackend
from drivers.can import CanJoints
from drivers.mavlink import (
    MavlinkLink,
    manual_control_axes,
    mavutil,
    quaternion_from_rpy,
    rotation_rpy,
    rpy_from_quaternion,
    wrench_from_axes,
)
from sim.mavproxy import ardusub_tlogs
from tests.support import Autopilot, tlog_records, wait_for
from uvmsd.backend import Command
from uvmsd.config import load_config

ROOT = Path(__file__).resolve().parents[1]
TLOGS = ardusub_tlogs()
CFG = load_config(ROOT / "config" / "odin-hil.yaml")
M = mavutil.mavlink



def _mav_cfg(**changes):
    return dataclasses.replace(CFG.backend.mavlink, url="udpin:127.0.0.1:0", **changes)


REPLAY = textwrap.dedent("""
    import socket, sys, time
    from tests.support import tlog_records
    path, start, stop, port, speed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), \\
        int(sys.argv[4]), float(sys.argv[5])
    recs = tlog_records(path)
    recs = recs[start:stop]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t_log0, t0 = recs[0][0], time.monotonic()
    for t, pkt in recs:  # the recorded timing, sped up (5x: ~1,250 datagrams/s, which a
        # receiver starved on a loaded machine still drains; 20x overflowed its socket buffer)
        delay = (t - t_log0) / speed - (time.monotonic() - t0)
        if delay > 0:
            time.sleep(delay)
        sock.sendto(pkt, ("127.0.0.1", port))
""")


def _expected(records: list[tuple[float, bytes]]) -> dict:
    """What a perfect driver ends with: the last ATTITUDE and LOCAL_POSITION_NED of system 1
    component 1, and the number of BAD_DATA frames, by pymavlink's own parser."""
    from pymavlink.dialects.v20 import ardupilotmega

    mav = ardupilotmega.MAVLink(None)
    mav.robust_parsing = True
    out: dict = {"bad": 0, "gcs": 0}
    for _, pkt in records:
        for m in mav.parse_buffer(pkt) or []:
            kind = m.get_type()
            if kind == "BAD_DATA":
                out["bad"] += 1
            elif m.get_srcSystem() == 255:
                out["gcs"] += 1
            elif (m.get_srcSystem(), m.get_srcComponent()) == (1, 1) and kind in (
                    "ATTITUDE", "LOCAL_POSITION_NED"):
                out[kind] = m
    return out


@pytest.mark.parametrize("log, start, stop", [
    ("small.tlog", 0, 3000),  # ground-station traffic, companions, a few BAD_DATA
    ("distance-sensor-crash.tlog", 18000, 22000),  # many BAD_DATA
])
def test_replayed_ardusub_log(log, start, stop):
    path = TLOGS / log
    records = tlog_records(path)[start:stop]
    expected = _expected(records)
    link = MavlinkLink(_mav_cfg(), 1025.0, 9.81)
    link.open()
    try:
        replay = subprocess.run(
            [sys.executable, "-c", REPLAY, str(path), str(start), str(stop),
             str(link.local_port), "5"], timeout=60, check=True,
            cwd=Path(__file__).resolve().parents[1])  # `tests.support` importable
        assert replay.returncode == 0
        last_att, last_pos = expected["ATTITUDE"], expected.get("LOCAL_POSITION_NED")
        pos_ms = -math.inf if last_pos is None else last_pos.time_boot_ms
        assert wait_for(lambda: link.attitude_time >= last_att.time_boot_ms * 1e-3
                     and link.position_time >= pos_ms * 1e-3, 10.0)
        time.sleep(0.1)  # let the last datagrams drain
        eta, nu = np.zeros(6), np.zeros(6)
        att_stamp, pos_stamp = link.copy_state(eta, nu)
        s = link.stats()
    finally:
        link.close()
    rpy = np.array([last_att.roll, last_att.pitch, last_att.yaw])
    np.testing.assert_allclose(eta[3:], rpy, atol=1e-6)
    np.testing.assert_allclose(nu[3:], [last_att.rollspeed, last_att.pitchspeed,
                                        last_att.yawspeed], atol=1e-6)
    now = time.monotonic()
    assert now - 30 < att_stamp <= now
    if last_pos is None:  # no position source on that vehicle: ArduSub sends no position
        assert math.isnan(pos_stamp)
    else:
        np.testing.assert_allclose(eta[:3], [last_pos.x, last_pos.y, last_pos.z], atol=1e-6)
        v_ned = np.array([last_pos.vx, last_pos.vy, last_pos.vz])
        np.testing.assert_allclose(nu[:3], rotation_rpy(*rpy).T @ v_ned, atol=1e-6)  # -> FRD
        assert now - 30 < pos_stamp <= now
    assert s["bad_data"] >= 1 and s["bad_data"] <= expected["bad"] + 5
    assert s["other_systems"] >= 0.8 * expected["gcs"] > 0  # the ground station, ignored
    assert s["link_ok"] and s["rejected_jump"] == 0


# ---------------------------------------------------------------------------------- scripted


@pytest.fixture
def rig():
    link = MavlinkLink(_mav_cfg(link_timeout_s=0.4), 1025.0, 9.81)
    link.open()
    ap = Autopilot(link.local_port)
    yield link, ap
    ap.close()
    link.close()
    link.close()


def test_frames_quaternion_odometry_and_rotation(rig):
    link, ap = rig
    ap.heartbeat()
    ap.conn.mav.attitude_send(ap.ms, 0.1, -0.2, math.pi / 2, 0.01, 0.02, 0.03)
    assert wait_for(lambda: link.attitude_time > -math.inf)
    ap.conn.mav.local_position_ned_send(ap.ms, 1.0, 2.0, 3.0, 1.0, 0.0, 0.0)  # north
    assert wait_for(lambda: link.position_time > -math.inf)
    eta, nu = np.zeros(6), np.zeros(6)
    link.copy_state(eta, nu)
    np.testing.assert_allclose(nu[:3], rotation_rpy(0.1, -0.2, math.pi / 2).T @ [1, 0, 0],
                               atol=1e-6)
    q = quaternion_from_rpy(0.3, 0.1, -1.0)
    np.testing.assert_allclose(rpy_from_quaternion(*q), (0.3, 0.1, -1.0), atol=1e-12)
    t = ap.ms + 1000  # far enough in time not to be an implausible jump
    ap.conn.mav.attitude_quaternion_send(t, *q, 0.0, 0.0, 0.5)
    assert wait_for(lambda: link.attitude_time >= t * 1e-3)
    link.copy_state(eta, nu)
    np.testing.assert_allclose(eta[3:], (0.3, 0.1, -1.0), atol=1e-6)
    nan21 = [math.nan] * 21
    usec = (ap.ms + 2000) * 1000
    ap.conn.mav.odometry_send(usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 5, 6, 7,
                              quaternion_from_rpy(0, 0, 0.5), 0.2, 0.1, 0.0, 0, 0, 0.1,
                              nan21, nan21)
    assert wait_for(lambda: link.position_time >= usec * 1e-6)
    link.copy_state(eta, nu)
    np.testing.assert_allclose(eta, [5, 6, 7, 0, 0, 0.5], atol=1e-6)
    np.testing.assert_allclose(nu, [0.2, 0.1, 0, 0, 0, 0.1], atol=1e-6)  # body, as sent
    ap.conn.mav.odometry_send(usec + 1000, M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_FRD, 0, 0, 0,
                              (1, 0, 0, 0), 0, 0, 0, 0, 0, 0, nan21, nan21)
    assert wait_for(lambda: link.counters["unsupported_frames"] == 1)


def test_nan_wrong_sysid_out_of_order_and_jumps_are_dropped(rig):
    link, ap = rig
    intruder = Autopilot(link.local_port, sysid=2)
    camera = Autopilot(link.local_port, sysid=1, compid=100)
    try:
        t = ap.ms + 1000
        ap.conn.mav.attitude_send(t, 0.1, 0.1, 0.1, 0, 0, 0)
        ap.conn.mav.local_position_ned_send(t, 1, 1, 1, 0, 0, 0)
        assert wait_for(lambda: link.position_time > -math.inf and link.attitude_time > -math.inf)
        ap.conn.mav.attitude_send(t + 20, math.nan, 0, 0, 0, 0, 0)
        ap.conn.mav.attitude_send(t + 20, 0.1, 0.1, 0.1, 99.0, 0, 0)  # 99 rad/s
        ap.conn.mav.attitude_send(t - 500, 0.2, 0.2, 0.2, 0, 0, 0)  # older than the newest
        intruder.conn.mav.attitude_send(t + 40, 1.0, 1.0, 1.0, 0, 0, 0)
        camera.conn.mav.attitude_send(t + 40, 1.0, 1.0, 1.0, 0, 0, 0)
        ap.conn.mav.local_position_ned_send(t + 100, 100, 1, 1, 0, 0, 0)  # 99 m in 0.1 s
        ap.conn.mav.attitude_send(t + 200, 0.15, 0.1, 0.1, 0, 0, 0)  # a good one, last
        assert wait_for(lambda: link.attitude_time >= (t + 200) * 1e-3)
        eta, nu = np.zeros(6), np.zeros(6)
        link.copy_state(eta, nu)
        np.testing.assert_allclose(eta, [1, 1, 1, 0.15, 0.1, 0.1], atol=1e-6)
        c = link.counters
        assert (c["rejected_nonfinite"], c["rejected_range"], c["out_of_order"],
                c["other_systems"], c["other_components"], c["rejected_jump"]) == (
                    1, 1, 1, 1, 1, 1)
        for k in range(5):  # a jump that persists is an estimator reset: accepted
            ap.conn.mav.local_position_ned_send(t + 300 + 100 * k, 100, 1, 1, 0, 0, 0)
        assert wait_for(lambda: link.counters["jump_resets"] == 1)
        link.copy_state(eta, nu)
        assert eta[0] == 100
    finally:
        intruder.close()
        camera.close()


def test_reboot_and_a_clock_running_ahead_restart_the_streams(rig):
    link, ap = rig
    eta, nu = np.zeros(6), np.zeros(6)
    t = ap.ms + 100_000
    ap.conn.mav.attitude_send(t, 0.1, 0, 0, 0, 0, 0)
    assert wait_for(lambda: link.attitude_time == t * 1e-3)
    # 100 s further on the autopilot's clock a moment later on ours: another clock (another
    # source, an autopilot restarted long ago): accepted at once, a reset of the estimate
    ap.conn.mav.attitude_send(t + 100_000, 0.5, 0, 0, 0, 0, 0)
    assert wait_for(lambda: link.counters["clock_jumps"] == 1)
    link.copy_state(eta, nu)
    assert eta[3] == pytest.approx(0.5)
    ap.conn.mav.attitude_send(1000, -0.3, 0, 0, 0, 0, 0)  # back to 1 s since boot: a reboot
    assert wait_for(lambda: link.counters["reboots"] == 1)
    link.copy_state(eta, nu)
    assert eta[3] == pytest.approx(-0.3)
    ap.conn.mav.attitude_send(1020, -0.29, 0, 0, 0, 0, 0)  # and on from there
    assert wait_for(lambda: link.attitude_time == 1.02)
    assert link.resets == 2 and link.counters["out_of_order"] == 0
    # an autopilot that ran for less than 5 s before it restarted: its clock steps back by
    # less, but every message is older than the streams: the fifth in a row is a reboot
    ap.conn.mav.attitude_send(4000, 0.2, 0, 0, 0, 0, 0)
    assert wait_for(lambda: link.attitude_time == 4.0)
    for k in range(5):
        ap.conn.mav.attitude_send(100 + 50 * k, 0.3, 0, 0, 0, 0, 0)
    assert wait_for(lambda: link.counters["reboots"] == 2)
    assert link.counters["out_of_order"] == 4 and link.attitude_time == 0.3


def test_heartbeat_interval_requests_link_loss_and_recovery(rig):
    link, ap = rig
    ap.heartbeat()
    hb = ap.recv("HEARTBEAT")
    assert hb is not None and hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER
    assert wait_for(lambda: link.link_ok)
    for _ in range(2):  # ATTITUDE, then LOCAL_POSITION_NED: one at a time, each acknowledged
        cmd = ap.recv("COMMAND_LONG")
        assert cmd.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
        ap.conn.mav.command_ack_send(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED)
    assert wait_for(lambda: link.stats()["intervals"] == {"ATTITUDE": "accepted",
                                                        "LOCAL_POSITION_NED": "accepted"})
    t = ap.ms
    ap.conn.mav.attitude_send(t, 0, 0, 0, 0, 0, 0)
    assert wait_for(lambda: link.attitude_time >= t * 1e-3)
    eta, nu = np.zeros(6), np.zeros(6)
    stamp0, _ = link.copy_state(eta, nu)
    # silence: the link is lost after link_timeout_s, the stamps stop (the daemon degrades)
    assert wait_for(lambda: not link.link_ok, 3.0)
    assert link.counters["link_losses"] == 1
    assert wait_for(lambda: time.monotonic() - stamp0 > 0.5)  # (the heartbeat may be older)
    assert link.copy_state(eta, nu)[0] == stamp0  # no newer stamp while silent
    # recovery: heartbeat and data again, the rates are requested again
    ap.heartbeat()
    ap.conn.mav.attitude_send(ap.ms, 0, 0, 0.2, 0, 0, 0)
    assert wait_for(lambda: link.link_ok and link.copy_state(eta, nu)[0] > stamp0)
    assert ap.recv("COMMAND_LONG") is not None


def test_manual_control_scaling_round_trip():
    max_w = np.array([300, 300, 600, 105, 105, 120.0])
    assert manual_control_axes(np.zeros(6), max_w) == (0, 0, 500, 0, 0, 0)
    x, y, z, r, s, t = manual_control_axes(np.array([150, -300, -600, 10.5, -52.5, 1e6]), max_w)
    assert (x, y, z, r, s, t) == (500, -1000, 1000, 1000, -500, 100)  # z up = 1000, r clipped
    assert manual_control_axes(np.array([math.nan] * 6), max_w) == (0, 0, 500, 0, 0, 0)
    w = np.array([30.0, -60.0, 120.0, 21.0, -10.5, 12.0])
    np.testing.assert_allclose(wrench_from_axes(*manual_control_axes(w, max_w), max_w), w,
                               atol=0.6)


def test_manual_control_only_when_the_vehicle_controller_is_on(rig):
    link, ap = rig
    ap.heartbeat()
    assert wait_for(lambda: link.link_ok)
    can_cfg = dataclasses.replace(
        CFG.backend.can, startup_timeout_s=0.0,
        buses=(dataclasses.replace(CFG.backend.can.buses[0], interface="virtual",
                                   channel=f"mc-{time.monotonic_ns()}"),))
    backend = HardwareBackend(CFG, link, CanJoints(can_cfg))
    backend.activate()
    try:
        zero = np.zeros(6)
        for _ in range(20):  # passive vehicle: nothing to the thrusters
            assert backend.write(time.monotonic(), 0.002, Command(zero, None))
            time.sleep(0.002)
        assert ap.recv("MANUAL_CONTROL", timeout=0.3) is None
        backend.write(time.monotonic(), 0.002, Command(zero, np.array([150, 0, 0, 0, 0, 0.])))
        mc = ap.recv("MANUAL_CONTROL")
        assert (mc.target, mc.x, mc.y, mc.z, mc.r, mc.enabled_extensions) == (1, 500, 0, 500, 0,
                                                                               3)
        backend.write(time.monotonic(), 0.002, Command(zero, None))  # off: one neutral
        mc = ap.recv("MANUAL_CONTROL")
        assert (mc.x, mc.y, mc.z, mc.r, mc.s, mc.t) == (0, 0, 500, 0, 0, 0)
        for _ in range(10):
            backend.write(time.monotonic(), 0.002, Command(zero, None))
        assert ap.recv("MANUAL_CONTROL", timeout=0.3) is None
        m = backend.read(time.monotonic(), 0.002)
        assert np.isnan(m.joints.stamp).all()  # no joint ever answered
    finally:
        backend.shutdown()
        backend.shutdown()
    assert backend.write(0.0, 0.002, Command(np.zeros(6))) is False  # refused unless active
