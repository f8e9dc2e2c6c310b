"""`uvmsd bench loop`: the daemon on the simulated ODIN in real time at 500 Hz and 1 kHz, with
telemetry and recording on (when :mod:`uvmsd.telemetry` is available), against a bare
``time.sleep`` loop at the same rate measured in the same run.

Per rate: wake-up error p50/p99/max (us after the deadline), overruns (ticks ending after the
next deadline), skipped ticks, compute p99 (wake to end of tick, us), and the bare loop's p99.
Goals (issue 4): wake p99 <= 20 us and <= 0.5 x bare p99, overruns <= 1e-4 of the ticks,
compute p99 <= 40 % of the period.

``--foxglove-client``: each rate runs the daemon twice, the live view's server up both times
(on a free port), with no client and then with a Foxglove client connected and subscribed to
every topic (:mod:`uvmsd.bench.wsclient` in its own process, so it adds no load to the control
process's GIL): the wake-up p99 and overruns of the two runs, same bench run, side by side.
"""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

import numpy as np

from ..timing import percentiles

NAME = "loop"
HELP = "the daemon in real time at 500 Hz and 1 kHz with telemetry vs a bare sleep loop"


def bare_sleep_loop(rate_hz: float, seconds: float) -> np.ndarray:
    """Wake-up errors (us) of a plain ``time.sleep`` loop on absolute deadlines, run on a fresh
    thread with the default policy (the baseline of docs/daemon.md)."""
    out: list[np.ndarray] = []

    def body() -> None:
        period = int(round(1e9 / rate_hz))
        n = int(seconds * rate_hz)
        late = np.empty(n)
        deadline = time.monotonic_ns() + period
        for i in range(n):
            rest = deadline - time.monotonic_ns()
            if rest > 0:
                time.sleep(rest * 1e-9)
            late[i] = (time.monotonic_ns() - deadline) * 1e-3
            deadline += period
        out.append(late)

    thread = threading.Thread(target=body, name="bare-sleep")
    thread.start()
    thread.join()
    return out[0]


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def with_live_port(cfg: Any) -> Any:
    """``cfg`` with the live view's server on and on a free loopback port."""
    t = cfg.telemetry
    f = dataclasses.replace(t.foxglove, enabled=True, host="127.0.0.1", port=free_port())
    return dataclasses.replace(cfg, telemetry=dataclasses.replace(t, foxglove=f))


