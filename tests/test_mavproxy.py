"""The fault-injecting MAVLink proxy over real loopback UDP: a pymavlink sender (the sim) ->
MavProxy -> a pymavlink receiver or the real MavlinkLink (the daemon). Every fault is seeded,
and the counts are checked against the proxy's own counters, so nothing depends on timing
except the freeze (checked with generous margins)."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.mavlink import MavlinkLink, mavutil, quaternion_from_rpy
from sim.mavproxy import REORDER_HOLD_MAX_S, MavFaults, MavProxy, ardusub_tlogs, tlog_records
from tests.support import Autopilot, wait_for
from uvmsd.config import load_config

ROOT = Path(__file__).resolve().parents[1]
TLOGS = ardusub_tlogs()
CRASH = TLOGS / "distance-sensor-crash.tlog"
CFG = load_config(ROOT / "config" / "odin-hil.yaml")
M = mavutil.mavlink
NAN21 = [math.nan] * 21


def _drain(conn, out: list, kind: str | None = None) -> None:
    while (m := conn.recv_msg()) is not None:
        if kind is None or m.get_type() == kind:
            out.append(m)


def _paced(proxy: MavProxy, send, n: int, drain=lambda: None, batch: int = 40) -> None:
    """``send(k)`` for k < n in batches that the proxy has read before the next one (no
    socket buffer can overflow, however slow the machine); ``drain`` keeps the far end read."""
    base = proxy.stats()["from_sim"]
    for k in range(n):
        send(k)
        if k % batch == batch - 1 or k == n - 1:
            assert wait_for(lambda k=k: (drain(), proxy.stats()["from_sim"] - base > k)[1])


@pytest.fixture
def rx():
    """A pymavlink ``udpin`` receiver standing in for the daemon: (connection, port)."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=2,
                                      dialect="ardupilotmega")
    yield conn, conn.port.getsockname()[1]
    conn.close()


@pytest.fixture
def chain(rx):
    """sim -> proxy -> receiver; the proxy's faults are set by the test."""
    conn, port = rx
    proxy = MavProxy(port).start()
    sim = Autopilot(proxy.port)
    yield sim, proxy, conn
    sim.conn.close()
    proxy.stop()


def _attitudes(sim: Autopilot, proxy: MavProxy, conn, n: int) -> list:
    """Send ATTITUDE k = 0..n-1 (time_boot_ms = k); everything the receiver got, in order."""
    got: list = []
    _paced(proxy, lambda k: sim.conn.mav.attitude_send(k, 0, 0, 0, 0, 0, 0), n,
           lambda: _drain(conn, got, "ATTITUDE"))
    assert wait_for(lambda: (_drain(conn, got, "ATTITUDE"), _settled(proxy, len(got)))[1],
                    REORDER_HOLD_MAX_S + 3.0)
    return got


def _settled(proxy: MavProxy, received: int) -> bool:
    """Nothing held back, and all the proxy forwarded has been received."""
    s = proxy.stats()
    return s["held"] == 0 and received >= s["to_daemon"]


# ---------------------------------------------------------------------------------- api


def test_validation_lifecycle_and_sockets(rx):
    for bad in ({"drop": 1.5}, {"nan": -0.1}, {"duplicate": math.nan}, {"reorder": "x"},
                {"block": 1}, {"seed": 1.5}):
        with pytest.raises(ValueError):
            MavFaults(**bad)
    with pytest.raises(ValueError):
        MavProxy(rx[1], host="192.0.2.1")  # not loopback
    proxy = MavProxy(rx[1], faults=MavFaults(drop=0.1, seed=1))
    assert proxy.port > 0 and proxy.stats()["to_daemon"] == 0
    with pytest.raises(ValueError):
        proxy.freeze(-1.0)
    with pytest.raises(ValueError):
        proxy.inject_tlog(CRASH, speed=0.0)
    with pytest.raises(ValueError):
        proxy.set_faults({"drop": 0.5})
    with proxy as p:
        assert p is proxy and p.start() is p
    proxy.stop()  # twice: no error
    assert proxy._sim_sock.fileno() == -1 and proxy._daemon_sock.fileno() == -1
    assert not proxy._thread.is_alive()


# ---------------------------------------------------------------------------------- faults


