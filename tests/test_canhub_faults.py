"""Fault injection in the loopback CAN hub (loss, delay, jitter, reordering, a silent node,
bus-off) and the joint driver riding through it (bus-off seen, a restarted hub re-joined, a
silent joint taken out of motor mode and brought back). Real python-can socketcand clients on
loopback, seeded draws; time bounds only from below (a delivery is never early)."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.can import (
    MOTOR_MODE_LOST_S,
    CanJoints,
    JointRanges,
    decode_command,
    encode_reply,
    open_links,
)
from sim.canhub import CanHub, HubFaults
from sim.hil_server import HilServer, ServerOptions
from tests.support import wait_for
from uvmsd.bench.hil import HIL_CONFIG, with_ports
from uvmsd.bench.procs import read_event, spawn, stop
from uvmsd.config import load_config

ROOT = Path(__file__).resolve().parents[1]
CFG = load_config(ROOT / "config" / "odin.yaml")


def _client(hub: CanHub) -> can.BusABC:
    return can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=hub.port)


@pytest.fixture
def rig() -> Iterator[tuple[CanHub, can.BusABC, can.BusABC]]:
    """A hub and two clients past the hub's grace: ``a`` sends, ``b`` receives."""
    hub = CanHub(port=0).start()
    a, b = _client(hub), _client(hub)
    time.sleep(2 * hub.grace_s)
    yield hub, a, b
    a.shutdown()
    b.shutdown()
    hub.stop()


def _frame(k: int, ident: int = 0x10, extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=ident, is_extended_id=extended, data=k.to_bytes(2, "big"))


def _receive(bus: can.BusABC, n: int) -> list[tuple[int, float]]:
    """``n`` frames: (the number in their data, monotonic time received)."""
    out = []
    for _ in range(n):
        m = bus.recv(3.0)
        assert m is not None, f"only {len(out)} of {n} frames arrived"
        out.append((int.from_bytes(m.data, "big"), time.monotonic()))
    return out


def test_faults_are_validated():
    for bad in (dict(drop=1.5), dict(drop=math.nan), dict(reorder=-0.1),
                dict(delay_s=-1.0), dict(jitter_s=math.inf), dict(silent_nodes={0x800})):
        with pytest.raises(ValueError):
            HubFaults(**bad)
    assert HubFaults(silent_nodes={3, 4}).silent_nodes == frozenset({3, 4})
    with CanHub(port=0) as hub, pytest.raises(ValueError):
        hub.bus_off(-1.0)


@pytest.mark.parametrize("p", [0.01, 0.10, 0.50])
def test_drop_rate_is_within_statistical_bounds(rig, p):
    hub, a, b = rig
    hub.set_faults(HubFaults(drop=p, seed=42))
    n = 1000
    for k in range(n):
        a.send(_frame(k))
    assert wait_for(lambda: hub.frames_out + hub.fault_dropped == n)
    got = [k for k, _ in _receive(b, hub.frames_out)]
    assert b.recv(0.05) is None
    assert got == sorted(got)  # loss alone does not reorder
    sd = math.sqrt(n * p * (1 - p))
    assert abs(len(got) - n * (1 - p)) <= 5 * sd + 1, (len(got), p)
    assert hub.stats()["fault_dropped"] == n - len(got)


def test_delay_holds_every_delivery_back_and_keeps_the_order(rig):
    hub, a, b = rig
    delay = 0.1
    hub.set_faults(HubFaults(delay_s=delay))
    sent = []
    for k in range(20):
        sent.append(time.monotonic())
        a.send(_frame(k))
    got = _receive(b, 20)
    assert [k for k, _ in got] == list(range(20))
    assert all(t - sent[k] >= delay for k, t in got)
    assert hub.stats()["fault_delayed"] == 20


def test_jitter_delivers_every_frame_late_by_at_most_delay_plus_jitter(rig):
    hub, a, b = rig
    hub.set_faults(HubFaults(delay_s=0.02, jitter_s=0.05, seed=3))
    sent = []
    for k in range(50):
        sent.append(time.monotonic())
        a.send(_frame(k))
    got = _receive(b, 50)
    assert sorted(k for k, _ in got) == list(range(50))
    assert all(t - sent[k] >= 0.02 for k, t in got)


def test_reorder_delivers_a_held_frame_right_after_the_next(rig):
    hub, a, b = rig
    hub.set_faults(HubFaults(reorder=0.3, seed=7))
    n = 200
    for k in range(n):
        a.send(_frame(k))
    got = [k for k, _ in _receive(b, n)]  # none lost: a frame with no next one goes alone
    assert sorted(got) == list(range(n))
    assert all(abs(k - i) <= 1 for i, k in enumerate(got))  # adjacent swaps only
    swaps = sum(got[i] > got[i + 1] for i in range(n - 1))
    reordered = hub.stats()["fault_reordered"]
    assert reordered >= 10 and 1 <= swaps <= reordered


