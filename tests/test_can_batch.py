"""One write per tick for all of a bus's frames (drivers/can.py): to a socketcand server the
six torque commands of a tick go out as ONE TCP write (python-can's client makes a write and a
setsockopt per frame), in joint order, and arrive at the loopback hub as six frames."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import can
import numpy as np

from drivers.can import CanJoints, JointRanges, decode_command
from sim.canhub import CanHub
from tests.support import wait_for
from uvmsd.config import load_config

CFG = load_config(Path(__file__).resolve().parent.parent / "config" / "odin.yaml")


class _RecordingSocketcand(can.BusABC):
    """A bus with python-can's socketcand ``_tcp_send`` hook, recording each write."""

    def __init__(self, fail: bool = False):
        super().__init__(channel="can0")
        self.writes: list[str] = []
        self.fail = fail

    def _tcp_send(self, text: str) -> None:
        if self.fail:
            raise OSError("the server went away")
        self.writes.append(text)

    def send(self, msg, timeout=None):  # pragma: no cover - the batch path is the one used
        raise AssertionError("frames must go out in one write")

    def _recv_internal(self, timeout):
        return None, False


def _joints(bus: can.BusABC) -> CanJoints:
    joints = CanJoints(CFG.backend.can, buses=[bus])
    joints.open()
    joints.in_motor_mode[:] = True  # as after start() with every node answering
    return joints


def test_a_tick_is_one_write_per_bus_in_joint_order():
    bus = _RecordingSocketcand()
    joints = _joints(bus)
    try:
        tau = np.linspace(-2.0, 2.0, joints.n)
        assert joints.send_torques(tau)
        assert len(bus.writes) == 1
        commands = bus.writes[0].split(">")[:-1]
        ids = [int(c.split()[2], 16) for c in commands]
        assert ids == [j.node_id for j in CFG.backend.can.joints]
        for i, c in enumerate(commands):
            data = bytes(int(b, 16) for b in c.split()[4:])
            torque = decode_command(JointRanges.from_config(CFG.backend.can.joints[i]), data)[4]
            assert abs(torque - tau[i]) < 0.02
        assert joints.counters["commands"] == joints.n
    finally:
        joints.close()


def test_a_failed_batch_counts_every_frame_and_takes_the_link_down():
    bus = _RecordingSocketcand(fail=True)
    joints = _joints(bus)
    try:
        assert not joints.send_torques(np.zeros(joints.n))
        assert joints.counters["send_errors"] == joints.n
        assert joints.bus_ok == [False]
    finally:
        joints.close()


def test_a_batch_through_the_hub_arrives_as_every_frame():
    with CanHub(port=0) as hub:
        cfg = dataclasses.replace(CFG.backend.can, buses=(
            dataclasses.replace(CFG.backend.can.buses[0], port=hub.port),))
        joints = CanJoints(cfg)
        node = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=hub.port)
        joints.open()
        try:
            assert wait_for(lambda: hub.stats()["clients"] >= 2)
            time.sleep(2 * hub.grace_s)  # the hub holds frames back from a new client
            joints.in_motor_mode[:] = True
            got: list[int] = []
            notifier = can.Notifier(node, [lambda m: got.append(m.arbitration_id)], timeout=0.1)
            try:
                for _ in range(3):
                    assert joints.send_torques(np.ones(joints.n))
                assert wait_for(lambda: len(got) >= 3 * joints.n)
            finally:
                notifier.stop()
            assert got == [j.node_id for j in cfg.joints] * 3
        finally:
            joints.close()
            node.shutdown()
