"""`uvmsd sim --scenario NAME`: a scenario in closed loop, lock-step with the simulated ODIN."""

from __future__ import annotations

import argparse
import json
import sys

from ..control import CONTROLLERS
from . import add_config_argument, load, seconds

NAME = "sim"
HELP = "a scenario in closed loop, lock-step (faster than real time) with the simulated ODIN"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", required=True, help="name in config/scenarios, or a file")
    parser.add_argument(
        "--controller", choices=CONTROLLERS, help="default: the config's control.controller"
    )
    parser.add_argument("--duration", type=seconds, help="simulated seconds (default: scenario's)")
    add_config_argument(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as one object")


def _progress(t: float, total: float) -> None:
    print(f"\r  {t:6.1f} / {total:.1f} s simulated", end="", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    from ..closedloop import run
    from ..scenario import load_scenario

    cfg = load(args.config)
    scenario = load_scenario(args.scenario, cfg)
    progress = None if args.json or not sys.stderr.isatty() else _progress
    summary, _ = run(cfg, scenario, args.controller, args.duration, progress)
    if progress is not None:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
        return 0
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        shown = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {shown}")
    return 0