def start_client(port: int, seconds: float) -> subprocess.Popen:
    """A Foxglove client process subscribed to every topic of 127.0.0.1:``port``."""
    return subprocess.Popen(
        [sys.executable, "-m", "uvmsd.bench.wsclient", "--port", str(port),
         "--seconds", f"{seconds:g}", "--connect-timeout", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )


def run_rate(cfg: Any, rate_hz: float, seconds: float, telemetry: bool | None,
             record: bool, client: bool = False) -> dict:
    """One rate: the bare loop, then the daemon (demo mission) for ``seconds`` each; with
    ``client`` a Foxglove client is subscribed to everything while the daemon runs."""
    from ..daemon import Daemon, RunOptions

    slow = cfg.loop.slow_rate_hz
    loop = dataclasses.replace(cfg.loop, fast_rate_hz=rate_hz, slow_rate_hz=slow)
    c = dataclasses.replace(cfg, loop=loop)
    bare = bare_sleep_loop(rate_hz, seconds)
    viewer = start_client(c.telemetry.foxglove.port, seconds + 5.0) if client else None
    with tempfile.TemporaryDirectory(prefix="uvmsd-bench-") as tmp:
        d = Daemon(c, RunOptions(duration=seconds, mission="demo", telemetry=telemetry,
                                 record_dir=tmp if record else None, signals=False))
        s = d.run()
    received = None
    if viewer is not None:
        out, _ = viewer.communicate(timeout=60)
        received = json.loads(out.strip().splitlines()[-1]) if out.strip() else None
    period_us = 1e6 / rate_hz
    ticks = max(s["ticks"], 1)
    r = {
        "rate_hz": rate_hz,
        "ticks": s["ticks"],
        "p50_us": s["wake_p50_us"],
        "p99_us": s["wake_p99_us"],
        "max_us": s["wake_max_us"],
        "overruns": s["overruns"],
        "skipped": s["skipped"],
        "compute_p50_us": s["compute_p50_us"],
        "compute_p99_us": s["compute_p99_us"],
        "compute_max_us": s["compute_max_us"],
        "bare_p50_us": round(percentiles(bare)["p50_us"], 2),
        "bare_p99_us": round(percentiles(bare)["p99_us"], 2),
        "bare_max_us": round(percentiles(bare)["max_us"], 2),
        "telemetry": s["telemetry"],
        "telemetry_dropped": s["telemetry_dropped"],
        "faults": s["faults"],
        "ee_rms_error_m": s["ee_rms_error_m"],
        "realtime_refused": [x["step"] for x in s["realtime"] if not x["ok"]],
        "foxglove_client": client,
        "client_messages": None if received is None else received["messages"],
    }
    r["goals"] = {
        "wake_p99_le_20us": (r["p99_us"] or 0) <= 20.0,
        "wake_p99_le_half_bare": (r["p99_us"] or 0) <= 0.5 * r["bare_p99_us"],
        "overruns_le_1e-4": s["overruns"] / ticks <= 1e-4,
        "compute_p99_le_40pct": (r["compute_p99_us"] or 0) <= 0.4 * period_us,
        # the compiled core's goal (issue 13): a fifth of the period
        "compute_p99_le_20pct": (r["compute_p99_us"] or 0) <= 0.2 * period_us,
    }
    return r


def add_arguments(parser: Any) -> None:
    parser.add_argument("--seconds", type=float, default=20.0, help="per rate (default 20)")
    parser.add_argument("--rates", default="500,1000", help="fast rates, Hz (default 500,1000)")
    parser.add_argument("--no-telemetry", action="store_true", help="telemetry and recording off")
    parser.add_argument("--foxglove-client", action="store_true",
                        help="each rate without and with a Foxglove client subscribed to all")
    parser.add_argument("--rounds", type=int, default=1,
                        help="repeat every rate (with --foxglove-client: the pair, in "
                             "alternating order) this many times (default 1)")


def main(args: Any, cfg: Any) -> int:
    rates = [float(x) for x in str(args.rates).split(",") if x]
    telemetry = False if args.no_telemetry else None
    clients = (False, True) if args.foxglove_client else (False,)
    if args.foxglove_client:
        cfg = with_live_port(cfg)
    results = []
    runs = [(rate, k) for k in range(max(args.rounds, 1)) for rate in rates]
    for rate, k in runs:
        for client in clients if k % 2 == 0 else clients[::-1]:
            if not args.json:
                print(f"loop at {rate:g} Hz for {args.seconds:g} s"
                      f"{' with a Foxglove client' if client else ''} ...",
                      file=sys.stderr, flush=True)
            results.append(run_rate(cfg, rate, args.seconds, telemetry, not args.no_telemetry,
                                    client))
    if args.json:
        print(json.dumps(results))
        return 0
    print("| rate (Hz) | Foxglove client (msgs) | ticks | wake p50 / p99 / max (us) | overruns "
          "| skipped | compute p99 (us) | bare sleep p99 (us) | telemetry |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        viewer = f"yes ({r['client_messages']})" if r["foxglove_client"] else "no"
        print(f"| {r['rate_hz']:g} | {viewer} | {r['ticks']} | {r['p50_us']} / {r['p99_us']} / "
              f"{r['max_us']:.0f} | {r['overruns']} | {r['skipped']} | {r['compute_p99_us']} | "
              f"{r['bare_p99_us']} | {r['telemetry']} |")
    return 0
