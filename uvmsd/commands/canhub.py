"""`uvmsd canhub [--port 29536]`: a loopback CAN bus (socketcand protocol) for machines without
SocketCAN; every frame a client sends reaches every other client on the same channel.
stdout carries JSON lines: ``ready`` (host, port), ``stats`` on SIGUSR1, ``stopped`` at exit."""

from __future__ import annotations

import argparse
import json
import signal
import sys

NAME = "canhub"
HELP = "loopback CAN bus (socketcand protocol) for machines without vcan"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=29536, help="TCP port (0 = any free port)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")


def main(args: argparse.Namespace) -> int:
    from sim.canhub import CanHub

    try:
        hub = CanHub(args.host, args.port)
    except OSError as e:
        print(f"canhub: cannot listen on {args.host}:{args.port}: {e}", file=sys.stderr)
        return 1
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: hub.stop())
    # SIGUSR1: one JSON line of statistics (frames, data bytes) on stdout
    signal.signal(signal.SIGUSR1,
                  lambda *_: print(json.dumps({"event": "stats", **hub.stats()}), flush=True))
    # one JSON line on stdout once listening (the port, when 0 was asked for)
    print(json.dumps({"event": "ready", "host": hub.host, "port": hub.port}), flush=True)
    hub.serve_forever()
    print(json.dumps({"event": "stopped", **hub.stats()}), flush=True)
    return 0
