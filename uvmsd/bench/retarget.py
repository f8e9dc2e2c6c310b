"""`uvmsd bench retarget`: ``cmd/target`` re-targeting through the real daemon and real zenoh
(issue 14's goal: a target every 0.5 s for 30 s, tool velocity continuous, acceleration steps
within the jerk limit x the period, no fault).

The daemon is a process: ``uvmsd run -c <overlay> --posture home --record DIR --json``, the
overlay being the default config (the simulated ODIN in real time) with zenoh on a free
loopback port only (multicast scouting off), the Foxglove server off, and shore commands on,
rate-limited at twice the send rate (the gate spaces accepted commands by ``1 / max_rate_hz``:
at exactly the send rate, arrival jitter would reject about half). Once it holds the tool at
``home`` (status ``HOLD``, ``tool_hold``), a zenoh session of this process publishes a
``cmd/target`` every ``interval`` s for ``seconds`` s: the start tool pose offset by ``dp``
(uniform within ``REACH_M`` per axis) and ``exp(phi)`` (``phi`` within ``REACH_RAD`` per axis),
in the body frame of the vehicle where it is at each send (the passive vehicle drifts: NED-fixed
targets, ``frame="ned"``, drift out of the arm's reach), with the shortest duration the gate
accepts (the move is then time-optimal within ``loop.motion``). A target the daemon finds
unreachable (:mod:`uvmsd.control.reach`) is refused and counted. When the last move has ended,
the daemon gets SIGINT and its MCAP record is read back.

Continuity is judged on the recorded tool reference ``p_d(t)``, ``R_d(t)`` of the ticks from the
first target to the stop, over each run of ticks under the tool controller: the reference is
a function of the tick time ``t``, sampled at ``t`` and recorded with ``t`` in full precision,
so divided differences need no smoothing. By the
Hermite-Genocchi formula ``k! p[t_i..t_i+k]`` is an average of ``p^(k)`` over ``[t_i, t_i+k]``:
the velocity step between two ticks over their spacing (``2 p[3 ticks]``) and the acceleration
step over its spacing (``6 p[4 ticks]``) never exceed the peak acceleration and jerk of the
reference, and reach them when those last 3-4 ticks. The angular velocity is
``log(R_k R_k-1^T) / dt`` (the midpoint value to O(dt^2 |w| |alpha|)), differenced the same way
and judged the same way (:mod:`uvmsd.trajectory` plans the rotation vector within limits that
leave room for its coupling to ``w``, so ``w``'s derivatives stay within the angular limits,
up to ``ANGULAR_RATIO_TOL`` for the midpoint approximation). The measured tool pose is not
differenced: it moves with the vehicle estimate, which steps at each vehicle update (10 Hz on
the sim, up to ~10 mm and 0.03 rad); its error to the reference is reported (RMS, max).
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ProcessError
from ..telemetry.encode import dumps
from .procs import daemon_summary, free_port, spawn_daemon, stop

NAME = "retarget"
HELP = ("cmd/target every 0.5 s to random reachable targets through the daemon and zenoh: "
        "reference continuity, faults, tool error")

REACH_M = 0.1  # m per axis around the start tool point
REACH_RAD = 0.2  # rad per axis of the rotation vector around the start orientation
START_POSTURE = "home"
READY_TIMEOUT_S = 120.0  # s for the daemon to import, open zenoh and tick (loaded machine)
HOLD_TIMEOUT_S = 120.0  # s for the joint move home and the settle into the tool hold
DONE_TIMEOUT_S = 60.0  # s for the last move to end
STOP_TIMEOUT_S = 60.0  # s for the stop ramp and the record's close
RATIO_TOL = 1e-4  # float error of ruckig's profile and of the differences (measured 1e-7)
ANGULAR_RATIO_TOL = 1e-3  # and of the angular rates' midpoint values (measured ratio 0.94)


# ---------------------------------------------------------------------------------- daemon

def overlay(base: str | Path, zenoh_port: int, max_rate_hz: float) -> dict[str, Any]:
    """The config overlay (``extends`` the config file ``base``; JSON, which YAML reads)."""
    return {"extends": str(Path(base).resolve()), "telemetry": {
        "enabled": True,
        "zenoh": {"listen": [f"tcp/127.0.0.1:{zenoh_port}"], "connect": [],
                  "multicast_scouting": False, "gossip": False},
        "foxglove": {"enabled": False},
        "commands": {"enabled": True, "max_rate_hz": max_rate_hz}}}


class Shore:
    """A zenoh session of this process connected to the daemon: the latest ``state`` sample,
    ``status`` queries, ``cmd/target`` puts."""

    def __init__(self, cfg: Any, zenoh_port: int):
        from ..telemetry.session import keys, open_session

        self.keys = keys(cfg.name)
        self.session = open_session(cfg.telemetry.zenoh, mode="peer", listen=[],
                                    connect=[f"tcp/127.0.0.1:{zenoh_port}"])
        self._lock = threading.Lock()
        self._state: dict | None = None
        self._sub = self.session.declare_subscriber(self.keys["state"], self._on_state)

    def _on_state(self, sample: Any) -> None:
        with contextlib.suppress(ValueError):
            state = json.loads(sample.payload.to_bytes())
            with self._lock:
                self._state = state

    def state(self) -> dict | None:
        with self._lock:
            return self._state

    def status(self) -> dict:
        """The daemon's part of the status queryable (``{}`` when it does not answer)."""
        with contextlib.suppress(Exception):
            for reply in self.session.get(self.keys["status"], timeout=1.0):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes()).get("daemon") or {}
        return {}

    def wait(self, daemon: subprocess.Popen, timeout: float, **want: str) -> bool:
        """Poll the status until its fields equal ``want`` (False: timeout or daemon gone)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and daemon.poll() is None:
            s = self.status()
            if all(s.get(k) == v for k, v in want.items()) and self.state() is not None:
                return True
            time.sleep(0.2)
        return False

    def target(self, p: np.ndarray, R: np.ndarray, duration: float, cid: int) -> None:
        payload = {"p": p.tolist(), "R": R.tolist(), "duration": duration, "id": cid}
        self.session.put(self.keys["cmd/target"], json.dumps(payload).encode())

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()


def target_pose(eta: np.ndarray, p0_b: np.ndarray, R0_b: np.ndarray, dp: np.ndarray,
                phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tool pose ``(p, R)`` (NED) offset by ``dp`` (m) and ``exp(phi)`` (rad), both in the
    body frame of the vehicle at ``eta``, from the tool pose ``(p0_b, R0_b)`` in that body
    frame: ``p = x + R_v (p0_b + dp)``, ``R = R_v exp(phi) R0_b``."""
    from ..control.linalg import so3_exp
    from ..model.kinematics import rotation_rpy

    R_v = rotation_rpy(*eta[3:])
    return eta[:3] + R_v @ (p0_b + dp), R_v @ so3_exp(phi) @ R0_b


