"""One module per `uvmsd` sub-command (docs/cli.md).

Each module defines ``NAME`` (the command), ``HELP`` (one line), ``add_arguments(parser)`` and
``main(args) -> int``; :mod:`uvmsd.cli` discovers them, so a new command is a new module.
``print`` and exit codes live only in these modules and the CLI.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "odin.yaml"


def load(path: str | None) -> Any:
    """The config at ``path``, or the default ODIN config."""
    from ..config import load_config

    return load_config(path or DEFAULT_CONFIG)


def add_config_argument(parser: Any) -> None:
    """The common ``-c/--config FILE`` option."""
    parser.add_argument("-c", "--config", help=f"config file (default: {DEFAULT_CONFIG.name})")


def seconds(text: str) -> float:
    """argparse type: a finite time > 0 s (``--duration``); a clear usage error otherwise."""
    return _number(text, float, lambda x: math.isfinite(x) and x > 0, "a finite time > 0 s")


def rate(text: str) -> float:
    """argparse type: a finite rate >= 0 Hz (0 = off)."""
    return _number(text, float, lambda x: math.isfinite(x) and x >= 0, "a finite rate >= 0 Hz")


def port(text: str) -> int:
    """argparse type: a TCP/UDP port, 0..65535 (0 = any free port)."""
    return _number(text, int, lambda x: 0 <= x <= 65535, "a port in 0..65535")


def _number(text: str, kind: type, ok: Any, expected: str) -> Any:
    try:
        value = kind(text)
    except ValueError:
        value = None
    if value is None or not ok(value):
        raise argparse.ArgumentTypeError(f"expected {expected}, found {text!r}")
    return value
