"""One module per `uvmsd` sub-command (DESIGN.md section 4).

Each module defines ``NAME`` (the command), ``HELP`` (one line), ``add_arguments(parser)`` and
``main(args) -> int``; :mod:`uvmsd.cli` discovers them, so a new command is a new module.
``print`` and exit codes live only in these modules and the CLI.
"""

from __future__ import annotations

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