# ------------------------------------------------------------------------------- analysis

def rate_steps(t: np.ndarray, d1: np.ndarray) -> dict[str, float]:
    """From the first divided differences ``d1`` (rows, between ticks ``t``: a velocity at the
    midpoints) the peak speed, the largest velocity step between ticks (absolute, and over its
    spacing: the acceleration ``2 x[3 ticks]``), and the same one order up (the jerk,
    ``6 x[4 ticks]``). Needs at least 4 ticks."""
    dv = np.diff(d1, axis=0)
    a = dv / (0.5 * (t[2:] - t[:-2]))[:, None]
    da = np.diff(a, axis=0)
    j = da / ((t[3:] - t[:-3]) / 3.0)[:, None]
    norm = lambda x: float(np.max(np.linalg.norm(x, axis=1)))  # noqa: E731
    return {"speed": norm(d1), "velocity_step": norm(dv), "acceleration": norm(a),
            "acceleration_step": norm(da), "jerk": norm(j)}


def angular_rates(t: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``log(R_k R_k-1^T) / (t_k - t_k-1)``: the NED angular velocity between ticks (rad/s)."""
    from ..control.linalg import so3_log

    dt = np.diff(t)
    return np.array([so3_log(b @ a.T) / h for a, b, h in zip(R[:-1], R[1:], dt, strict=True)])


def read_record(record_dir: Path, t0: float, t1: float) -> tuple[dict[str, np.ndarray], dict]:
    """The ``/state`` rows with loop time in ``[t0, t1)`` as arrays, and what ``/commands``
    and ``/events`` say about the run (target ids accepted and rejected by the gate, refused by
    the daemon with their reasons, faults, aborted moves, joint holds)."""
    from ..telemetry.recorder import read_messages

    rows: list[dict] = []
    log = {"gate_accepted": set(), "gate_rejected": Counter(), "refused": {},
           "faults": [], "events": Counter()}
    for path in sorted(record_dir.glob("*.mcap")):
        for m in read_messages(path):
            if m.topic not in ("/state", "/commands", "/events"):
                continue
            d = json.loads(m.data)
            if m.topic == "/state":
                if t0 <= d["t"] < t1:
                    rows.append(d)
            elif m.topic == "/commands":
                if not str(d.get("key", "")).endswith("cmd/target"):
                    continue
                if d.get("accepted"):
                    log["gate_accepted"].add(d.get("id"))
                else:
                    log["gate_rejected"][str(d.get("reason"))] += 1
            else:
                kind = d.get("kind", "")
                log["events"][kind] += 1
                if kind == "fault":
                    log["faults"].append(str(d.get("reason", "")))
                elif kind == "command_refused":
                    log["refused"][d.get("id")] = str(d.get("reason", ""))
    if not rows:
        return {}, log
    # JSON null (a non-finite number) becomes nan
    cols = {k: np.array([r[k] for r in rows], float).reshape(len(rows), -1)
            for k in ("p_d", "tau_m")}
    cols.update({k: np.array([r[k] for r in rows], float) for k in ("t", "mode", "ee_error")})
    cols["R_d"] = np.array([r["R_d"] for r in rows], float).reshape(len(rows), 3, 3)
    return cols, log


def tool_segments(rows: dict[str, np.ndarray]) -> list[slice]:
    """The runs of at least 4 consecutive ticks under the tool-space controller (HOLD or TRACK
    with a tool error: under the joint law the recorded reference is the tool's own pose, and a
    tool move after it starts from the measured twist)."""
    from ..daemon.modes import Mode

    tool = ((rows["mode"] == Mode.HOLD) | (rows["mode"] == Mode.TRACK)) & np.isfinite(
        rows["ee_error"])
    edges = np.flatnonzero(np.diff(np.concatenate(([0], tool.astype(np.int8), [0]))))
    return [slice(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= 4]


def analyse(rows: dict[str, np.ndarray], tau_max: np.ndarray, motion: Any,
            period: float) -> dict[str, Any]:
    """The figures of the ticks ``rows`` (see the module doc) against the ``loop.motion``
    limits, continuity over each of :func:`tool_segments`; ``period`` the fast tick (s)."""
    from ..daemon.modes import Mode

    segments = tool_segments(rows)
    out: dict[str, Any] = {"ticks": int(rows["t"].size),
                           "tool_ticks": int(sum(g.stop - g.start for g in segments)),
                           "tool_segments": len(segments)}
    if not segments:
        return out
    lin_parts, ang_parts = [], []
    for g in segments:
        t = rows["t"][g]
        lin_parts.append(rate_steps(t, np.diff(rows["p_d"][g], axis=0) / np.diff(t)[:, None]))
        ang_parts.append(rate_steps(t, angular_rates(t, rows["R_d"][g])))
    lin, ang = ({k: max(p[k] for p in parts) for k in parts[0]}
                for parts in (lin_parts, ang_parts))
    ee = np.concatenate([rows["ee_error"][g] for g in segments])
    controlled = (rows["mode"] == Mode.HOLD) | (rows["mode"] == Mode.TRACK)
    out.update({
        "ref_speed_max": lin["speed"],
        "ref_velocity_step_max": lin["velocity_step"],
        "velocity_step_limit": motion.max_acceleration * period,
        "ref_acceleration_max": lin["acceleration"],
        "velocity_step_ratio": lin["acceleration"] / motion.max_acceleration,
        "ref_acceleration_step_max": lin["acceleration_step"],
        "acceleration_step_limit": motion.max_jerk * period,
        "ref_jerk_max": lin["jerk"],
        "acceleration_step_ratio": lin["jerk"] / motion.max_jerk,
        "ref_angular_speed_max": ang["speed"],
        "angular_velocity_step_ratio": ang["acceleration"] / motion.max_angular_acceleration,
        "angular_acceleration_step_ratio": ang["jerk"] / motion.max_angular_jerk,
        "tool_rms_error_mm": 1e3 * float(np.sqrt(np.mean(ee * ee))),
        "tool_max_error_mm": 1e3 * float(np.max(ee)),
        "peak_torque_ratio": float(np.nanmax(np.abs(rows["tau_m"][controlled]) / tau_max)),
        "tick_spacing_max_s": max(float(np.max(np.diff(rows["t"][g]))) for g in segments),
    })
    return out


# ------------------------------------------------------------------------------------- run

def run(seconds: float = 30.0, interval: float = 0.5, seed: int = 0, frame: str = "vehicle",
        config_path: str | Path | None = None, log: Any = None,
        workdir: Path | None = None) -> dict[str, Any]:
    """The bench (see the module doc): its figures and ``goals``. ``frame``: the targets'
    offsets from the start pose in the vehicle's body frame where the vehicle is at each send
    (``vehicle``), or where it was at the start (``ned``: fixed in NED). The config overlay, the
    record and the daemon's output go to ``workdir`` when given (kept, e.g. for a failing
    test), else to a temporary directory. Raises ProcessError when the daemon does not come up,
    does not hold the tool, or prints no summary."""
    from ..commands import DEFAULT_CONFIG
    from ..config import load_config
    from ..model import build_model
    from ..model.kinematics import rotation_rpy

    base = Path(config_path or DEFAULT_CONFIG)
    cfg = load_config(base)
    tau_max = np.asarray(build_model(cfg.plant).tau_max, float)
    period = 1.0 / cfg.loop.fast_rate_hz
    duration = cfg.telemetry.commands.min_duration
    count = int(math.floor(seconds / interval + 1e-9))
    rng = np.random.default_rng(seed)
    say = log or (lambda s: None)
    daemon: subprocess.Popen | None = None
    shore: Shore | None = None
    with contextlib.ExitStack() as stack:
        tmp = workdir if workdir is not None else Path(stack.enter_context(
            tempfile.TemporaryDirectory(prefix="uvmsd-retarget-")))
        port = free_port()
        config = tmp / "retarget.yaml"
        config.write_text(json.dumps(overlay(base, port, 2.0 / interval), indent=1) + "\n")
        out_path, err_path, record = tmp / "daemon.out", tmp / "daemon.err", tmp / "records"
        try:
            with open(out_path, "w") as out, open(err_path, "w") as err:
                daemon = spawn_daemon("-c", str(config), "--posture", START_POSTURE, "--record",
                                      str(record), "--json", stdout=out, stderr=err,
                                      timeout=READY_TIMEOUT_S)
            shore = Shore(cfg, port)
            say(f"retarget: daemon pid {daemon.pid}; waiting for the tool hold at "
                f"{START_POSTURE} ...")
            if not shore.wait(daemon, HOLD_TIMEOUT_S, mode="HOLD", motion="tool_hold"):
                raise ProcessError(f"retarget: the daemon did not hold the tool within "
                                   f"{HOLD_TIMEOUT_S:g} s: {err_path.read_text()[-2000:]}")
            s0 = shore.state()
            eta0 = np.array(s0["eta"], float)
            R_v0 = rotation_rpy(*eta0[3:])  # the start tool pose in the body frame
            p0_b = R_v0.T @ (np.array(s0["p_d"], float) - eta0[:3])
            R0_b = R_v0.T @ np.array(s0["R_d"], float)
            offsets = [(rng.uniform(-REACH_M, REACH_M, 3), rng.uniform(-REACH_RAD, REACH_RAD, 3))
                       for _ in range(count)]
            say(f"retarget: {count} targets, one every {interval:g} s ...")
            t0 = time.monotonic()
            for k, (dp, phi) in enumerate(offsets):
                time.sleep(max(t0 + k * interval - time.monotonic(), 0.0))
                eta = np.array(shore.state()["eta"], float) if frame == "vehicle" else eta0
                shore.target(*target_pose(eta, p0_b, R0_b, dp, phi), duration, k)
            time.sleep(interval)
            done = shore.wait(daemon, DONE_TIMEOUT_S, mode="HOLD")
            t1 = time.monotonic()
            daemon.send_signal(signal.SIGINT)
            try:
                code = daemon.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                raise ProcessError("retarget: the daemon did not stop on SIGINT") from None
        finally:
            if shore is not None:
                shore.close()
            stop(daemon)
        summary = daemon_summary(out_path.read_text())
        stderr = err_path.read_text()
        if not summary:
            raise ProcessError(f"retarget: no summary from the daemon (exit {code}): "
                               f"{stderr[-2000:]}")
        rows, rec = read_record(record, t0, t1)
    if not rows:
        raise ProcessError("retarget: no /state records in the window")
    figures = analyse(rows, tau_max, cfg.loop.motion, period)
    refused = {k: v for k, v in rec["refused"].items() if isinstance(k, int)}
    accepted = len([k for k in rec["gate_accepted"] if isinstance(k, int) and k not in refused])
    reasons = Counter(v.split(":")[0] for v in refused.values()) + rec["gate_rejected"]
    result: dict[str, Any] = {
        "seconds": seconds, "interval_s": interval, "seed": seed, "frame": frame,
        "period_s": period,
        "targets_sent": count, "commands_accepted": accepted,
        "commands_refused": len(refused) + sum(rec["gate_rejected"].values()),
        "refusal_reasons": dict(reasons),
        "faults": int(summary.get("faults") or 0),
        "fault_reasons": rec["faults"],
        "aborted_moves": rec["events"]["move_aborted"],
        "joint_holds": rec["events"]["joint_hold"],
        "ended_in_hold": done,
        **figures,
        "torque_saturated_ticks": summary.get("torque_saturated_ticks"),
        "daemon_ticks": summary.get("ticks"), "overruns": summary.get("overruns"),
        "skipped": summary.get("skipped"), "exit_code": code,
        "traceback": "Traceback" in stderr,
        "limits": {k: getattr(cfg.loop.motion, k) for k in (
            "max_speed", "max_acceleration", "max_jerk", "max_angular_speed",
            "max_angular_acceleration", "max_angular_jerk")},
    }
    result["goals"] = {
        "no_fault": result["faults"] == 0 and not result["fault_reasons"],
        "no_abort": result["aborted_moves"] == 0,
        "no_joint_hold": result["joint_holds"] == 0,  # the arm stayed clear of its limits
        "commands_accepted": accepted > 0,
        # continuous: the velocity steps bounded by the acceleration (a re-target braking an
        # axis with a smaller share of the limit may reach sqrt(2) x it: docs/motion.md)
        "velocity_continuous": max(figures.get("velocity_step_ratio", math.inf),
                                   figures.get("angular_velocity_step_ratio", math.inf))
        <= math.sqrt(2.0),
        "acceleration_steps_within_jerk_limit":
            figures.get("acceleration_step_ratio", math.inf) <= 1.0 + RATIO_TOL
            and figures.get("angular_acceleration_step_ratio", math.inf)
            <= 1.0 + ANGULAR_RATIO_TOL,
        "exit_0": code == 0 and not result["traceback"],
    }
    return result


# ------------------------------------------------------------------------------------- CLI

def add_arguments(parser: Any) -> None:
    from ..commands import seconds

    parser.add_argument("--seconds", type=seconds, default=30.0,
                        help="how long targets are sent (default 30)")
    parser.add_argument("--interval", type=seconds, default=0.5,
                        help="s between targets (default 0.5)")
    parser.add_argument("--seed", type=int, default=0, help="random targets' seed (default 0)")
    parser.add_argument("--frame", choices=("vehicle", "ned"), default="vehicle",
                        help="targets around the start tool pose relative to the vehicle where "
                        "it is at each send (default), or fixed in NED where it started")


def _fmt(x: Any, spec: str = ".3f") -> str:
    return format(x, spec) if isinstance(x, float) and math.isfinite(x) else str(x)


def table(r: dict[str, Any]) -> str:
    """The figures as a two-column text table."""
    lim = r["limits"]
    rows = [
        ("targets sent / accepted / refused",
         f"{r['targets_sent']} / {r['commands_accepted']} / {r['commands_refused']} "
         f"{r['refusal_reasons'] or ''}".rstrip()),
        ("faults / aborted moves / joint holds",
         f"{r['faults']} / {r['aborted_moves']} / {r['joint_holds']}"),
        ("ticks under the tool controller / segments / largest spacing (ms)",
         f"{r.get('tool_ticks')} of {r.get('ticks')} / {r.get('tool_segments')} / "
         f"{_fmt(1e3 * r.get('tick_spacing_max_s', math.nan), '.1f')}"),
        ("ref velocity step per tick max (m/s)",
         f"{_fmt(r.get('ref_velocity_step_max'), '.3g')} (max_acceleration x period "
         f"{_fmt(r.get('velocity_step_limit'), '.3g')})"),
        ("ref velocity step / spacing (m/s^2)",
         f"{_fmt(r.get('ref_acceleration_max'))} (max_acceleration {lim['max_acceleration']:g}; "
         f"ratio {_fmt(r.get('velocity_step_ratio'))})"),
        ("ref acceleration step per tick max (m/s^2)",
         f"{_fmt(r.get('ref_acceleration_step_max'), '.3g')} (max_jerk x period "
         f"{_fmt(r.get('acceleration_step_limit'), '.3g')})"),
        ("ref acceleration step / spacing (m/s^3)",
         f"{_fmt(r.get('ref_jerk_max'))} (max_jerk {lim['max_jerk']:g}; ratio "
         f"{_fmt(r.get('acceleration_step_ratio'))})"),
        ("ref speed / angular speed max",
         f"{_fmt(r.get('ref_speed_max'))} m/s / {_fmt(r.get('ref_angular_speed_max'))} rad/s"),
        ("angular: velocity / acceleration step ratio",
         f"{_fmt(r.get('angular_velocity_step_ratio'))} / "
         f"{_fmt(r.get('angular_acceleration_step_ratio'))}"),
        ("tool RMS / max error (mm)",
         f"{_fmt(r.get('tool_rms_error_mm'), '.1f')} / {_fmt(r.get('tool_max_error_mm'), '.1f')}"),
        ("peak torque / tau_max", _fmt(r.get("peak_torque_ratio"), ".2f")),
        ("torque-saturated ticks / daemon ticks",
         f"{r['torque_saturated_ticks']} / {r['daemon_ticks']}"),
        ("overruns (skipped)", f"{r['overruns']} ({r['skipped']})"),
        ("daemon exit", str(r["exit_code"])),
    ]
    rows += [(f"goal {k}", "met" if v else "NOT MET") for k, v in r["goals"].items()]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def main(args: Any, cfg: Any) -> int:
    """Print the table (or JSON); exit 1 when a goal is not met. Uses the default config
    unless ``-c`` is given."""
    del cfg  # the daemon reads the config file (with the overlay) itself
    log = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    result = run(args.seconds, args.interval, args.seed, args.frame, args.config, log)
    print(dumps(result).decode() if args.json else table(result))
    return 0 if all(result["goals"].values()) else 1