def test_drop_rate_within_statistical_bounds(chain):
    sim, proxy, conn = chain
    proxy.set_faults(MavFaults(drop=0.3, seed=11))
    got = _attitudes(sim, proxy, conn, 600)
    s = proxy.stats()
    assert s["from_sim"] == 600 and s["to_daemon"] == len(got) == 600 - s["dropped"]
    assert 120 <= s["dropped"] <= 240  # mean 180, sd 11: beyond 5 sd
    times = [m.time_boot_ms for m in got]
    assert times == sorted(set(times))  # only losses: no copies, same order


def test_duplicates_arrive_back_to_back(chain):
    sim, proxy, conn = chain
    proxy.set_faults(MavFaults(duplicate=0.25, seed=12))
    got = _attitudes(sim, proxy, conn, 400)
    s = proxy.stats()
    assert 50 <= s["duplicated"] <= 150 and len(got) == 400 + s["duplicated"]
    times = [m.time_boot_ms for m in got]
    assert sorted(set(times)) == list(range(400))
    pairs = sum(a == b for a, b in zip(times, times[1:], strict=False))
    assert pairs == s["duplicated"]
    assert all(times[i] <= times[i + 1] for i in range(len(times) - 1))


def test_reorder_swaps_with_the_next_datagram(chain):
    sim, proxy, conn = chain
    proxy.set_faults(MavFaults(reorder=0.2, seed=13))
    got = _attitudes(sim, proxy, conn, 400)
    s = proxy.stats()
    times = [m.time_boot_ms for m in got]
    assert sorted(times) == list(range(400))  # nothing lost or copied
    inversions = [i for i in range(1, len(times)) if times[i] < times[i - 1]]
    assert all(times[i] == times[i - 1] - 1 for i in inversions)  # swapped with the next one
    assert 30 <= s["reordered"] <= 110 and len(inversions) in (s["reordered"] - 1, s["reordered"])


def test_nan_fields_are_well_formed(chain):
    sim, proxy, conn = chain
    proxy.set_faults(MavFaults(nan=1.0, seed=14))
    mav = sim.conn.mav
    q = quaternion_from_rpy(0.1, 0.2, 0.3)
    sends = [
        lambda: mav.heartbeat_send(M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0),
        lambda: mav.attitude_send(100, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03),
        lambda: mav.attitude_quaternion_send(101, *q, 0.01, 0.02, 0.03),
        lambda: mav.local_position_ned_send(102, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3),
        lambda: mav.odometry_send(103000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 1, 2, 3,
                                  q, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, [0.0] * 21, [0.0] * 21),
        # MAVLink 1 framing is kept
        lambda: mav.send(mav.attitude_encode(104, 0.1, 0.2, 0.3, 0, 0, 0), force_mavlink1=True),
    ]
    got: list = []
    _paced(proxy, lambda k: sends[k](), len(sends), lambda: _drain(conn, got))
    assert wait_for(lambda: (_drain(conn, got), len(got) >= len(sends))[1])
    assert [m.get_type() for m in got] == ["HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION",
                                           "LOCAL_POSITION_NED", "ODOMETRY", "ATTITUDE"]
    assert [m.get_seq() for m in got] == list(range(len(sends)))  # the sender's sequence
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 1) for m in got)
    assert proxy.stats()["nan_messages"] == 5
    hb, att, attq, pos, odo, att1 = got
    assert hb.type == M.MAV_TYPE_SUBMARINE  # not a state message: untouched
    assert (att.time_boot_ms, attq.time_boot_ms, pos.time_boot_ms, odo.time_usec,
            att1.time_boot_ms) == (100, 101, 102, 103000, 104)  # integers kept
    assert (odo.frame_id, odo.child_frame_id) == (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD)
    floats = [att.roll, att.yawspeed, att1.pitch, attq.q1, attq.q4, attq.rollspeed, pos.x,
              pos.vz, odo.x, *odo.q, odo.vx, odo.yawspeed, *odo.pose_covariance]
    assert all(math.isnan(v) for v in floats)
    assert att1.get_msgbuf()[0] == 0xFE and got[1].get_msgbuf()[0] == 0xFD
    check = mavutil.mavlink.MAVLink(None)  # a fresh decoder checks the CRC of every frame
    for m in got:
        assert check.decode(bytearray(m.get_msgbuf())).get_type() == m.get_type()


