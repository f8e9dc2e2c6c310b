"""`uvmsd canhub [--port 29536] [faults]`: a loopback CAN bus (socketcand protocol) for machines
without SocketCAN; every frame a client sends reaches every other client on the same channel.

Faults to inject (``sim.canhub.HubFaults``), per delivery of a frame to a client: ``--drop P``
(lost), ``--delay-ms MS`` and ``--jitter-ms MS`` (extra latency, constant + uniform 0..MS),
``--reorder P`` (held back, delivered after the next frame), ``--silent-node ID`` (repeatable,
decimal or 0x hex: commands to that node are never delivered), ``--seed N``. SIGUSR2 makes the
bus go bus-off for ``--bus-off-ms MS``.

stdout carries JSON lines: ``ready`` (host, port, faults), ``stats`` on SIGUSR1, ``stopped`` at
exit."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys

from . import port

NAME = "canhub"
HELP = "loopback CAN bus (socketcand protocol) for machines without vcan"


def _node_id(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a node id (decimal or 0x hex), found "
                                         f"{text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=port, default=29536, help="TCP port (0 = any free port)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    faults = parser.add_argument_group("fault injection (per delivery of a frame to a client)")
    faults.add_argument("--drop", type=float, default=0.0, metavar="P",
                        help="probability a delivery is lost (0..1)")
    faults.add_argument("--delay-ms", type=float, default=0.0, metavar="MS",
                        help="extra latency of every delivery")
    faults.add_argument("--jitter-ms", type=float, default=0.0, metavar="MS",
                        help="extra uniform 0..MS latency of every delivery")
    faults.add_argument("--reorder", type=float, default=0.0, metavar="P",
                        help="probability a delivery is held back until after the next one")
    faults.add_argument("--silent-node", type=_node_id, action="append", default=[],
                        metavar="ID", help="never deliver frames with this 11-bit id (commands "
                        "to that node); repeatable")
    faults.add_argument("--seed", type=int, metavar="N", help="seed of the fault draws")
    faults.add_argument("--bus-off-ms", type=float, default=200.0, metavar="MS",
                        help="how long SIGUSR2 makes the bus bus-off (default 200)")


def main(args: argparse.Namespace) -> int:
    from sim.canhub import CanHub, HubFaults
    from sim.priority import BUS_PRIORITY, as_hardware

    as_hardware(BUS_PRIORITY)  # before any thread starts

    try:
        faults = HubFaults(drop=args.drop, delay_s=args.delay_ms / 1000.0,
                           jitter_s=args.jitter_ms / 1000.0, reorder=args.reorder,
                           silent_nodes=frozenset(args.silent_node), seed=args.seed)
        bus_off_s = args.bus_off_ms / 1000.0
        if not (math.isfinite(bus_off_s) and bus_off_s >= 0.0):
            raise ValueError(f"--bus-off-ms: expected a finite time >= 0, found "
                             f"{args.bus_off_ms}")
    except ValueError as e:
        print(f"canhub: {e}", file=sys.stderr)
        return 2
    try:
        hub = CanHub(args.host, args.port, faults=faults)
    except OSError as e:
        print(f"canhub: cannot listen on {args.host}:{args.port}: {e}", file=sys.stderr)
        return 1
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: hub.stop())
    # SIGUSR1: one JSON line of statistics (frames, data bytes, faults) on stdout
    signal.signal(signal.SIGUSR1,
                  lambda *_: print(json.dumps({"event": "stats", **hub.stats()}), flush=True))
    signal.signal(signal.SIGUSR2, lambda *_: hub.bus_off(bus_off_s))
    # one JSON line on stdout once listening (the port, when 0 was asked for)
    described = {**dataclasses.asdict(faults), "silent_nodes": sorted(faults.silent_nodes)}
    print(json.dumps({"event": "ready", "host": hub.host, "port": hub.port,
                      "faults": described}), flush=True)
    hub.serve_forever()
    print(json.dumps({"event": "stopped", **hub.stats()}), flush=True)
    return 0
