"""sim.remote.Remote: a bus simulator in a child process, driven over a pipe (the fault rig's
CAN hub and MAVLink proxy), exercised with the real CanHub and a real socketcand client."""

from __future__ import annotations

import os
import time

import can
import pytest

from sim.canhub import CanHub, HubFaults
from sim.remote import Remote


def test_calls_go_to_the_object_in_its_own_process() -> None:
    hub = Remote(CanHub, attrs=("port", "grace_s"), port=0)
    buses = []
    try:
        assert hub._proc.pid != os.getpid() and isinstance(hub.port, int) and hub.port > 0
        buses = [can.Bus(interface="socketcand", host="127.0.0.1", port=hub.port,
                         channel="vcan0") for _ in range(2)]
        deadline = time.monotonic() + 10.0
        while hub.stats()["clients"] < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(2 * hub.grace_s)  # new clients get nothing during the hub's grace
        hub.set_faults(HubFaults(drop=1.0, seed=1))  # the child's hub, not a copy
        buses[0].send(can.Message(arbitration_id=0x1, data=b"\x01", is_extended_id=False))
        deadline = time.monotonic() + 10.0
        while hub.stats()["fault_dropped"] < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        stats = hub.stats()
        assert stats["frames_in"] == 1 and stats["fault_dropped"] == 1
        assert buses[1].recv(timeout=0.3) is None
    finally:
        for bus in buses:
            bus.shutdown()
        hub.stop()


def test_an_error_in_the_child_is_raised_in_the_caller_and_the_child_keeps_serving() -> None:
    hub = Remote(CanHub, port=0)
    try:
        with pytest.raises(RuntimeError, match="ValueError: bus_off: expected a finite"):
            hub.bus_off(-1.0)
        with pytest.raises(RuntimeError, match="AttributeError"):
            hub.no_such_method()
        assert hub.stats()["bus_off_events"] == 0
    finally:
        hub.stop()


def test_a_result_that_does_not_pickle_comes_back_as_its_repr() -> None:
    hub = Remote(CanHub, port=0)
    try:
        assert hub.start().startswith("<sim.canhub.CanHub object")  # start() returns the hub
    finally:
        hub.stop()


def test_stop_ends_the_child_and_frees_the_port_and_is_safe_twice() -> None:
    hub = Remote(CanHub, port=0)
    port = hub.port
    hub.stop()
    assert hub._proc.returncode == 0
    hub.stop()
    again = Remote(CanHub, port=port)  # the port is free again (the rig's hub restart)
    try:
        assert again.port == port
    finally:
        again.stop()


def test_a_failing_start_is_reported() -> None:
    taken = Remote(CanHub, port=0)
    try:
        with pytest.raises(RuntimeError, match="CanHub \\(start\\)"):
            Remote(CanHub, port=taken.port)
    finally:
        taken.stop()