def test_freeze_leaves_a_gap_then_traffic_resumes(chain):
    sim, proxy, conn = chain
    got: list = []
    # a 2 s freeze (windows of whole seconds: a loaded machine may run the proxy late)
    t_end = time.monotonic() + 2.6
    frozen_at = None
    while (now := time.monotonic()) < t_end:  # 100 Hz, stamped with the sender's clock
        if frozen_at is None and now > t_end - 2.3:
            before = time.monotonic()
            proxy.freeze(2.0)
            frozen_at = (before, time.monotonic())
        sim.conn.mav.attitude_send(sim.ms, 0, 0, 0, 0, 0, 0)
        _drain(conn, got, "ATTITUDE")
        time.sleep(0.01)
    assert wait_for(lambda: (_drain(conn, got, "ATTITUDE"),
                             len(got) >= proxy.stats()["to_daemon"])[1])
    sent = [sim.boot + m.time_boot_ms * 1e-3 for m in got]  # when each was sent
    # nothing sent well inside the window got through; traffic before and after it did
    # (a datagram sent late in the window may slip through if the proxy reads it 1 s late)
    assert not [t for t in sent if frozen_at[1] + 0.005 < t < frozen_at[0] + 1.0]
    assert any(t < frozen_at[0] for t in sent) and any(t > frozen_at[0] + 2.0 for t in sent)
    assert max(b - a for a, b in zip(sent, sent[1:], strict=False)) > 0.95
    assert proxy.stats()["frozen_dropped"] >= 20


def test_block_then_unblock(chain):
    sim, proxy, conn = chain
    proxy.set_faults(MavFaults(block=True))
    _paced(proxy, lambda k: sim.conn.mav.attitude_send(k, 0, 0, 0, 0, 0, 0), 30)
    got: list = []
    assert wait_for(lambda: proxy.stats()["blocked"] == 30)  # all read (and blocked)
    _drain(conn, got)
    assert got == [] and proxy.stats()["to_daemon"] == 0
    proxy.set_faults(MavFaults())
    _paced(proxy, lambda k: sim.conn.mav.attitude_send(100 + k, 0, 0, 0, 0, 0, 0), 10)
    assert wait_for(lambda: (_drain(conn, got), len(got) >= 10)[1])
    assert [m.time_boot_ms for m in got] == list(range(100, 110))


def test_reply_path_to_the_last_sim_address(chain):
    sim, proxy, conn = chain
    sim.heartbeat()
    assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0) is not None
    conn.mav.command_ack_send(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED)  # udpin
    ack = sim.recv("COMMAND_ACK")  # answers its last sender: the proxy, which forwards it
    assert ack is not None and ack.get_srcSystem() == 2
    assert proxy.stats()["to_sim"] == 1


def test_inject_tlog_delivers_bad_data(chain):
    sim, proxy, conn = chain
    proxy.set_faults(MavFaults(block=True))  # the log in the sim's place
    start, stop = 18000, 20000
    records = tlog_records(CRASH)[start:stop]
    parser = mavutil.mavlink.MAVLink(None)
    parser.robust_parsing = True
    expected = sum(m.get_type() == "BAD_DATA" for _, pkt in records
                   for m in parser.parse_buffer(pkt) or [])
    assert expected > 20
    t0 = time.monotonic()
    thread = proxy.inject_tlog(CRASH, start, stop, speed=20.0)
    sim.heartbeat()  # blocked: only the log reaches the receiver
    got: list = []
    while thread.is_alive():
        conn.select(0.02)
        _drain(conn, got)
    elapsed = time.monotonic() - t0
    thread.join()
    wait_for(lambda: (_drain(conn, got),  # what the proxy forwarded has arrived
                      sum(m.get_type() == "BAD_DATA" for m in got) >= 0.8 * expected)[1])
    span = (records[-1][0] - records[0][0]) / 20.0
    assert elapsed >= 0.9 * span  # the recorded spacing, sped up
    assert proxy.stats()["injected"] == len(records) and proxy.stats()["blocked"] == 1
    bad = sum(m.get_type() == "BAD_DATA" for m in got)
    assert 0.8 * expected <= bad <= expected + 5


def test_stop_ends_a_running_injection(rx):
    proxy = MavProxy(rx[1]).start()
    thread = proxy.inject_tlog(CRASH, 0, 5000, speed=1.0)  # 30 s of log
    assert wait_for(lambda: proxy.stats()["injected"] > 0)
    t0 = time.monotonic()
    proxy.stop()
    assert not thread.is_alive() and time.monotonic() - t0 < 10.0  # not the log's 30 s
    assert 0 < proxy.stats()["injected"] < 5000


