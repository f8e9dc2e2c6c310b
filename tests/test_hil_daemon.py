"""The daemon end to end over the HIL loopback: `uvmsd canhub`, `uvmsd run` with the hardware
backend (MAVLink + CAN drivers) and `uvmsd sim-server`, three processes on real sockets.

The daemon starts first, as on a vehicle where it brings the arm up: the MIT nodes are limp
until they answer an enter-motor-mode frame, which the CAN driver repeats until they do."""

from __future__ import annotations

import json
import socket
import subprocess
from pathlib import Path

from tests.support import HIL_TEST_CONFIG
from uvmsd.bench.procs import free_port, read_event, spawn, spawn_daemon, stop
from uvmsd.bench.soak import write_soak_config


def test_daemon_reaches_the_reach_target_over_mavlink_and_can(tmp_path: Path) -> None:
    hub = spawn("canhub", "--port", "0", stdout=subprocess.PIPE)
    procs = [hub]
    try:
        can_port = int(read_event(hub, "ready", 30.0)["port"])
        mav_port = free_port(socket.SOCK_DGRAM)
        config = write_soak_config(HIL_TEST_CONFIG, tmp_path / "hil.yaml", mav_port, can_port,
                                   free_port(socket.SOCK_STREAM))  # an overlay with the ports
        daemon = spawn_daemon("-c", str(config), "--scenario", "reach", "--no-telemetry",
                              "--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(daemon)
        sim = spawn("sim-server", "-c", str(config), "--scenario", "reach", "--mavlink",
                    f"udpout:127.0.0.1:{mav_port}", "--can-port", str(can_port),
                    "--duration", "30", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sim)
        out, err = daemon.communicate(timeout=60)
    finally:
        for proc in reversed(procs):
            stop(proc)
    assert daemon.returncode == 0, err
    summary = json.loads(out)
    assert summary["backend"] == "hardware" and summary["faults"] == 0
    assert summary["stop_reason"] == "trajectory done"
    # in-process lock-step: 4.3 mm RMS (true pose), 11.5 mm max; the daemon measures its
    # tool error at the estimated pose (MAVLink-rate noisy vehicle state), ~7 mm RMS here
    assert summary["ee_rms_error_m"] < 0.015
    assert summary["ee_max_error_m"] < 0.05