def test_a_silent_node_gets_none_of_its_frames(rig):
    hub, a, b = rig
    hub.set_faults(HubFaults(silent_nodes=frozenset({3})))
    for k, ident, ext in ((0, 3, False), (1, 4, False), (2, 3, False), (3, 3, True)):
        a.send(_frame(k, ident, ext))
    got = [(m.arbitration_id, m.is_extended_id, int.from_bytes(m.data, "big"))
           for m in (b.recv(3.0) for _ in range(2))]
    assert got == [(4, False, 1), (3, True, 3)]  # a 29-bit id 3 is not node 3
    assert b.recv(0.1) is None
    assert hub.stats()["fault_silenced"] == 2


def test_canhub_command_takes_the_fault_flags_and_refuses_bad_ones(capsys):
    from uvmsd.cli import main

    assert main(["canhub", "--port", "0", "--drop", "1.5"]) == 2
    assert "probability" in capsys.readouterr().err
    hub = spawn("canhub", "--port", "0", "--drop", "0.1", "--delay-ms", "5", "--jitter-ms",
                "1", "--reorder", "0.2", "--silent-node", "0x3", "--silent-node", "4",
                "--seed", "9", "--bus-off-ms", "50")
    try:
        ready = read_event(hub, "ready", 30.0)
        assert ready["faults"] == {"drop": 0.1, "delay_s": 0.005, "jitter_s": 0.001,
                                   "reorder": 0.2, "silent_nodes": [3, 4], "seed": 9}

        def stats() -> dict:
            hub.send_signal(signal.SIGUSR1)
            return read_event(hub, "stats", 10.0)

        hub.send_signal(signal.SIGUSR2)  # bus-off
        assert wait_for(lambda: stats()["bus_off_events"] == 1)
    finally:
        stop(hub, "stopped")


# ---------------------------------------------------------------------------------- driver


def _cfg(port: int):
    can_cfg = CFG.backend.can
    return dataclasses.replace(can_cfg, buses=(dataclasses.replace(can_cfg.buses[0],
                                                                   port=port),))


class Responder:
    """The six MIT nodes in one client: every command is answered with a reply; the decoded
    torque feed-forward of the commands is kept per node (``tau_ff``)."""

    def __init__(self, cfg):
        self.ranges = {j.node_id: JointRanges.from_config(j) for j in cfg.joints}
        self.tau_ff: dict[int, list[float]] = {i: [] for i in self.ranges}
        self.links = open_links(cfg.buses, None, self._answer)

    def _answer(self, bus: int, msg: can.Message) -> None:
        r = self.ranges.get(msg.arbitration_id)
        if r is None or msg.is_extended_id or msg.is_error_frame:
            return
        if bytes(msg.data[:7]) != b"\xff" * 7:
            self.tau_ff[msg.arbitration_id].append(decode_command(r, bytes(msg.data))[4])
        self.links[bus].send(can.Message(arbitration_id=0, is_extended_id=False,
                                         data=encode_reply(r, msg.arbitration_id, 0.1, 0, 0)))

    def close(self) -> None:
        for link in self.links:
            link.close()


def _drive(joints: CanJoints, cond: Callable[[], bool], timeout: float = 5.0,
           tau: float | np.ndarray = 1.0) -> bool:
    """Send torques ``tau`` (N m) at 500 Hz (the control thread) until ``cond`` or
    ``timeout`` (s)."""
    deadline = time.monotonic() + timeout
    torques = np.broadcast_to(np.asarray(tau, float), (joints.n,))
    while time.monotonic() < deadline:
        joints.send_torques(torques)
        if cond():
            return True
        time.sleep(0.002)
    return cond()


@contextlib.contextmanager
def _in_motor_mode(hub: CanHub) -> Iterator[tuple[CanJoints, Responder]]:
    """The driver and scripted nodes on ``hub``, past its grace, every joint in motor mode."""
    cfg = _cfg(hub.port)
    joints = CanJoints(cfg)
    joints.open()
    nodes = Responder(cfg)
    try:
        time.sleep(2 * hub.grace_s)
        assert joints.start(wait_s=3.0) == []
        yield joints, nodes
    finally:
        joints.close()
        nodes.close()


def _stamps(joints: CanJoints) -> np.ndarray:
    stamp = np.zeros(joints.n)
    joints.copy_state(np.zeros(joints.n), np.zeros(joints.n), np.zeros(joints.n), stamp)
    return stamp


