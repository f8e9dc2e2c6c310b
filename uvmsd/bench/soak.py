"""`uvmsd bench soak --minutes M`: the real daemon on the HIL loopback for M minutes with full
telemetry (zenoh on a free loopback port) and MCAP recording, its resident memory sampled.

Set-up, three processes on loopback as in ``tests/test_hil_daemon.py``: ``uvmsd canhub`` (free
port), then the DAEMON (``uvmsd run -c <temp config> --mission demo --duration <60 M> --record
<tmp> --json``; the temp config is ``config/odin-hil.yaml``, or ``-c``, with the MAVLink port,
the CAN port and zenoh on a free port laid over it: :func:`soak_config_text`), then
``uvmsd sim-server --scenario reach``.

While the daemon runs its ``VmRSS`` (``/proc/<pid>/status``) is sampled every second, and the
sum over its children (the telemetry publisher, the multiprocessing resource tracker) with it.
RSS growth = median of the last minute minus median of the first minute after a warm-up of
``min(10 s, duration / 4)``; when less than two minutes remain after the warm-up, the last 20 %
against the first 20 % of the samples after it. At the end: the daemon's JSON summary, and the
MCAP record read back (:func:`uvmsd.telemetry.recorder.read_messages` on every file, in name
order): the ``/state`` messages counted and their ``seq`` checked gap-free across the files.

Goals (issue 7, for 10 minutes): no fault, RSS growth < 5 MB, overruns within the loop goal
(<= 1 per 10,000 ticks, issue 4).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ProcessError
from .hil import HIL_CONFIG, SIM_READY_S
from .procs import daemon_summary, free_port, read_event, spawn, spawn_daemon, stop

NAME = "soak"
HELP = "the daemon on the HIL loopback for M minutes, telemetry + recording: overruns, RSS, MCAP"

ROOT = Path(__file__).resolve().parents[2]
WARMUP_S = 10.0  # s of samples ignored at the start (imports, zenoh, first MCAP file)
RSS_GOAL_MB = 5.0
OVERRUN_GOAL_PER_10K = 1.0


# ---------------------------------------------------------------------------------- config

def soak_config_text(base: str | os.PathLike[str], cfg: Any, mavlink_port: int, can_port: int,
                     zenoh_port: int, commands: bool = False,
                     joint_timeout_ticks: int | None = None) -> str:
    """An overlay (``extends:`` the config file ``base``, whose parsed config is ``cfg``): the
    daemon's MAVLink ``udpin`` port, every socketcand bus on ``can_port`` (the whole bus list:
    an overlay replaces lists), zenoh on ``zenoh_port`` only with multicast scouting off (and
    shore commands on when ``commands``), the inputs watchdog at ``SIM_READY_S`` and
    ``joint_timeout_ticks`` when given. JSON, which YAML reads."""
    buses = [{"name": b.name, "interface": b.interface, "channel": b.channel, "host": b.host,
              "port": can_port if b.interface == "socketcand" else b.port, "bitrate": b.bitrate}
             for b in cfg.backend.can.buses]
    telemetry: dict[str, Any] = {"enabled": True, "zenoh": {
        "listen": [f"tcp/127.0.0.1:{zenoh_port}"], "multicast_scouting": False}}
    if commands:
        telemetry["commands"] = {"enabled": True}
    overlay: dict[str, Any] = {
        "extends": os.path.abspath(base),
        "backend": {"mavlink": {"url": f"udpin:127.0.0.1:{mavlink_port}"},
                    "can": {"buses": buses}},
        "telemetry": telemetry,
    }
    # the sim-server starts after the daemon: its start-up (imports, the model; tens of
    # seconds on a loaded machine) counts against the inputs watchdog
    watchdog: dict[str, Any] = {"inputs_timeout_s": SIM_READY_S}
    if joint_timeout_ticks is not None:
        watchdog["joint_timeout_ticks"] = joint_timeout_ticks
    overlay["loop"] = {"watchdog": watchdog}
    return json.dumps(overlay, indent=1) + "\n"


def write_soak_config(base: str | os.PathLike[str], out: Path, mavlink_port: int,
                      can_port: int, zenoh_port: int, commands: bool = False,
                      joint_timeout_ticks: int | None = None) -> Path:
    """Write :func:`soak_config_text` of the config file ``base`` to ``out``; return ``out``."""
    from ..config import load_config

    out.write_text(soak_config_text(base, load_config(base), mavlink_port, can_port, zenoh_port,
                                    commands, joint_timeout_ticks))
    return out


# ------------------------------------------------------------------------------------- RSS

def _rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out.extend(int(x) for x in f.read().split())
    except (OSError, ValueError):
        pass
    return out


class RssSampler(threading.Thread):
    """Samples ``VmRSS`` of ``pid`` (and the sum over its direct children) every ``period`` s
    until stopped or the process is gone: ``samples`` = [(t since start s, kB, children kB)]."""

    def __init__(self, pid: int, period: float = 1.0):
        super().__init__(name="soak-rss", daemon=True)
        self.pid, self.period = pid, period
        self.samples: list[tuple[float, int, int]] = []
        self._stop_event = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        next_t = t0
        while not self._stop_event.is_set():
            kb = _rss_kb(self.pid)
            if kb is None:
                return
            kids = sum(_rss_kb(c) or 0 for c in _children(self.pid))
            self.samples.append((time.monotonic() - t0, kb, kids))
            next_t += self.period
            self._stop_event.wait(max(next_t - time.monotonic(), 0.0))

    def stop(self) -> None:
        self._stop_event.set()
        if self.is_alive():
            self.join(timeout=5.0)


def rss_growth(t: np.ndarray, kb: np.ndarray, duration: float,
               warmup: float | None = None) -> dict[str, float]:
    """Start/end medians (MB) and their difference: after ``warmup`` s (default ``min(10 s,
    duration / 4)``) the first and last minute, or the first and last 20 % of the samples
    when less than two minutes of samples remain."""
    nan = {"rss_start_mb": math.nan, "rss_end_mb": math.nan, "rss_growth_mb": math.nan}
    if warmup is None:
        warmup = min(WARMUP_S, 0.25 * duration)
    keep = t >= warmup
    t, mb = t[keep], kb[keep] / 1024.0
    if t.size < 2:
        return nan
    if t[-1] - t[0] >= 120.0:
        first, last = mb[t < t[0] + 60.0], mb[t > t[-1] - 60.0]
    else:
        k = max(int(round(0.2 * t.size)), 1)
        first, last = mb[:k], mb[-k:]
    start, end = float(np.median(first)), float(np.median(last))
    return {"rss_start_mb": start, "rss_end_mb": end, "rss_growth_mb": end - start}


# ------------------------------------------------------------------------------------ MCAP

def check_record(record_dir: Path) -> dict[str, Any]:
    """Every MCAP file of ``record_dir`` read back: files, ``/state`` messages, gap-free seq."""
    from ..telemetry.recorder import read_messages

    files = sorted(record_dir.glob("*.mcap"))
    seqs: list[int] = []
    for path in files:
        seqs.extend(int(json.loads(m.data)["seq"]) for m in read_messages(path)
                    if m.topic == "/state")
    s = np.asarray(seqs, dtype=np.int64)
    gap_free = bool(s.size > 0 and np.all(np.diff(s) == 1))
    return {"mcap_files": len(files), "mcap_state_messages": int(s.size),
            "mcap_gap_free": gap_free,
            "mcap_bytes": int(sum(p.stat().st_size for p in files))}


# ------------------------------------------------------------------------------------- run

def _round(x: Any, nd: int = 2) -> Any:
    if isinstance(x, float):
        return round(x, nd) if math.isfinite(x) else None
    return x


def run(minutes: float = 10.0, config_path: str | os.PathLike[str] = HIL_CONFIG,
        sample_s: float = 1.0, log: Any = None) -> dict[str, Any]:
    """The soak: ``minutes`` of the daemon on the HIL loopback; the figures (see the module).

    Raises ProcessError when a helper does not come up or the daemon prints no summary (its
    stderr tail in the message). Every subprocess is stopped on any exit (SIGTERM, SIGKILL
    after 10 s)."""
    duration = 60.0 * minutes
    hub = sim = daemon = None
    sampler: RssSampler | None = None
    with tempfile.TemporaryDirectory(prefix="uvmsd-soak-") as tmp_s:
        tmp = Path(tmp_s)
        record = tmp / "records"
        out_path, err_path = tmp / "daemon.out", tmp / "daemon.err"
        try:
            hub = spawn("canhub", "--port", "0")
            can_port = int(read_event(hub, "ready", 30.0)["port"])
            mav_port = free_port(socket.SOCK_DGRAM)
            config = write_soak_config(config_path, tmp / "soak.yaml", mav_port, can_port,
                                       free_port(socket.SOCK_STREAM))
            with open(out_path, "w") as out, open(err_path, "w") as err:
                daemon = spawn_daemon("-c", str(config), "--mission", "demo", "--duration",
                                      f"{duration:g}", "--record", str(record), "--json",
                                      stdout=out, stderr=err)
            sampler = RssSampler(daemon.pid, sample_s)
            sampler.start()
            sim = spawn("sim-server", "-c", str(config), "--scenario", "reach", "--mavlink",
                         f"udpout:127.0.0.1:{mav_port}", "--can-port", str(can_port))
            read_event(sim, "ready", 60.0)
            if log is not None:
                log(f"soak: daemon pid {daemon.pid}, {duration:g} s ...")
            try:
                code = daemon.wait(timeout=duration + 120.0)
            except subprocess.TimeoutExpired:
                raise ProcessError(f"soak: the daemon did not stop within {duration:g} + "
                                   "120 s") from None
            sampler.stop()
        finally:
            if sampler is not None:
                sampler.stop()
            stop(daemon)
            stop(sim, "final")
            stop(hub, "stopped")
        summary = daemon_summary(out_path.read_text())
        if not summary:
            tail = err_path.read_text()[-2000:]
            raise ProcessError(f"soak: no JSON summary from the daemon (exit {code}): {tail}")
        mcap = check_record(record)
    samples = np.asarray(sampler.samples, float).reshape(-1, 3)
    rss = rss_growth(samples[:, 0], samples[:, 1], duration)
    kids = rss_growth(samples[:, 0], samples[:, 2], duration)
    ticks = int(summary.get("ticks") or 0)
    overruns = int(summary.get("overruns") or 0)
    per_10k = 1e4 * overruns / max(ticks, 1)
    faults = int(summary.get("faults") or 0)
    controller_faults = int(summary.get("controller_faults") or 0)
    result: dict[str, Any] = {
        "minutes": minutes,
        "ticks": ticks,
        "overruns": overruns,
        "overruns_per_10k": round(per_10k, 3),
        "wake_p99_us": summary.get("wake_p99_us"),
        "compute_p99_us": summary.get("compute_p99_us"),
        "faults": faults,
        "fault_reason": summary.get("fault_reason") or "",
        **{k: _round(v) for k, v in rss.items()},
        **mcap,
        "telemetry_dropped": int(summary.get("telemetry_dropped") or 0),
        "daemon_exit_code": code,
        "stop_reason": summary.get("stop_reason"),
        "controller_faults": controller_faults,
        "skipped": summary.get("skipped"),
        "wall_s": _round(summary.get("wall_s")),
        "rss_samples": int(samples.shape[0]),
        "children_rss_start_mb": _round(kids["rss_start_mb"]),
        "children_rss_end_mb": _round(kids["rss_end_mb"]),
        "children_rss_growth_mb": _round(kids["rss_growth_mb"]),
    }
    growth = rss["rss_growth_mb"]
    result["goals"] = {
        "no_fault": faults == 0 and controller_faults == 0,
        "rss_growth_lt_5mb": bool(math.isfinite(growth) and growth < RSS_GOAL_MB),
        "overruns_within_loop_goal": ticks > 0 and per_10k <= OVERRUN_GOAL_PER_10K,
    }
    return result


def add_arguments(parser: Any) -> None:
    parser.add_argument("--minutes", type=float, default=10.0, help="soak length (default 10)")


def _print_table(r: dict[str, Any]) -> None:
    rows = [
        ("minutes / ticks", f"{r['minutes']:g} / {r['ticks']}"),
        ("overruns (per 10k)", f"{r['overruns']} ({r['overruns_per_10k']:g})"),
        ("wake p99 / compute p99 (us)", f"{r['wake_p99_us']} / {r['compute_p99_us']}"),
        ("faults", f"{r['faults']} (controller {r['controller_faults']}) "
                   f"{r['fault_reason']}".rstrip()),
        ("daemon RSS start / end / growth (MB)",
         f"{r['rss_start_mb']} / {r['rss_end_mb']} / {r['rss_growth_mb']}"),
        ("children RSS start / end / growth (MB)",
         f"{r['children_rss_start_mb']} / {r['children_rss_end_mb']} / "
         f"{r['children_rss_growth_mb']}"),
        ("MCAP files / /state messages / gap-free",
         f"{r['mcap_files']} / {r['mcap_state_messages']} / {r['mcap_gap_free']}"),
        ("telemetry dropped", str(r["telemetry_dropped"])),
        ("daemon exit / stop reason", f"{r['daemon_exit_code']} / {r['stop_reason']}"),
    ]
    rows += [(f"goal {k}", "met" if v else "NOT MET") for k, v in r["goals"].items()]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")


def main(args: Any, cfg: Any) -> int:
    """Print the figures (or JSON). Uses ``config/odin-hil.yaml`` unless ``-c`` is given. Exit
    1 when the daemon failed or the record does not read back gap-free (goals are reported,
    not enforced: timing depends on the machine)."""
    del cfg  # the daemon reads the (patched) HIL config file itself

    def on_term(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)  # run()'s finally stops the subprocesses

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        log = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
        result = run(args.minutes, args.config or HIL_CONFIG, log=log)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if args.json:
        print(json.dumps(result))
    else:
        _print_table(result)
    return 0 if result["daemon_exit_code"] == 0 and result["mcap_gap_free"] else 1
