"""Small helpers shared by the tests (not a test module)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from drivers.mavlink import mavutil
from sim.mavproxy import tlog_records

__all__ = ["HIL_TEST_CONFIG", "Autopilot", "tlog_records", "wait_for"]

# the loopback rig of the tests: config/odin-hil.yaml at 250 Hz (why: in the file)
HIL_TEST_CONFIG = Path(__file__).resolve().parent / "hil-ci.yaml"
M = mavutil.mavlink


def wait_for(cond: Callable[[], object], timeout: float = 5.0, poll: float = 0.005) -> bool:
    """Poll ``cond`` until it is true or ``timeout`` (s) passes; its last value as a bool."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll)
    return bool(cond())


class Autopilot:
    """A scripted autopilot: a pymavlink udpout connection to the driver's port."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 1):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega")
        self.boot = time.monotonic()

    @property
    def ms(self) -> int:
        return int((time.monotonic() - self.boot) * 1000)

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                     M.MAV_STATE_ACTIVE)

    def recv(self, kind: str, timeout: float = 3.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=kind, blocking=True, timeout=0.1)
            if m is not None:
                return m
        return None

    def close(self) -> None:
        self.conn.close()
