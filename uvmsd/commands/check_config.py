"""`uvmsd check-config FILE`: validate a config (exit 0 with a summary, or 1 with every problem)."""

from __future__ import annotations

import argparse
import json

from . import load

NAME = "check-config"
HELP = "validate a config file (exit 0) or list every problem (exit 1)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="YAML config file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def main(args: argparse.Namespace) -> int:
    from ..config import format_summary, summary

    cfg = load(args.file)
    print(json.dumps(summary(cfg)) if args.json else format_summary(cfg))
    return 0
