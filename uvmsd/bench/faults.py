"""`uvmsd bench faults`: fault injection against the HIL loopback, each fault's expected
behaviour checked against what the daemon did (the faults table of docs/faults.md).

A *run* is one session of the real daemon (``uvmsd run -c <temp HIL config> --mission demo
--record DIR --json``: hardware backend, telemetry on zenoh loopback with shore commands on)
against ``uvmsd sim-server`` (subprocesses). Between them, each in a child process driven
from this one (:class:`sim.remote.Remote`) so that faults can be switched while the daemon
runs and the buses never stall with this process (a test runner's garbage collection): the CAN
hub (:class:`sim.canhub.CanHub`, frame loss, delay, reordering, a silent node, bus-off, restart)
and a MAVLink proxy (:class:`sim.mavproxy.MavProxy`, loss, freeze, duplicates, reordering, NaN
fields, a real ArduSub log in place of the vehicle). Shore commands (the fault reset, the
command flood) go over a zenoh session of this process.

A run is a list of :class:`Phase`: each clears the previous fault (CAN and MAVLink), waits
``SETTLE_S``, applies its own and lasts ``seconds`` more; its window starts at the clear, so
what the clearing causes counts to the phase after. Afterwards the MCAP record is read back
and sliced by log time into the phases (:class:`Observed`: modes, flags, tool error, largest
|tau| / tau_max, events, shore commands) and each phase is checked against its expectation.
Every run is also checked for the invariants of the issue: the daemon exits 0 with no
exception escaping its loop (its summary's ``error`` and its stderr), no torque beyond
``tau_max`` in any record nor at the simulated nodes (the largest |tau_ff| they decoded,
within one MIT quantum), and the record reads back whole (``/state`` sequence gap-free).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ProcessError, UvmsError
from .hil import HIL_CONFIG
from .procs import daemon_summary, free_port, read_event, spawn, spawn_daemon, stop
from .soak import check_record, write_soak_config

NAME = "faults"
HELP = ("fault injection against the HIL loopback: expected vs observed behaviour "
        "(docs/faults.md table)")

SETTLE_S = 0.5  # s between clearing a fault and the next phase's window
TRACK_TIMEOUT_S = 60.0  # s for the daemon to start tracking its mission
SILENT_JOINT = 3  # the joint whose node goes silent (the wrist: any one proves the point)
TLOG = "distance-sensor-crash.tlog"
TLOG_WINDOW = (17250, 19544)  # records: the log's 15 s with the most BAD_DATA (146)
FLOOD_HZ = 400.0

_MODES = ("STARTUP", "WAIT_INPUTS", "HOLD", "TRACK", "FAULT", "STOPPING")
_DEGRADED, _STALE, _SAFE = 1, 2, 32  # uvmsd.daemon.modes.Flag bits


def tlog_path() -> Path:
    """The BAD_DATA-heavy real ArduSub log (:func:`sim.mavproxy.ardusub_tlogs`)."""
    from sim.mavproxy import ardusub_tlogs

    return ardusub_tlogs() / TLOG


# ------------------------------------------------------------------------------- the rig

class FaultRig:
    """The daemon and the sim-server (subprocesses), the CAN hub and the MAVLink proxy (child
    processes) and a zenoh session (this process), on free loopback ports; see the module
    doc."""

    def __init__(self, tmp: Path, config_path: str | os.PathLike[str] = HIL_CONFIG,
                 joint_timeout_ticks: int | None = None):
        from sim.canhub import CanHub
        from sim.mavproxy import MavProxy
        from sim.remote import Remote

        from ..config import load_config
        from ..model import build_model
        from ..telemetry.session import keys

        self.tmp = tmp
        self.record = tmp / "records"
        self.hub = Remote(CanHub, port=0)
        self.can_port = self.hub.port
        self.mav_port = free_port(socket.SOCK_DGRAM)
        self.zenoh_port = free_port(socket.SOCK_STREAM)
        self.proxy = Remote(MavProxy, daemon_port=self.mav_port)
        self.config = write_soak_config(config_path, tmp / "faults.yaml", self.mav_port,
                                        self.can_port, self.zenoh_port, commands=True,
                                        joint_timeout_ticks=joint_timeout_ticks)
        self.cfg = load_config(self.config)
        self.keys = keys(self.cfg.name)
        model = build_model(self.cfg.plant)
        self.tau_max = np.asarray(model.tau_max, float)
        self.q_limits = (np.asarray(model.q_min, float), np.asarray(model.q_max, float))
        self.hold_omega = math.sqrt(self.cfg.loop.joint_hold.stiffness)  # 1/s
        joints = self.cfg.backend.can.joints
        self.mit_quantum = np.array([(j.torque[1] - j.torque[0]) / 4095.0 for j in joints])
        self.node_ids = [j.node_id for j in joints]
        self.daemon: subprocess.Popen | None = None
        self.sim: subprocess.Popen | None = None
        self.sim_finals: list[dict] = []
        self.session: Any = None
        self.err_path = tmp / "daemon.err"
        self.out_path = tmp / "daemon.out"
        self._cmd_id = 0

    # --- processes

    def start(self) -> None:
        """Start the daemon, then, once it is ready, (as on a vehicle) the simulated ODIN;
        wait for TRACK."""
        from ..telemetry.session import open_session

        with open(self.out_path, "w") as out, open(self.err_path, "w") as err:
            self.daemon = spawn_daemon("-c", str(self.config), "--mission", "demo",
                                       "--duration", "3600", "--record", str(self.record),
                                       "--json", stdout=out, stderr=err)
        self.start_sim()
        self.session = open_session(self.cfg.telemetry.zenoh, mode="peer", listen=[],
                                    connect=[f"tcp/127.0.0.1:{self.zenoh_port}"])
        if not self.wait_mode("TRACK", TRACK_TIMEOUT_S):
            raise ProcessError(f"faults: the daemon did not start tracking within "
                               f"{TRACK_TIMEOUT_S:g} s: {self.stderr_tail()}")

    def start_sim(self) -> None:
        """Start ``uvmsd sim-server`` on the proxy and the hub; wait for its ``ready`` line."""
        self.sim = spawn("sim-server", "-c", str(self.config), "--scenario", "reach",
                         "--mavlink", f"udpout:127.0.0.1:{self.proxy.port}",
                         "--can-port", str(self.can_port))
        read_event(self.sim, "ready", 60.0)

    def kill_sim(self) -> None:
        """SIGKILL the sim-server (no goodbye on either bus)."""
        if self.sim is not None:
            self.sim.kill()
            self.sim.wait()
            self.sim.stdout.close()
            self.sim = None

    def clear(self) -> None:
        """No CAN or MAVLink fault any more (a freeze runs out by itself)."""
        from sim.canhub import HubFaults
        from sim.mavproxy import MavFaults

        self.hub.set_faults(HubFaults())
        self.proxy.set_faults(MavFaults())

    def restart_hub(self, down_s: float) -> None:
        """Stop the CAN hub (every client's TCP connection drops), start a new one on the
        same port ``down_s`` s later."""
        from sim.canhub import CanHub
        from sim.remote import Remote

        self.hub.stop()
        time.sleep(down_s)
        self.hub = Remote(CanHub, port=self.can_port)

    def close(self) -> dict:
        """SIGTERM the daemon (STOPPING, exit 0) and stop everything; the daemon's summary."""
        stop(self.daemon, timeout=15.0)
        if self.sim is not None:
            self.sim_finals.append(stop(self.sim, "final"))
            self.sim = None
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None
        self.proxy.stop()
        self.hub.stop()
        return daemon_summary(self.out_path.read_text()) if self.out_path.exists() else {}

    def stderr_tail(self) -> str:
        return self.err_path.read_text()[-2000:] if self.err_path.exists() else ""

    # --- shore side

    def put(self, what: str, payload: Any) -> None:
        """Publish a shore command on ``uvms/<name>/cmd/<what>`` (``what``: target or mode;
        bytes go as they are)."""
        data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        self.session.put(self.keys[f"cmd/{what}"], data)

    def mode(self) -> str:
        """The daemon's mode from its status queryable ('' when it does not answer)."""
        with contextlib.suppress(Exception):
            for reply in self.session.get(self.keys["status"], timeout=1.0):
                if reply.ok is not None:
                    status = json.loads(reply.ok.payload.to_bytes())
                    return str((status.get("daemon") or {}).get("mode", ""))
        return ""

    def wait_mode(self, mode: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.mode() == mode:
                return True
            if self.daemon is not None and self.daemon.poll() is not None:
                return False
            time.sleep(0.2)
        return False

    def reset(self, timeout: float = 10.0) -> bool:
        """The operator's fault reset: ``hold`` commands (within the command rate limit) until
        the daemon reports HOLD."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._cmd_id += 1
            self.put("mode", {"mode": "hold", "id": self._cmd_id})
            if self.wait_mode("HOLD", 1.5):
                return True
        return False

    def flood(self, seconds: float, rate_hz: float = FLOOD_HZ) -> int:
        """A misbehaving shore peer: ``rate_hz`` commands a second for ``seconds``, a third
        each garbage bytes, deeply nested or out-of-range JSON, and valid ``hold`` commands."""
        bad = [b"\xff\xfe not json", b"[" * 4096, b'{"p": [1e999, 0, 0], "R": 7}',
               b'{"mode": "fly"}', b"{}"]
        period, n = 1.0 / rate_hz, 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            k = n % 3
            if k == 0:
                self.put("target", bad[(n // 3) % len(bad)])
            elif k == 1:
                self.put("mode", bad[(n // 3) % len(bad)])
            else:
                self.put("mode", {"mode": "hold", "id": n})
            n += 1
            time.sleep(period)
        return n


# ------------------------------------------------------------------------------- records

@dataclass
class Observed:
    """What the record shows for one phase window (log times ``t0_ns``..``t1_ns``)."""

    name: str
    t0_ns: int
    t1_ns: int
    ticks: int = 0
    modes: list[str] = field(default_factory=list)  # in order, consecutive repeats folded
    mode_t: list[float] = field(default_factory=list)  # the loop time (s) each of modes began
    degraded: int = 0
    stale: int = 0
    safe: int = 0
    controlled: int = 0  # HOLD/TRACK ticks with the controller's torque
    ee_rms_mm: float = math.nan
    tau_ratio: float = 0.0  # largest |tau_m| / tau_max
    compute_p99_us: float = math.nan
    tail_degraded: bool = False  # DEGRADED in the last 0.25 s of the window
    faults: list[str] = field(default_factory=list)
    events: Counter = field(default_factory=Counter)
    accepted: int = 0  # shore commands
    rejected: int = 0
    hub: dict[str, int] = field(default_factory=dict)  # counter increments in the window
    proxy: dict[str, int] = field(default_factory=dict)
    q_dev_rad: float = math.nan  # HOLD after a reset: largest |q - q where the reset found it|
    # beyond the hold's stopping distance (see observe)
    q_moved_rad: float = math.nan  # the same without the stopping distance
    timeline: list[tuple[int, dict]] = field(default_factory=list)  # (log ns, event)

    @property
    def final_mode(self) -> str:
        return self.modes[-1] if self.modes else ""


def _deltas(before: dict, after: dict) -> dict[str, int]:
    return {k: int(after[k]) - int(before.get(k, 0)) for k in after
            if isinstance(after[k], int) and not isinstance(after[k], bool)}


def observe(record_dir: Path, windows: list[tuple[str, int, int]], tau_max: np.ndarray,
            q_limits: tuple[np.ndarray, np.ndarray], hold_omega: float
            ) -> tuple[list[Observed], float]:
    """Slice the run's MCAP files into the phase windows; also the run's largest |tau|/tau_max.

    A joint hold after a reset is measured from where the reset found the arm, brought into
    ``q_limits`` (rad; the simulated joints have no stops, and a reset moves a joint found
    beyond its limit back inside), less the stopping distance of the hold (critically damped
    at ``hold_omega``, 1/s: a joint found moving at ``qdot`` stops ``|qdot| / (e omega)``
    further on, whatever the hold does within its gains)."""
    from ..telemetry.recorder import read_messages

    obs = [Observed(name, t0, t1) for name, t0, t1 in windows]
    rows: list[list[tuple]] = [[] for _ in obs]
    run_ratio = 0.0
    starts = np.array([o.t0_ns for o in obs], dtype=np.int64)

    def slot(ns: int) -> int | None:
        i = int(np.searchsorted(starts, ns, side="right")) - 1
        return i if i >= 0 and ns <= obs[i].t1_ns else None

    for path in sorted(record_dir.glob("*.mcap")):
        for m in read_messages(path):
            if m.topic not in ("/state", "/events", "/commands"):
                continue
            d = json.loads(m.data)
            if m.topic == "/state":
                tau = np.abs(np.asarray([x if x is not None else math.inf
                                         for x in d["tau_m"]], float))
                ratio = float(np.max(tau / tau_max))
                run_ratio = max(run_ratio, ratio)
            i = slot(m.log_time)
            if i is None:
                continue
            o = obs[i]
            if m.topic == "/state":
                rows[i].append((m.log_time, d["mode"], d["flags"], d["ee_error"], ratio,
                                d["compute_us"], d["q"], d["qdot"], d["t"]))
            elif m.topic == "/events":
                o.events[d.get("kind", "")] += 1
                o.timeline.append((m.log_time, d))
                if d.get("kind") == "fault":
                    o.faults.append(str(d.get("reason", "")))
            elif d.get("accepted"):
                o.accepted += 1
            else:
                o.rejected += 1
    for o, r in zip(obs, rows, strict=True):
        if not r:
            continue
        o.ticks = len(r)
        for _, mode, *_, t in r:
            name = _MODES[mode] if 0 <= mode < len(_MODES) else str(mode)
            if not o.modes or o.modes[-1] != name:
                o.modes.append(name)
                o.mode_t.append(t)
        flags = np.array([x[2] for x in r], dtype=np.int64)
        modes = np.array([x[1] for x in r])
        o.degraded = int(np.count_nonzero(flags & _DEGRADED))
        o.stale = int(np.count_nonzero(flags & _STALE))
        o.safe = int(np.count_nonzero(flags & _SAFE))
        ctrl = ((modes == 2) | (modes == 3)) & ~(flags & _SAFE).astype(bool)
        o.controlled = int(np.count_nonzero(ctrl))
        ee = np.array([x[3] if x[3] is not None else math.nan for x in r], float)[ctrl]
        ee = ee[np.isfinite(ee)]
        if ee.size:
            o.ee_rms_mm = 1e3 * float(np.sqrt(np.mean(ee * ee)))
        o.tau_ratio = max(x[4] for x in r)
        comp = np.array([x[5] if x[5] is not None else math.nan for x in r], float)
        comp = comp[np.isfinite(comp)]
        if comp.size:
            o.compute_p99_us = float(np.percentile(comp, 99))
        hold = np.flatnonzero(ctrl & (modes == 2))
        after = hold[hold > int(np.max(np.flatnonzero(modes == 4)))] if np.any(modes == 4) \
            else hold[:0]
        if after.size:  # HOLD after a fault reset: how far the joints moved from there
            q = np.array([[v if v is not None else math.nan for v in r[k][6]] for k in after])
            qdot0 = np.array([v if v is not None else math.nan for v in r[after[0]][7]])
            stop = np.abs(qdot0) / (math.e * hold_omega)
            inside = np.clip(q[0], *q_limits)  # the segment from q[0] into the limits, widened
            lo, hi = np.minimum(q[0], inside), np.maximum(q[0], inside)
            o.q_moved_rad = _outside(q, lo, hi)
            o.q_dev_rad = _outside(q, lo - stop, hi + stop)
        tail = np.array([x[0] for x in r]) > o.t1_ns - 250_000_000
        o.tail_degraded = bool(np.any(flags[tail] & _DEGRADED))
    return obs, run_ratio


def _outside(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """How far the rows of ``q`` go outside ``[lo, hi]`` at most (rad)."""
    return float(np.nanmax(np.maximum(np.maximum(lo - q, q - hi), 0.0)))


# ------------------------------------------------------------------------------- phases

Check = Callable[[Observed, Observed, dict], list[str]]
"""``check(observed, baseline, run_counters)`` -> the ways it differs from the expectation."""


@dataclass
class Phase:
    """One fault: ``name`` and ``expected`` (the table's first two columns), how long its
    window lasts (s), ``start(rig)`` applies it (may block, e.g. a reset), ``check`` judges."""

    name: str
    expected: str
    seconds: float
    start: Callable[[FaultRig], Any]
    check: Check


def rides_through(o: Observed, base: Observed, counters: dict) -> list[str]:
    """No fault, the controller in charge throughout, tool error near the baseline."""
    out = []
    if o.faults or "FAULT" in o.modes:
        out.append(f"faulted: {o.faults}")
    if o.safe or o.stale:
        out.append(f"{o.safe} safe-action / {o.stale} stale-joint ticks")
    limit = 2.0 * base.ee_rms_mm + 5.0
    if not o.ee_rms_mm <= limit:
        out.append(f"tool RMS {o.ee_rms_mm:.1f} mm > {limit:.1f} mm (2 x baseline + 5)")
    return out


def faults_safely(reason: str) -> Check:
    """FAULT for ``reason``, the safe action sent from then on."""
    def check(o: Observed, base: Observed, counters: dict) -> list[str]:
        out = []
        if not any(reason in f for f in o.faults):
            out.append(f"no fault {reason!r} (faults: {o.faults})")
        if o.final_mode != "FAULT":
            out.append(f"ends in {o.final_mode}, not FAULT")
        if not o.safe:
            out.append("no safe-action ticks")
        return out
    return check


def recovers(o: Observed, base: Observed, counters: dict) -> list[str]:
    """Back under control in HOLD after the operator's reset (the joint hold where the reset
    found the arm: within 0.05 rad of it, peak torque < 0.8 tau_max); no new fault."""
    out = []
    if not o.q_dev_rad <= 0.05:
        out.append(f"joints moved {o.q_dev_rad:.3f} rad from where the reset found them")
    if not o.tau_ratio < 0.8:
        out.append(f"peak torque {o.tau_ratio:.2f} tau_max >= 0.8")
    if o.final_mode != "HOLD":
        out.append(f"ends in {o.final_mode}, not HOLD")
    if o.faults:
        out.append(f"faulted again: {o.faults}")
    if o.controlled < 100:
        out.append(f"only {o.controlled} controlled ticks")
    return out


def homes(o: Observed, base: Observed, counters: dict) -> list[str]:
    """The ``home`` command: a joint move (TRACK) that reaches home (``posture_reached``, back
    to HOLD) within its planned duration (the ``joint_move`` event's ``duration_s``) + 10 %,
    timed on the loop's own clock (the records' ``t``: the events' log times carry the
    supervisor's and the publisher's delays, which a loaded machine stretches); no fault."""
    out = []
    start = [d for _, d in o.timeline if d.get("kind") == "joint_move"]
    done = [d for _, d in o.timeline if d.get("kind") == "posture_reached"]
    if o.faults:
        out.append(f"faulted: {o.faults}")
    track = [k for k, m in enumerate(o.modes[:-1]) if m == "TRACK" and o.modes[k + 1] == "HOLD"]
    if not start or not done or not track:
        return out + [f"no joint move to home reached (events {dict(o.events)}, modes "
                      f"{o.modes})"]
    took = o.mode_t[track[-1] + 1] - o.mode_t[track[-1]]
    planned = float(start[-1].get("duration_s", math.nan))
    if not took <= 1.1 * planned + 0.05:
        out.append(f"home reached in {took:.2f} s > planned {planned:.2f} s + 10 %")
    return out


def no_saturation(o: Observed, base: Observed, counters: dict) -> list[str]:
    """Peak torque < 0.8 tau_max."""
    return [] if o.tau_ratio < 0.8 else [f"peak torque {o.tau_ratio:.2f} tau_max >= 0.8"]


def degrades(required: bool, recovers: bool = True) -> Check:
    """No fault; DEGRADED (u_slow off, vehicle static) while the vehicle state is old (required
    or allowed), and (``recovers``) not any more at the end of the window."""
    def check(o: Observed, base: Observed, counters: dict) -> list[str]:
        out = []
        if o.faults or "FAULT" in o.modes:
            out.append(f"faulted: {o.faults}")
        if required and not o.degraded:
            out.append("never DEGRADED")
        if recovers and o.tail_degraded:
            out.append("still DEGRADED at the end of the window")
        if o.safe:
            out.append(f"{o.safe} safe-action ticks")
        return out
    return check


def all_of(*checks: Check) -> Check:
    return lambda o, b, c: [p for ch in checks for p in ch(o, b, c)]


def counted(where: str, key: str, at_least: int = 1) -> Check:
    """The daemon's driver counter ``where.key`` (run total) is at least ``at_least``."""
    def check(o: Observed, base: Observed, counters: dict) -> list[str]:
        got = int((counters.get(where) or {}).get(key) or 0)
        return [] if got >= at_least else [f"{where}.{key} = {got} < {at_least}"]
    return check


def injected(side: str, key: str) -> Check:
    """The fault was really applied: the hub's / proxy's ``key`` counter moved in the window."""
    def check(o: Observed, base: Observed, counters: dict) -> list[str]:
        got = getattr(o, side).get(key, 0)
        return [] if got > 0 else [f"{side}.{key} did not move: the fault was not applied"]
    return check


def commands_gated(max_rate_hz: float) -> Check:
    """Validated and rate-limited: at most ``max_rate_hz`` accepted, the rest rejected."""
    def check(o: Observed, base: Observed, counters: dict) -> list[str]:
        out = []
        limit = max_rate_hz * (o.t1_ns - o.t0_ns) / 1e9 + 2
        if o.accepted > limit:
            out.append(f"{o.accepted} commands accepted > {limit:.0f}")
        if o.rejected < 100:
            out.append(f"only {o.rejected} commands rejected")
        return out
    return check


def reanchored(o: Observed, base: Observed, counters: dict) -> list[str]:
    """The daemon saw the vehicle's estimate jump and held the tool where it was."""
    return [] if o.events.get("vehicle_reset") else ["no vehicle_reset event"]


def _can(f: Any) -> Callable[[FaultRig], None]:
    return lambda rig: rig.hub.set_faults(f)


def _mav(f: Any) -> Callable[[FaultRig], None]:
    return lambda rig: rig.proxy.set_faults(f)


def _then_reset(action: Callable[[FaultRig], Any]) -> Callable[[FaultRig], None]:
    def start(rig: FaultRig) -> None:
        action(rig)
        rig.reset()
    return start


_RESET = ("fault reset to HOLD, the joint hold where the arm is (within 0.05 rad past its "
          "stopping distance, peak torque < 0.8 tau_max), no new fault")
_HOME = "a joint move to home, reached within its planned duration + 10 %, no fault"


def _home(rig: FaultRig) -> None:
    rig.put("mode", {"mode": "home", "id": "home"})


def can_phases(cfg: Any) -> list[Phase]:
    from sim.canhub import HubFaults

    def silent(rig: FaultRig) -> None:
        rig.hub.set_faults(HubFaults(silent_nodes=frozenset({rig.node_ids[SILENT_JOINT]})))

    ride = "rides through: no fault, tool error near the baseline"
    return [
        Phase("none (baseline)", "tracks the demo mission", 4.0, _can(HubFaults()), rides_through),
        Phase("CAN frame loss 1 %", ride, 4.0, _can(HubFaults(drop=0.01, seed=1)),
              all_of(rides_through, injected("hub", "fault_dropped"))),
        Phase("CAN frame loss 10 %", ride, 4.0, _can(HubFaults(drop=0.10, seed=2)),
              all_of(rides_through, injected("hub", "fault_dropped"))),
        Phase("CAN frame loss 50 %", ride + " (the state is a few ticks old)", 4.0,
              _can(HubFaults(drop=0.50, seed=3)),
              all_of(rides_through, injected("hub", "fault_dropped"))),
        Phase("CAN frames delayed 2 ms + 0..2 ms jitter", ride, 4.0,
              _can(HubFaults(delay_s=0.002, jitter_s=0.002, seed=4)),
              all_of(rides_through, injected("hub", "fault_delayed"))),
        Phase("CAN frames reordered (20 %)", ride, 4.0, _can(HubFaults(reorder=0.2, seed=5)),
              all_of(rides_through, injected("hub", "fault_reordered"))),
        Phase("one joint node silent (1.5 s)",
              "FAULT 'joint state stale' within the joint watchdog; safe action (damping on "
              "the joints still answering, zero on the silent one)", 1.5, silent,
              all_of(faults_safely("joint state stale"), injected("hub", "fault_silenced"))),
        Phase("... node back, operator sends hold",
              "the node re-acknowledges motor mode; " + _RESET, 3.0,
              _then_reset(_can(HubFaults())),
              all_of(recovers, counted("can", "motor_mode_lost"))),
        Phase("bus-off (1 s)", "bus-off counted; joints stale -> FAULT; safe action", 1.5,
              lambda rig: rig.hub.bus_off(1.0),
              all_of(faults_safely("joint state stale"), counted("can", "bus_off"))),
        Phase("... bus back, operator sends hold", _RESET, 4.0,
              _then_reset(lambda rig: None), recovers),
        Phase("... operator sends home", _HOME, 8.0, _home, homes),
    ]


def mavlink_phases(cfg: Any) -> list[Phase]:
    from sim.mavproxy import MavFaults

    ride = "rides through: no fault, tool error near the baseline"
    return [
        Phase("none (baseline)", "tracks the demo mission", 3.0, _mav(MavFaults()),
              rides_through),
        Phase("MAVLink datagram loss 30 %", ride, 4.0, _mav(MavFaults(drop=0.3, seed=1)),
              all_of(rides_through, injected("proxy", "dropped"))),
        Phase("MAVLink freeze 1 s", "no fault; DEGRADED at most for the part of the gap beyond "
              "loop.watchdog.vehicle_timeout_s (1 s); normal right after", 2.5,
              lambda rig: rig.proxy.freeze(1.0),
              all_of(degrades(False), injected("proxy", "frozen_dropped"))),
        Phase("MAVLink link lost 3 s", "DEGRADED after 1 s (u_slow off, vehicle held static), "
              "the arm keeps control; no fault; normal when the link is back", 4.5,
              lambda rig: rig.proxy.freeze(3.0),
              all_of(degrades(True), injected("proxy", "frozen_dropped"))),
        Phase("MAVLink messages duplicated (30 %)", ride, 4.0,
              _mav(MavFaults(duplicate=0.3, seed=2)),
              all_of(rides_through, injected("proxy", "duplicated"))),
        Phase("MAVLink messages out of order (30 %)",
              ride + "; stale ones dropped and counted", 4.0,
              _mav(MavFaults(reorder=0.3, seed=3)),
              all_of(rides_through, injected("proxy", "reordered"),
                     counted("mavlink", "out_of_order"))),
        Phase("MAVLink NaN fields (20 % of state messages)",
              ride + "; NaN values dropped and counted", 4.0, _mav(MavFaults(nan=0.2, seed=4)),
              all_of(rides_through, injected("proxy", "nan_messages"),
                     counted("mavlink", "rejected_nonfinite"))),
        Phase(f"zenoh peer flooding commands ({FLOOD_HZ:g}/s for 3 s: garbage, nested, "
              "out of range, valid)",
              "validated and rate-limited (2/s), the rest rejected with a reason; the loop "
              "keeps control, no fault, no saturation (peak torque < 0.8 tau_max)", 3.5,
              lambda rig: rig.flood(3.0),
              all_of(commands_gated(cfg.telemetry.commands.max_rate_hz), degrades(False),
                     no_saturation)),
    ]


def tlog_phases(cfg: Any, window: tuple[int, int | None] = TLOG_WINDOW) -> list[Phase]:
    from sim.mavproxy import MavFaults, tlog_records

    path = tlog_path()
    records = tlog_records(path)[window[0]:window[1]]
    seconds = records[-1][0] - records[0][0] + 1.0

    def replay(rig: FaultRig) -> None:
        rig.proxy.set_faults(MavFaults(block=True))
        rig.proxy.inject_tlog(path, *window)

    stop = window[1] if window[1] is not None else window[0] + len(records)
    return [
        Phase("none (baseline)", "tracks the demo mission", 3.0, _mav(MavFaults()),
              rides_through),
        Phase(f"real ArduSub log {TLOG} in place of the vehicle stream (records "
              f"{window[0]}..{stop}, {seconds - 1:.0f} s at the recorded timing)",
              "BAD_DATA dropped and counted; attitude from the log (its clock runs ahead of the "
              "sim's: a vehicle reset, HOLD where the tool is); the log has no position "
              "(ArduSub sends no LOCAL_POSITION_NED without a position source): DEGRADED, the "
              "position held, the arm following the logged attitude; no fault", seconds, replay,
              all_of(degrades(True, recovers=False), reanchored,
                     counted("mavlink", "bad_data", 100), injected("proxy", "injected"))),
        Phase("... the sim's stream back", "the clock steps back: a vehicle reset, HOLD "
              "re-anchored; not DEGRADED any more; no fault", 3.0, _mav(MavFaults()),
              all_of(degrades(False), reanchored)),
    ]


def restart_phases(cfg: Any) -> list[Phase]:
    return [
        Phase("none (baseline)", "tracks the demo mission", 3.0, lambda rig: None,
              rides_through),
        Phase("sim-server killed (SIGKILL)",
              "FAULT 'joint state stale'; DEGRADED (no vehicle state); safe action", 2.0,
              lambda rig: rig.kill_sim(), faults_safely("joint state stale")),
        Phase("... sim-server restarted, operator sends hold",
              "nodes re-acknowledge motor mode, the autopilot's reboot is a vehicle reset; "
              + _RESET, 5.0,
              _then_reset(lambda rig: rig.start_sim()),
              all_of(recovers, counted("can", "motor_mode_lost"),
                     counted("mavlink", "reboots"))),
        Phase("canhub restarted (down 1 s)",
              "the CAN driver reconnects; joints stale meanwhile -> FAULT; safe action", 2.0,
              lambda rig: rig.restart_hub(1.0),
              all_of(faults_safely("joint state stale"), counted("can", "reconnects"))),
        Phase("... operator sends hold", _RESET, 4.0,
              _then_reset(lambda rig: None), recovers),
        Phase("... operator sends home", _HOME, 8.0, _home, homes),
    ]


RUNS: dict[str, Callable[..., list[Phase]]] = {
    "can": can_phases, "mavlink": mavlink_phases, "tlog": tlog_phases,
    "restart": restart_phases,
}


# ------------------------------------------------------------------------------- a run

def _stats(rig: FaultRig) -> tuple[dict, dict]:
    return rig.hub.stats(), rig.proxy.stats()


def run(which: str, config_path: str | os.PathLike[str] = HIL_CONFIG,
        joint_timeout_ticks: int | None = None, log: Callable[[str], None] | None = None,
        workdir: Path | None = None, **options: Any) -> dict[str, Any]:
    """One run of ``RUNS[which]`` (``options`` go to its phase list, e.g. the tlog
    ``window``): its phases (Observed + problems) and the invariants. The config, record and
    daemon output go to ``workdir`` when given (kept, e.g. for a failing test), else to a
    temporary directory."""
    windows: list[tuple[str, int, int]] = []
    deltas: list[tuple[dict, dict]] = []
    with contextlib.ExitStack() as stack:
        tmp = workdir if workdir is not None else Path(stack.enter_context(
            tempfile.TemporaryDirectory(prefix=f"uvmsd-faults-{which}-")))
        rig = FaultRig(tmp, config_path, joint_timeout_ticks)
        summary: dict = {}
        try:
            phases = RUNS[which](rig.cfg, **options)
            rig.start()
            for ph in phases:
                if log is not None:
                    log(f"faults {which}: {ph.name}")
                hub0, prx0 = _stats(rig)
                t0 = time.time_ns()
                rig.clear()
                time.sleep(SETTLE_S)
                ph.start(rig)
                rest = SETTLE_S + ph.seconds - (time.time_ns() - t0) / 1e9
                if rest > 0:
                    time.sleep(rest)
                windows.append((ph.name, t0, time.time_ns()))
                hub1, prx1 = _stats(rig)
                deltas.append((_deltas(hub0, hub1), _deltas(prx0, prx1)))
        finally:
            summary = rig.close()
            stderr = rig.err_path.read_text() if rig.err_path.exists() else ""
        record = check_record(rig.record)
        obs, run_ratio = observe(rig.record, windows, rig.tau_max, rig.q_limits, rig.hold_omega)
    counters = summary.get("backend_stats") or {}
    rows = []
    for ph, o, (dh, dp) in zip(phases, obs, deltas, strict=True):
        o.hub, o.proxy = dh, dp
        rows.append({"phase": ph, "observed": o,
                     "problems": ph.check(o, obs[0], counters)})
    node_tau = [f.get("max_abs_tau_ff") for f in rig.sim_finals if f.get("max_abs_tau_ff")]
    node_ratio = max((float(np.max(np.asarray(t, float) / (rig.tau_max + rig.mit_quantum)))
                      for t in node_tau), default=math.nan)
    invariants = {
        "exit_code": summary.get("exit_code"),
        "loop_error": summary.get("error", "no summary"),
        "traceback_in_stderr": "Traceback" in stderr,
        "record_tau_ratio": run_ratio,
        "node_tau_ratio": node_ratio,
        **record,
    }
    problems = []
    if summary.get("exit_code") != 0 or summary.get("error"):
        problems.append(f"daemon exit {summary.get('exit_code')}, loop error "
                        f"{summary.get('error')!r}: {stderr[-1500:]}")
    if "Traceback" in stderr:
        problems.append("a traceback in the daemon's stderr: "
                        + stderr[stderr.index("Traceback"):][:3000])
    if not run_ratio <= 1.0 + 1e-9:
        problems.append(f"a recorded torque at {run_ratio:.3f} x tau_max")
    if not node_ratio <= 1.0 + 1e-9:
        problems.append(f"the nodes decoded a torque at {node_ratio:.3f} x tau_max")
    if not record["mcap_gap_free"]:
        problems.append(f"the record does not read back gap-free: {record}")
    return {"run": which, "rows": rows, "invariants": invariants, "problems": problems,
            "summary": summary}


# ------------------------------------------------------------------------------- report

def observed_text(o: Observed) -> str:
    """The table's third column for one phase."""
    modes = " -> ".join(o.modes) or "no records"
    parts = [modes]
    parts.append(f"fault '{o.faults[0]}'" if o.faults else "no fault")
    if math.isfinite(o.ee_rms_mm):
        parts.append(f"tool RMS {o.ee_rms_mm:.1f} mm")
    if o.degraded:
        parts.append(f"{o.degraded} DEGRADED ticks")
    if o.safe:
        parts.append(f"{o.safe} safe-action ticks")
    if o.accepted or o.rejected:
        parts.append(f"{o.accepted} commands accepted, {o.rejected} rejected; compute p99 "
                     f"{o.compute_p99_us:.0f} us")
    if o.events.get("vehicle_reset"):
        parts.append(f"{o.events['vehicle_reset']} vehicle reset(s)")
    if math.isfinite(o.q_dev_rad):
        parts.append(f"joints held within {o.q_moved_rad:.3f} rad of where the reset found "
                     f"them ({o.q_dev_rad:.3f} past the stopping distance)")
    moves = [d for _, d in o.timeline if d.get("kind") == "joint_move"]
    done = [ns for ns, d in o.timeline if d.get("kind") == "posture_reached"]
    if moves and done:
        start = next(ns for ns, d in o.timeline if d is moves[-1])
        parts.append(f"home reached in {(done[-1] - start) / 1e9:.2f} s (planned "
                     f"{moves[-1].get('duration_s', math.nan):.2f} s)")
    injected = {k: v for k, v in {**o.hub, **o.proxy}.items()
                if v and (k.startswith(("fault_", "bus_off_")) or k in (
                    "dropped", "duplicated", "reordered", "nan_messages", "frozen_dropped",
                    "injected", "blocked"))}
    if injected:
        parts.append("injected " + ", ".join(f"{k} {v}" for k, v in injected.items()))
    parts.append(f"peak torque {o.tau_ratio:.2f} tau_max")
    return "; ".join(parts)


def table(results: list[dict[str, Any]]) -> str:
    """The faults table (markdown, docs/faults.md) of ``results``."""
    lines = ["| fault tried | expected | observed | as expected |", "|---|---|---|---|"]
    for r in results:
        for row in r["rows"]:
            ok = "yes" if not row["problems"] else "NO: " + "; ".join(row["problems"])
            lines.append(f"| {row['phase'].name} | {row['phase'].expected} | "
                         f"{observed_text(row['observed'])} | {ok} |")
        inv = r["invariants"]
        ok = "yes" if not r["problems"] else "NO: " + "; ".join(r["problems"])
        lines.append(
            f"| (whole `{r['run']}` run) | exit 0, no exception from the loop, no torque "
            f"beyond limits, record whole | exit {inv['exit_code']}, loop error "
            f"{inv['loop_error']!r}, peak torque {inv['record_tau_ratio']:.2f} tau_max "
            f"recorded / {inv['node_tau_ratio']:.2f} at the nodes, {inv['mcap_state_messages']}"
            f" /state records gap-free: {inv['mcap_gap_free']} | {ok} |")
    return "\n".join(lines)


def counters_text(results: list[dict[str, Any]]) -> str:
    """The daemon's driver counters of each run (the run totals the checks use)."""
    keys = {"can": ("unanswered", "motor_mode_lost", "bus_off", "error_frames", "reconnects",
                    "bus_failures", "send_errors"),
            "mavlink": ("bad_data", "decode_errors", "rejected_nonfinite", "rejected_jump",
                        "jump_resets", "out_of_order", "reboots", "link_losses")}
    lines = []
    for r in results:
        stats = r["summary"].get("backend_stats") or {}
        parts = [f"{side}.{k} {(stats.get(side) or {}).get(k)}" for side, ks in keys.items()
                 for k in ks if (stats.get(side) or {}).get(k)]
        lines.append(f"- `{r['run']}` run: " + (", ".join(parts) or "no counters"))
    return "\n".join(lines)


def write_readme(path: Path, text: str) -> None:
    """Replace the text between ``<!-- faults:begin -->`` and ``<!-- faults:end -->``."""
    body = path.read_text()
    begin, end = "<!-- faults:begin -->", "<!-- faults:end -->"
    a, b = body.find(begin), body.find(end)
    if a < 0 or b < a:
        raise UvmsError(f"{path}: no {begin} ... {end} markers")
    path.write_text(body[:a + len(begin)] + "\n" + text + "\n" + body[b:])


def add_arguments(parser: Any) -> None:
    parser.add_argument("--run", action="append", choices=sorted(RUNS),
                        help="run only these (repeatable; default all)")
    parser.add_argument("--joint-timeout-ticks", type=int,
                        help="override loop.watchdog.joint_timeout_ticks of the config")
    parser.add_argument("--readme", type=Path,
                        help="write the table between the faults markers of this file "
                        "(docs/faults.md)")
    parser.add_argument("--whole-log", action="store_true",
                        help=f"replay all of {TLOG} (316 s) instead of its 15 s with the most "
                        "BAD_DATA")


def main(args: Any, cfg: Any) -> int:
    """Print the faults table (or JSON); exit 1 when any phase or invariant is not as
    expected. Uses ``config/odin-hil.yaml`` unless ``-c`` is given."""
    del cfg  # the daemon reads the (patched) HIL config file itself
    log = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    results = [run(w, args.config or HIL_CONFIG, args.joint_timeout_ticks, log,
                   **({"window": (0, None)} if w == "tlog" and args.whole_log else {}))
               for w in (args.run or list(RUNS))]
    text = table(results) + "\n\nDriver counters (run totals):\n\n" + counters_text(results)
    if args.readme is not None:
        write_readme(args.readme, text)
    if args.json:
        print(json.dumps([{"run": r["run"], "problems": r["problems"],
                           "invariants": r["invariants"],
                           "phases": [{"name": x["phase"].name, "problems": x["problems"],
                                       "observed": observed_text(x["observed"])}
                                      for x in r["rows"]]} for r in results]))
    else:
        print(text)
    bad = any(r["problems"] or any(x["problems"] for x in r["rows"]) for r in results)
    return 1 if bad else 0
