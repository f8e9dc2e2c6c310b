"""HIL loopback: `uvmsd canhub` and `uvmsd sim-server` as subprocesses, the HardwareBackend and
the daemon's loop in this process (the `uvmsd run` process end to end: test_hil_daemon.py)."""

from __future__ import annotations

import dataclasses
import signal
import time

import numpy as np
import pytest

from drivers.mavlink import MavlinkLink
from sim.hil_server import counterpart_url
from tests.support import HIL_TEST_CONFIG, wait_for
from uvmsd.backend import Command
from uvmsd.bench.hil import HilRig, daemon_run, true_summary, wait_for_state
from uvmsd.closedloop import run as lockstep
from uvmsd.config import load_config
from uvmsd.scenario import load_scenario

CFG = load_config(HIL_TEST_CONFIG)



def test_counterpart_urls():
    assert counterpart_url("udpin:0.0.0.0:14550") == "udpout:127.0.0.1:14550"
    assert counterpart_url("udpout:10.0.0.2:14551") == "udpin:10.0.0.2:14551"
    assert counterpart_url("tcp:127.0.0.1:5760") == "tcpin:127.0.0.1:5760"
    with pytest.raises(ValueError):
        counterpart_url("/dev/ttyACM0")


def test_reach_over_mavlink_and_can():
    """The daemon's own loop (real-time executive, modes, watchdogs) on the HardwareBackend
    reaches the `reach` target over MAVLink and CAN against the sim-server: no fault, the
    scenario runs to its end, TRUE error over the last second < 3 cm (16.5 mm measured on an
    idle machine: the daemon anchors the reference on its estimate of the tool pose at the
    start, from the noisy MAVLink-rate vehicle state; the in-process run: ~4 mm), TRUE RMS
    error within 2x the in-process lock-step run + 3 mm (4.3 mm against
    4.3 mm measured idle; the README's 1.5x goal is checked by `bench hil`), every torque the
    nodes decoded within their MIT range. Behaviour only: overruns and latency are the bench's."""
    scenario = load_scenario("reach")
    reference, _ = lockstep(CFG, scenario)
    with HilRig(CFG, HIL_TEST_CONFIG, sim_args=("--scenario", "reach", "--rate", "ATTITUDE=50",
                               "--trace-hz", "50"), sim=False) as rig:
        # the daemon first, as on a vehicle: it catches the arm as the nodes come up
        run = daemon_run(rig.cfg, rig.backend, "reach", plant=rig.start_sim)
        stats = rig.backend.stats()
    final = rig.final
    s = run.summary
    assert s["faults"] == 0 and s["controller_faults"] == 0, s["fault_reason"]
    assert s["stop_reason"] == "trajectory done" and s["exit_code"] == 0
    true = true_summary(final, run, scenario.duration)
    final_error, rms = true["ee_true_final_error_m"], true["ee_true_rms_error_m"]
    assert final_error < 0.03, final_error
    assert rms < 2.0 * reference["ee_rms_error_m"] + 0.003, (rms, reference["ee_rms_error_m"])
    assert stats["mavlink"]["intervals"] == {"ATTITUDE": "accepted",
                                             "LOCAL_POSITION_NED": "accepted"}
    assert stats["can"]["replies"] > 1000
    assert final["counters"]["commands"] > 1000
    assert final["counters"]["reconnects"] == 0
    # the largest |torque feed-forward| each node decoded: within the MIT range, some nonzero
    ff = final["max_abs_tau_ff"]
    assert len(ff) == 6 and max(ff) > 0
    assert all(t <= j.torque[1] for t, j in zip(ff, CFG.backend.can.joints, strict=True))
    assert len(final["max_abs_tau"]) == 6


def test_node_safe_torque_then_silence_gives_stale_stamps_and_link_loss():
    cfg = dataclasses.replace(CFG, backend=dataclasses.replace(
        CFG.backend, mavlink=dataclasses.replace(CFG.backend.mavlink, link_timeout_s=0.5)))
    with HilRig(cfg, HIL_TEST_CONFIG) as rig:
        backend = rig.backend
        assert isinstance(backend.mavlink, MavlinkLink)
        backend.activate()
        assert wait_for_state(backend, 10.0)
        tau = np.array([5.0, 0, 0, 0, 0, 0])
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            backend.write(time.monotonic(), 0.002, Command(tau))
            time.sleep(0.002)
        assert abs(backend.read(time.monotonic(), 0.002).joints.tau[0] - 5.0) < 0.05
        # commands stop: the node drops to zero torque after its timeout; a special frame
        # just asks for a reply (asked again until it shows: the node's process may be starved)
        assert wait_for(lambda: backend.joints.start(wait_s=1.0) == [] and abs(
            backend.read(time.monotonic(), 0.002).joints.tau[0]) < 0.05, 20.0)
        # the sim-server goes away: CAN and MAVLink fall silent
        rig.sim.send_signal(signal.SIGTERM)
        rig.sim.wait(timeout=10)
        t_silent = time.monotonic()
        time.sleep(0.2)
        for _ in range(3):
            backend.write(time.monotonic(), 0.002, Command(np.zeros(6)))
        assert backend.joints.timed_out() == list(range(6))
        m = backend.read(time.monotonic(), 0.002)
        assert (m.joints.stamp < t_silent + 0.01).all()
        assert m.vehicle.attitude_stamp < t_silent + 0.01
        assert wait_for(lambda: not backend.mavlink.link_ok, 3.0)
        assert backend.stats()["can"]["unanswered"] >= 6


@pytest.mark.parametrize("argv", [["sim-server", "--help"], ["canhub", "--help"],
                                  ["bench", "hil", "--help"]])
def test_help_of_the_hil_commands(argv, capsys):
    from uvmsd.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out
