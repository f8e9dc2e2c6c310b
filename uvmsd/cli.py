"""The `uvmsd` command line (docs/cli.md): one sub-command per module of
:mod:`uvmsd.commands`, discovered at start-up."""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import signal
import sys
import threading

from . import commands
from .commands import DEFAULT_CONFIG  # noqa: F401  (re-exported for tests and tools)
from .errors import ConfigError, UvmsError


def _commands() -> list:
    modules = [
        importlib.import_module(f"{commands.__name__}.{info.name}")
        for info in pkgutil.iter_modules(commands.__path__)
    ]
    return sorted((m for m in modules if hasattr(m, "NAME")), key=lambda m: m.NAME)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uvmsd",
        description="Two-time-scale active damping control daemon for an underwater "
        "vehicle-manipulator system (ODIN + arm).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in _commands():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(func=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `uvmsd` console script. Problems of the user's input end it with
    one line each on stderr and exit 1, never a traceback: a config, scenario or mission
    problem as ``FILE:LINE: key: expected ..., found ...`` (ConfigError), any other error the
    daemon raises on purpose (UvmsError: drivers, telemetry) or an OS error as
    ``uvmsd: <reason>``; a bad argument is argparse's usage error (exit 2); Ctrl-C before the
    command handles signals itself exits 130."""
    try:
        args = _parser_uninterrupted().parse_args(argv)
        return _run(args)
    except KeyboardInterrupt:  # Ctrl-C before a command's own handler (e.g. while starting)
        print("uvmsd: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT


def _parser_uninterrupted() -> argparse.ArgumentParser:
    """:func:`_parser` (which imports every command and with them the native modules) with
    Ctrl-C ending the process at once: a KeyboardInterrupt raised inside a native module's import
    leaves it half-initialised, and the interpreter's exit then crashed (SIGSEGV, once in a CI
    run of tests/test_stop_group.py). Nothing is open yet, so nothing is lost."""
    if threading.current_thread() is not threading.main_thread():
        return _parser()
    previous = signal.signal(signal.SIGINT, _interrupted_while_importing)
    try:
        return _parser()
    finally:
        signal.signal(signal.SIGINT, previous)


def _interrupted_while_importing(signum: int, frame: object) -> None:
    sys.stderr.write("uvmsd: interrupted\n")
    sys.stderr.flush()
    os._exit(128 + signal.SIGINT)


def _run(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except ConfigError as exc:
        for problem in exc.problems:
            print(problem, file=sys.stderr)
        return 1
    except (UvmsError, OSError) as exc:
        print(f"uvmsd: {exc}", file=sys.stderr)
        return 1

if __name__ == "__main__":
    sys.exit(main())
