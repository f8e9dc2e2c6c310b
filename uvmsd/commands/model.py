"""`uvmsd model -c FILE --state STATE.json`: model terms as JSON (docs/cli.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import UvmsError
from . import add_config_argument, load

NAME = "model"
HELP = "model terms (M, h, g, J, ...) of one state or a list of states as JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument(
        "--state", required=True, help='STATE.json: {"eta","nu","q","qdot"} or a list; - = stdin'
    )
    parser.add_argument("--indent", type=int, default=None, help="pretty-print with this indent")


def main(args: argparse.Namespace) -> int:
    from ..model import build_model
    from ..modelio import model_output

    cfg = load(args.config)
    text = sys.stdin.read() if args.state == "-" else Path(args.state).read_text()
    try:
        states = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UvmsError(f"{args.state}:{exc.lineno}: not valid JSON: {exc.msg}") from exc
    print(json.dumps(model_output(build_model(cfg.plant), states), indent=args.indent))
    return 0
