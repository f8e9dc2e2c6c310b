"""`uvmsd bench telemetry`: what telemetry costs the control loop, and what it can carry.

1. Loop cost. A control-loop-like 500 Hz loop (absolute deadlines, sleep until 200 us before the
   deadline, then spin) fills and commits one full record per tick; its wake-up lateness is
   measured with telemetry on (publisher process running: zenoh state at the configured rate,
   MCAP of every tick, link poses) and off (a disabled link), in alternating rounds of the same
   run. The figure is the ratio of the p99 lateness, on / off.
2. Capacity. Records pushed as fast as the producer can, every one published on zenoh (state
   rate 1 kHz on 1 ms record times) to a subscriber in this process and written to MCAP:
   records, zenoh messages and MCAP messages per second; once with the live view off, once with
   its Foxglove server on and a client (:mod:`uvmsd.bench.wsclient`, its own process)
   subscribed to every topic, which then also receives /state and /tf at 1 kHz.

zenoh listens on a free tcp/127.0.0.1 port with scouting off; the MCAP files go to a temporary
directory that is removed afterwards.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from typing import Any

import numpy as np

from ..telemetry import TelemetryLink
from .loop import free_port, start_client

NAME = "telemetry"
HELP = "control-loop wake-up p99 with telemetry on vs off (ratio), and messages per second"

SPIN_S = 200e-6  # s of spinning before each deadline


def free_endpoint() -> str:
    """A zenoh endpoint on a free loopback TCP port."""
    return f"tcp/127.0.0.1:{free_port()}"


def bench_config(cfg: Any, endpoint: str, live: bool = False, **telemetry: Any) -> Any:
    """``cfg`` with telemetry enabled, listening on ``endpoint`` only, scouting off; the
    Foxglove server on a free loopback port with ``live``, else off."""
    t = cfg.telemetry
    z = dataclasses.replace(
        t.zenoh,
        mode="peer",
        listen=(endpoint,),
        connect=(),
        multicast_scouting=False,
        gossip=False,
        config_file="",
    )
    f = dataclasses.replace(t.foxglove, enabled=live, host="127.0.0.1", port=free_port())
    t = dataclasses.replace(t, enabled=True, zenoh=z, foxglove=f, **telemetry)
    return dataclasses.replace(cfg, telemetry=t)


def control_loop(link: TelemetryLink, n: int, seconds: float, rate_hz: float = 500.0) -> np.ndarray:
    """Wake-up lateness of each tick (us) of a ``rate_hz`` loop filling one record per tick."""
    period = 1.0 / rate_hz
    ticks = int(seconds * rate_hz)
    late = np.empty(ticks)
    eta, q = np.zeros(6), np.zeros(n)
    R = np.eye(3).ravel()
    clock = time.perf_counter
    deadline = clock() + period
    for k in range(ticks):
        pause = deadline - clock() - SPIN_S
        if pause > 0:
            time.sleep(pause)
        while (now := clock()) < deadline:
            pass
        late[k] = (now - deadline) * 1e6
        rec = link.claim()
        if rec is not None:
            rec["t"] = k * period
            rec["mode"] = 1
            rec["flags"] = 0
            rec["eta"] = eta
            rec["nu"] = eta
            rec["q"] = q
            rec["qdot"] = q
            rec["tau_m"] = q
            rec["tau_v"] = eta
            rec["p_e"] = eta[:3]
            rec["R_e"] = R
            rec["p_d"] = eta[:3]
            rec["R_d"] = R
            rec["ee_error"] = 0.0
            rec["u_slow"] = q
            rec["wake_us"] = late[k]
            rec["compute_us"] = 0.0
            link.commit()
        deadline += period
    return late


def loop_cost(cfg: Any, seconds: float, rounds: int) -> dict[str, Any]:
    """Lateness percentiles (us) with telemetry on and off, and the p99 ratio."""
    n = len(cfg.manipulator.links)
    samples: dict[str, list[np.ndarray]] = {"on": [], "off": []}
    with tempfile.TemporaryDirectory() as tmp:
        on = TelemetryLink.start(bench_config(cfg, free_endpoint()), n, record_dir=tmp)
        off = TelemetryLink(n)
        try:
            control_loop(off, n, 0.2)  # warm-up
            for _ in range(rounds):
                samples["off"].append(control_loop(off, n, seconds))
                samples["on"].append(control_loop(on, n, seconds))
            dropped = on.dropped
            stats = on.stats()
        finally:
            on.close()
    out: dict[str, Any] = {}
    for name, parts in samples.items():
        x = np.concatenate(parts)
        out[name] = {
            "ticks": int(len(x)),
            "p50_us": round(float(np.percentile(x, 50)), 1),
            "p99_us": round(float(np.percentile(x, 99)), 1),
            "max_us": round(float(x.max()), 1),
        }
    out["p99_ratio"] = round(out["on"]["p99_us"] / max(out["off"]["p99_us"], 1e-3), 2)
    out["dropped"] = dropped
    out["recorded_messages"] = stats["recorded"]
    return out


def capacity(cfg: Any, seconds: float, live: bool = False) -> dict[str, Any]:
    """Records, zenoh messages and MCAP messages per second at full producer speed; with
    ``live`` a Foxglove client subscribed to everything, and what it received per second."""
    from ..telemetry.session import open_session

    n = len(cfg.manipulator.links)
    endpoint = free_endpoint()
    bcfg = bench_config(cfg, endpoint, live=live, state_rate_hz=1000.0)
    received = [0]

    def count(_: Any) -> None:
        received[0] += 1

    with tempfile.TemporaryDirectory() as tmp:
        link = TelemetryLink.start(bcfg, n, record_dir=tmp)
        session = open_session(bcfg.telemetry.zenoh, listen=[], connect=[endpoint])
        sub = session.declare_subscriber(f"uvms/{cfg.name}/state", count)
        viewer = start_client(bcfg.telemetry.foxglove.port, seconds + 1.0) if live else None
        try:
            time.sleep(1.0 if live else 0.5)  # let the subscriptions propagate
            base = link.stats()
            k, start = 0, time.perf_counter()
            while (elapsed := time.perf_counter() - start) < seconds:
                rec = link.claim()
                if rec is None:
                    time.sleep(0.0005)
                    continue
                rec["t"] = k * 1e-3
                rec["eta"] = 0.0
                rec["q"] = 0.0
                link.commit()
                k += 1
            time.sleep(0.2)
            end = link.stats()
        finally:
            sub.undeclare()
            session.close()
            link.close()
    received_live = None
    if viewer is not None:
        out, _ = viewer.communicate(timeout=60)
        received_live = json.loads(out.strip().splitlines()[-1]) if out.strip() else None
    return {
        "live_view": live,
        "live_received_per_s": None if received_live is None
        else round(received_live["messages"] / (seconds + 1.0)),
        "seconds": round(elapsed, 2),
        "records_per_s": round((end["consumed"] - base["consumed"]) / elapsed),
        "zenoh_messages_per_s": round((end["published"] - base["published"]) / elapsed),
        "received_per_s": round(received[0] / elapsed),
        "mcap_messages_per_s": round((end["recorded"] - base["recorded"]) / elapsed),
        "producer_dropped": end["dropped"],
    }


def add_arguments(parser: Any) -> None:
    parser.add_argument("--seconds", type=float, default=3.0, help="per round and condition")
    parser.add_argument("--rounds", type=int, default=2, help="alternating on/off rounds")


def main(args: Any, cfg: Any) -> int:
    """Print the figures (a table, or JSON)."""
    result = {
        "loop": loop_cost(cfg, args.seconds, args.rounds),
        "capacity": capacity(cfg, min(args.seconds, 3.0)),
        "capacity_live": capacity(cfg, min(args.seconds, 3.0), live=True),
    }
    if args.json:
        print(json.dumps(result))
        return 0
    loop = result["loop"]
    print("500 Hz loop wake-up lateness (us): | telemetry | p50 | p99 | max |")
    for name in ("off", "on"):
        r = loop[name]
        print(
            f"  {name:<3}  p50 {r['p50_us']:8.1f}  p99 {r['p99_us']:8.1f}  max {r['max_us']:8.1f}"
        )
    print(f"  p99 ratio on/off {loop['p99_ratio']}, dropped {loop['dropped']}")
    for cap in (result["capacity"], result["capacity_live"]):
        viewer = (
            f", live view on: a Foxglove client received {cap['live_received_per_s']} msg/s"
            if cap["live_view"]
            else ", live view off"
        )
        print(
            f"capacity: {cap['records_per_s']} records/s, {cap['zenoh_messages_per_s']} zenoh "
            f"msg/s ({cap['received_per_s']} received), {cap['mcap_messages_per_s']} MCAP msg/s"
            + viewer
        )
    return 0