# ---------------------------------------------------------------------------------- driver


@pytest.fixture
def link_chain():
    """sim -> proxy -> the real MavlinkLink (udpin, a free port)."""
    cfg = dataclasses.replace(CFG.backend.mavlink, url="udpin:127.0.0.1:0", link_timeout_s=0.5)
    link = MavlinkLink(cfg, 1025.0, 9.81)
    link.open()
    proxy = MavProxy(link.local_port).start()
    sim = Autopilot(proxy.port)
    yield sim, proxy, link
    sim.conn.close()
    proxy.stop()
    link.close()


def _delivered(proxy: MavProxy, link: MavlinkLink) -> bool:
    return _settled(proxy, link.counters["messages"] + link.counters["bad_data"])


def test_driver_rejects_nan_messages(link_chain):
    sim, proxy, link = link_chain
    mav, eta, nu = sim.conn.mav, np.zeros(6), np.zeros(6)

    def send(k: int) -> None:  # all four state messages, a fresh time each, slowly moving
        t, a, x = 1000 + 20 * k, 0.001 * k, 0.001 * k
        q = quaternion_from_rpy(a, 0.0, a)
        kind = k % 4
        if kind == 0:
            mav.attitude_send(t, a, 0.0, a, 0, 0, 0)
        elif kind == 1:
            mav.attitude_quaternion_send(t, *q, 0, 0, 0)
        elif kind == 2:
            mav.local_position_ned_send(t, x, x, 1.0, 0, 0, 0)
        else:
            mav.odometry_send(t * 1000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, x, x, 1.0,
                              q, 0, 0, 0, 0, 0, 0, NAN21, NAN21)

    proxy.set_faults(MavFaults(nan=1.0, seed=21))  # all NaN: nothing enters the state
    _paced(proxy, send, 20)
    assert wait_for(lambda: link.counters["rejected_nonfinite"] >= 20)
    assert all(math.isnan(t) for t in link.copy_state(eta, nu))
    assert (eta == 0).all() and (nu == 0).all()
    assert link.attitude_time == link.position_time == -math.inf

    proxy.set_faults(MavFaults(nan=0.5, seed=22))
    finite = []

    def send_and_look(k: int) -> None:
        send(20 + k)
        link.copy_state(eta, nu)
        finite.append(np.isfinite(eta).all() and np.isfinite(nu).all())

    _paced(proxy, send_and_look, 200)
    assert wait_for(lambda: _delivered(proxy, link) and link.counters[
        "rejected_nonfinite"] >= proxy.stats()["nan_messages"])
    s, c = proxy.stats(), link.counters
    assert 60 <= s["nan_messages"] - 20 <= 140
    assert c["rejected_nonfinite"] == s["nan_messages"]  # each NaN message: one rejection
    assert (c["rejected_range"], c["rejected_jump"], c["out_of_order"], c["decode_errors"]) == (
        0, 0, 0, 0)
    link.copy_state(eta, nu)
    assert np.isfinite(eta).all() and np.isfinite(nu).all() and all(finite)
    assert link.attitude_time > -math.inf and link.position_time > -math.inf


def test_driver_duplicates_and_reordering_never_move_the_state_back(link_chain):
    sim, proxy, link = link_chain
    seen: list[tuple[float, float]] = []
    handle = link._handle

    def spy(msg, now):  # every message the driver handles: the state right after it
        handle(msg, now)
        seen.append((link.attitude_time, link.eta[5]))

    link._handle = spy
    proxy.set_faults(MavFaults(duplicate=0.2, reorder=0.2, seed=23))
    n = 300
    _paced(proxy, lambda k: sim.conn.mav.attitude_send(1000 + 20 * k, 0, 0, 0.002 * k, 0, 0,
                                                       0.1), n)
    assert wait_for(lambda: _settled(proxy, len(seen)), REORDER_HOLD_MAX_S + 3.0)
    s, c = proxy.stats(), link.counters
    assert c["messages"] == s["to_daemon"] == n + s["duplicated"] == len(seen)
    assert s["duplicated"] > 20 and s["reordered"] > 20
    # each held datagram arrives after a newer one: dropped as out of order (twice if it was
    # also duplicated), except a last one sent alone after REORDER_HOLD_MAX_S
    assert s["reordered"] - 1 <= c["out_of_order"] <= 2 * s["reordered"]
    times = [t for t, _ in seen]
    yaws = [y for _, y in seen]
    assert times == sorted(times) and yaws == sorted(yaws)
    assert times[-1] == pytest.approx((1000 + 20 * (n - 1)) * 1e-3)
    assert yaws[-1] == pytest.approx(0.002 * (n - 1))
    assert c["rejected_jump"] == 0


