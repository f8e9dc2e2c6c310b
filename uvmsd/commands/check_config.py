"""`uvmsd check-config FILE`: validate a config, and the scenarios and missions against its plant
(exit 0 with a summary, or 1 with every problem, one line each, ``FILE:LINE: key: ...``).

Checked against the config: every scenario of ``config/scenarios`` and mission of
``config/missions`` (unless ``--no-shipped``), the mission ``loop.mission`` names, and those
named with ``--scenario``/``--mission``: each parsed strictly and its joint angles
(``initial.q``) counted and held to the joint limits of the plant, as ``uvmsd run`` and
``uvmsd sim`` will load them. Another kind of file named against the config is one more row of
:func:`named_kinds` (a loader taking ``(name_or_path, cfg)`` and the names shipped).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from . import load

NAME = "check-config"
HELP = ("validate a config file and the scenarios and missions against its plant (exit 0) or "
        "list every problem (exit 1)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="YAML config file")
    parser.add_argument("--scenario", action="append", default=[], metavar="NAME|FILE",
                        help="also check this scenario against the config (repeatable)")
    parser.add_argument("--mission", action="append", default=[], metavar="NAME|FILE",
                        help="also check this mission against the config (repeatable)")
    parser.add_argument("--no-shipped", action="store_true",
                        help="do not check config/scenarios and config/missions")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def named_kinds() -> dict[str, tuple[Callable[[str, Any], Any], Callable[[], list[str]]]]:
    """Kind of file named against a config -> (loader ``(name_or_path, cfg)``, shipped names)."""
    from ..daemon.mission import load_mission, mission_names
    from ..scenario import load_scenario, scenario_names

    return {"scenario": (load_scenario, scenario_names), "mission": (load_mission, mission_names)}


def check_named(cfg: Any, named: dict[str, list[str]], shipped: bool = True
                ) -> tuple[dict[str, list[str]], list[str]]:
    """Load every file of ``named`` (kind -> names or paths), and the shipped ones when
    ``shipped``, against ``cfg``: the names that fit, per kind (plural: ``scenarios``), and
    every problem found."""
    checked: dict[str, list[str]] = {}
    problems: list[str] = []
    from ..errors import ConfigError

    for kind, (loader, shipped_names) in named_kinds().items():
        names = [*(shipped_names() if shipped else []), *named.get(kind, [])]
        ok = checked[f"{kind}s"] = []
        for name in dict.fromkeys(names):  # once each, in order
            try:
                loader(name, cfg)
            except ConfigError as e:
                problems += e.problems
                continue
            ok.append(name)
    return checked, problems


def main(args: argparse.Namespace) -> int:
    from ..config import format_summary, summary

    cfg = load(args.file)
    missions = [cfg.loop.mission, *args.mission] if cfg.loop.mission else args.mission
    checked, problems = check_named(cfg, {"scenario": args.scenario, "mission": missions},
                                    shipped=not args.no_shipped)
    if problems:
        for problem in problems:
            print(problem, file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({**summary(cfg), "checked": checked}))
        return 0
    print(format_summary(cfg))
    counts = ", ".join(f"{len(v)} {k} ({', '.join(v) or '-'})" for k, v in checked.items())
    print(f"checked against it: {counts}")
    return 0
