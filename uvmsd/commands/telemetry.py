"""`uvmsd telemetry [-c FILE] [--json]`: subscribe to a daemon's zenoh topics and show them."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from . import add_config_argument, load, seconds

NAME = "telemetry"
HELP = "subscribe to the daemon's zenoh telemetry and show it live (a table, or JSON lines)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--json", action="store_true", help="one JSON object per message")
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to (repeatable; default: where the config listens)",
    )
    parser.add_argument("--count", type=int, help="exit after this many messages")
    parser.add_argument("--duration", type=seconds, help="exit after this many seconds")
    parser.add_argument("--interval", type=seconds, default=0.5, help="table refresh period (s)")


def _fmt(values: Any, digits: int = 3) -> str:
    if values is None:
        return "-"
    if isinstance(values, list):
        return " ".join(_fmt(v, digits) for v in values)
    if isinstance(values, float):
        return f"{values:+.{digits}f}"
    return str(values)


def table(name: str, latest: dict[str, Any], counts: dict[str, int]) -> str:
    """The live view of the latest message of each topic."""
    lines = [
        f"uvms/{name}  {time.strftime('%H:%M:%S')}  messages: "
        + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    ]
    s = latest.get("state")
    if s:
        lines += [
            f"state   t {s['t']:.3f} s  seq {s['seq']}  mode {s['mode']}  flags {s['flags']:#x}",
            f"  eta    {_fmt(s['eta'])}   (m, rad, NED)",
            f"  nu     {_fmt(s['nu'])}   (m/s, rad/s)",
            f"  q      {_fmt(s['q'])}   (rad)",
            f"  tau_m  {_fmt(s['tau_m'], 2)}   (N m)",
            f"  p_e    {_fmt(s['p_e'])}   p_d {_fmt(s['p_d'])}   |e| {_fmt(s['ee_error'], 4)} m",
            f"  wake   {_fmt(s['wake_us'], 0)} us  compute {_fmt(s['compute_us'], 0)} us",
        ]
    tm = latest.get("timing")
    if tm:
        lines.append("timing  " + json.dumps(tm.get("loop", {})))
        lines.append("        " + ", ".join(f"{k} {v}" for k, v in tm["telemetry"].items()))
    st = latest.get("status")
    if st:
        lines.append(
            f"status  {json.dumps(st.get('daemon', {}))}  dropped {st.get('dropped')}  "
            f"commands {'on' if st.get('commands_enabled') else 'off'} "
            f"(rejected {st.get('rejected_commands', 0)})  recording {st.get('recording')}"
        )
        live = st.get("foxglove") or {}
        if live.get("enabled"):
            lines.append(f"live    {live.get('url') or 'unavailable: ' + str(live.get('error'))}")
    ev = latest.get("events")
    if ev:
        extra = {k: v for k, v in ev.items() if k not in ("name", "stamp", "kind", "source")}
        lines.append(f"event   {ev['kind']} ({ev['source']}) {json.dumps(extra)}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    from ..telemetry.session import TOPICS, keys, open_session, reachable

    cfg = load(args.config)
    z = cfg.telemetry.zenoh
    endpoints = args.connect or reachable(z.listen) or list(z.connect)
    session = open_session(z, mode="peer", listen=[], connect=endpoints)
    k = keys(cfg.name)
    prefix = f"uvms/{cfg.name}/"
    subscriber = session.declare_subscriber(k["all"])
    latest: dict[str, Any] = {}
    counts: dict[str, int] = {}
    total = 0
    start = time.monotonic()
    next_draw = start
    tty = sys.stdout.isatty()
    try:
        while True:
            now = time.monotonic()
            if args.duration is not None and now - start >= args.duration:
                break
            if args.count is not None and total >= args.count:
                break
            sample = subscriber.try_recv()
            if sample is None:
                if not args.json and now >= next_draw and latest:
                    screen = table(cfg.name, latest, counts)
                    print(("\x1b[H\x1b[2J" if tty else "") + screen, flush=True)
                    next_draw = now + args.interval
                time.sleep(0.005)
                continue
            key = str(sample.key_expr)
            topic = key[len(prefix) :] if key.startswith(prefix) else key
            try:
                value = json.loads(sample.payload.to_bytes())
            except ValueError:
                value = sample.payload.to_bytes().decode("utf-8", "replace")
            total += 1
            counts[topic] = counts.get(topic, 0) + 1
            if topic in TOPICS:
                latest[topic] = value
            if args.json:
                print(json.dumps({"key": key, "value": value}), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        subscriber.undeclare()
        session.close()
    return 0