def test_driver_freeze_ages_the_stamps_and_they_refresh(link_chain):
    sim, proxy, link = link_chain
    stop = threading.Event()

    def autopilot() -> None:  # 50 Hz attitude, 10 Hz position, 5 Hz heartbeat
        k = 0
        while not stop.wait(0.02):
            if k % 10 == 0:
                sim.heartbeat()
            sim.conn.mav.attitude_send(sim.ms, 0, 0, 0.1, 0, 0, 0)
            if k % 5 == 0:
                sim.conn.mav.local_position_ned_send(sim.ms, 1.0, 2.0, 3.0, 0, 0, 0)
            k += 1

    thread = threading.Thread(target=autopilot, daemon=True)
    thread.start()
    eta, nu = np.zeros(6), np.zeros(6)

    def stamps_after(t: float) -> bool:  # both stamps newer than t (NaN = never: False)
        return all(s > t for s in link.copy_state(eta, nu))

    try:
        assert wait_for(lambda: link.link_ok and stamps_after(time.monotonic() - 0.5))
        t0 = time.monotonic()
        proxy.freeze(2.0)  # whole seconds: a loaded machine may run any thread late
        assert wait_for(lambda: not link.link_ok, 10.0)  # no HEARTBEAT for link_timeout_s
        time.sleep(max(t0 + 1.6 - time.monotonic(), 0.0))
        att, pos = link.copy_state(eta, nu)
        now = time.monotonic()
        assert att < t0 + 1.0 and pos < t0 + 1.0 and now - max(att, pos) > 0.5  # old
        assert wait_for(lambda: stamps_after(t0 + 2.0), 10.0)  # refreshed
        assert wait_for(lambda: link.link_ok, 10.0)
    finally:
        stop.set()
        thread.join()
    assert link.counters["link_losses"] >= 1 and proxy.stats()["frozen_dropped"] >= 20
    np.testing.assert_allclose(eta, [1, 2, 3, 0, 0, 0.1], atol=1e-6)


def test_driver_replies_reach_the_sim(link_chain):
    sim, proxy, link = link_chain
    sim.heartbeat()
    for _ in range(2):  # the rate requests come back through the proxy, one at a time
        cmd = sim.recv("COMMAND_LONG")
        assert cmd is not None and cmd.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
        sim.conn.mav.command_ack_send(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED)
    assert wait_for(lambda: set(link.stats()["intervals"].values()) == {"accepted"})
    assert proxy.stats()["to_sim"] >= 2


def test_driver_survives_the_crash_log_injected(link_chain):
    sim, proxy, link = link_chain
    proxy.set_faults(MavFaults(block=True))
    start, stop = 18000, 20000
    records = tlog_records(CRASH)[start:stop]
    parser = mavutil.mavlink.MAVLink(None)
    parser.robust_parsing = True
    last_att, bad = None, 0
    for _, pkt in records:
        for m in parser.parse_buffer(pkt) or []:
            if m.get_type() == "BAD_DATA":
                bad += 1
            elif m.get_type() == "ATTITUDE" and (m.get_srcSystem(), m.get_srcComponent()) == (
                    1, 1):
                last_att = m
    proxy.inject_tlog(CRASH, start, stop, speed=20.0).join(10.0)
    assert wait_for(lambda: link.attitude_time >= last_att.time_boot_ms * 1e-3)
    eta, nu = np.zeros(6), np.zeros(6)
    link.copy_state(eta, nu)
    np.testing.assert_allclose(eta[3:], [last_att.roll, last_att.pitch, last_att.yaw],
                               atol=1e-6)
    c = link.counters
    assert 1 <= c["bad_data"] <= bad + 5 and c["rejected_jump"] == 0 and link.link_ok
    assert proxy.stats()["injected"] == len(records)