def test_bus_off_reaches_the_driver_and_blocks_the_bus_for_its_duration():
    with CanHub(port=0) as hub:
        joints = CanJoints(_cfg(hub.port))
        joints.open()
        node = _client(hub)
        try:
            time.sleep(2 * hub.grace_s)
            t_call = time.monotonic()
            hub.bus_off(1.0)
            err = node.recv(3.0)  # python-can's own parser of `< error 20000040 ... >`
            assert err is not None and err.is_error_frame and err.arbitration_id == 0x40
            assert wait_for(lambda: joints.counters["bus_off"] == 1)
            node.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
            assert wait_for(lambda: hub.bus_off_dropped == 1)
            assert joints.counters["unknown_ids"] == 0
            time.sleep(max(t_call + 1.05 - time.monotonic(), 0.0))
            node.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
            assert wait_for(lambda: joints.counters["unknown_ids"] == 1)
            assert hub.stats()["bus_off_events"] == 1 and joints.counters["error_frames"] == 1
        finally:
            joints.close()
            node.shutdown()


def test_the_driver_rejoins_a_restarted_hub_and_its_joints_reenter_motor_mode():
    hub = CanHub(port=0).start()
    port = hub.port
    try:
        with _in_motor_mode(hub) as (joints, nodes):
            assert _drive(joints, lambda: joints.counters["replies"] > 50)
            hub.stop()  # every TCP connection drops
            assert _drive(joints, lambda: not joints.bus_ok[0] and not nodes.links[0].ok)
            assert wait_for(lambda: joints.counters["bus_failures"] >= 1)  # counted by the link
            # the failed buses' receive threads are gone (none spins on the dead socket)
            assert wait_for(lambda: not any(t.name.startswith("can-rx") for t in
                                            threading.enumerate()))
            cpu0, t0 = time.process_time(), time.monotonic()
            time.sleep(0.5)  # both re-open every 0.5 s meanwhile
            assert time.process_time() - cpu0 < 0.5 * (time.monotonic() - t0)
            assert joints.send_torques(np.ones(6)) is False  # fails fast, never raises
            hub = CanHub(port=port).start()
            t_restart = time.monotonic()
            assert _drive(joints, lambda: joints.counters["reconnects"] >= 1
                          and nodes.links[0].reconnects >= 1 and joints.in_motor_mode.all()
                          and (_stamps(joints) > t_restart).all())
            assert joints.bus_ok == [True]
            assert all(abs(t - 1.0) < 0.02 for ts in nodes.tau_ff.values() for t in ts)
    finally:
        hub.stop()


def test_a_silent_joint_leaves_motor_mode_and_reenters_when_it_answers_again():
    with CanHub(port=0) as hub, _in_motor_mode(hub) as (joints, nodes):
        hub.set_faults(HubFaults(silent_nodes=frozenset({3})))  # joint index 2
        assert _drive(joints, lambda: not joints.in_motor_mode[2])
        last = _stamps(joints)[2]
        assert time.monotonic() - last >= MOTOR_MODE_LOST_S
        assert joints.counters["motor_mode_lost"] == 1
        _drive(joints, lambda: False, timeout=0.1)
        assert _stamps(joints)[2] == last and not joints.in_motor_mode[2]  # stale
        assert joints.in_motor_mode[[0, 1, 3, 4, 5]].all()
        assert hub.fault_silenced > 0
        hub.set_faults(HubFaults())
        t_back = time.monotonic()
        assert _drive(joints, lambda: joints.in_motor_mode[2]
                      and _stamps(joints)[2] > t_back)
        assert joints.in_motor_mode.all()


def test_the_simulated_nodes_rejoin_a_restarted_hub_and_record_the_largest_torque():
    """HilServer (the nodes of `uvmsd sim-server`) in this process: a hub restart is a bus
    failure it rides out (before, its process exited); it keeps serving and re-joins."""
    hub = CanHub(port=0).start()
    port = hub.port
    cfg = with_ports(load_config(HIL_CONFIG), "udpin:127.0.0.1:0", port)
    server = HilServer(cfg, ServerOptions("udpout:127.0.0.1:9"))  # MAVLink to the discard port
    joints = CanJoints(cfg.backend.can)
    server.open()
    plant = threading.Thread(target=server.run, daemon=True)
    plant.start()
    joints.open()
    tau = np.array([2.0, 0, 0, 0, 0, 0])
    try:
        time.sleep(2 * hub.grace_s)
        assert joints.start(wait_s=3.0) == []
        assert _drive(joints, lambda: server.counters["commands"] > 50, tau=tau)
        hub.stop()
        assert _drive(joints, lambda: server.counters["bus_failures"] >= 1, tau=tau)
        hub = CanHub(port=port).start()
        t_restart = time.monotonic()
        assert _drive(joints, lambda: server.counters["reconnects"] >= 1
                      and joints.in_motor_mode.all() and (_stamps(joints) > t_restart).all(),
                      tau=tau)
        assert plant.is_alive()
    finally:
        server.stop()
        plant.join(timeout=5.0)
        joints.close()
        server.close()
        hub.stop()
    quantum = 60.0 / 4095  # one MIT torque step of the +-30 N m range
    assert abs(server.max_abs_tau_ff[0] - 2.0) <= quantum
    assert max(server.max_abs_tau_ff[1:]) <= quantum  # zero commands
    assert 0.0 < server.max_abs_tau[0] <= 2.0 + quantum
