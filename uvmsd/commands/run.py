"""`uvmsd run`: the daemon (on the simulated ODIN in real time with the default config)."""

from __future__ import annotations

import argparse
import json
import sys

from . import add_config_argument, load, seconds

NAME = "run"
HELP = "the daemon: real-time control loop (default config: the simulated ODIN in real time)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--duration", type=seconds, metavar="S",
                        help="stop after S seconds (default: until SIGTERM/SIGINT; with "
                        "--scenario, the scenario's duration)")
    parser.add_argument("--scenario", metavar="NAME",
                        help="track a scenario of config/scenarios (its reference, and its "
                        "initial state and disturbance on the sim backend)")
    parser.add_argument("--mission", metavar="NAME",
                        help="track a scripted sequence of config/missions (overrides "
                        "loop.mission)")
    parser.add_argument("--posture", metavar="NAME",
                        help="move the arm to this posture of the config's postures: at start "
                        "(joint space); with a mission or scenario, where it starts")
    parser.add_argument("--record", metavar="DIR", help="record MCAP into DIR (overrides "
                        "telemetry.mcap.dir)")
    parser.add_argument("--no-telemetry", action="store_true", help="no telemetry, no recording")
    parser.add_argument("--json", action="store_true",
                        help="print the exit summary as one JSON object on stdout")


class _Status:
    """The live one-line status on a tty stderr."""

    def __init__(self) -> None:
        self.shown = False

    def __call__(self, text: str) -> None:
        print("\r\033[K" + text, end="", file=sys.stderr, flush=True)
        self.shown = True

    def log(self, text: str) -> None:
        if self.shown:
            print("\r\033[K", end="", file=sys.stderr)
        print(f"uvmsd: {text}", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    from ..daemon import Daemon, RunOptions

    cfg = load(args.config)
    status = _Status()
    tty = sys.stderr.isatty()
    options = RunOptions(
        duration=args.duration, scenario=args.scenario, mission=args.mission,
        record_dir=args.record, telemetry=False if args.no_telemetry else None,
        posture=args.posture,
        status=status if tty else None, log=status.log,
    )
    daemon = Daemon(cfg, options)
    summary = daemon.run()
    if status.shown:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return int(summary["exit_code"])


def _print_summary(summary: dict) -> None:
    keys = [k for k in summary if k != "realtime"]
    width = max(len(k) for k in keys)
    for key in keys:
        value = summary[key]
        shown = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {shown}")
    for r in summary["realtime"]:
        print(f"{'realtime':<{width}}  {r['step']}: {'ok' if r['ok'] else 'REFUSED'} "
              f"({r['detail']})")
