"""`uvmsd bench {model,closed-loop,...}`: the benchmarks (medians and p99 against a baseline
measured in the same run). Each benchmark is a module of :mod:`uvmsd.bench` with ``NAME``,
``HELP``, ``add_arguments(parser)`` and ``main(args, cfg) -> int``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil

from .. import bench
from . import add_config_argument, load

NAME = "bench"
HELP = "benchmarks: median and p99 against a baseline measured in the same run"


def _benchmarks() -> dict:
    found = {}
    for info in pkgutil.iter_modules(bench.__path__):
        module = importlib.import_module(f"{bench.__name__}.{info.name}")
        if hasattr(module, "NAME"):
            found[module.NAME] = module
    return dict(sorted(found.items()))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="which", required=True, metavar="BENCHMARK")
    for name, module in _benchmarks().items():
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        add_config_argument(p)
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        module.add_arguments(p)
        p.set_defaults(bench_main=module.main)


def main(args: argparse.Namespace) -> int:
    return args.bench_main(args, load(args.config))
