"""The `uvmsd` command line (DESIGN.md section 4). ``print`` and exit codes live only here."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from .errors import ConfigError, UvmsError

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "odin.yaml"


def _load(path: str | None):
    from .config import load_config

    return load_config(path or DEFAULT_CONFIG)


def cmd_check_config(args: argparse.Namespace) -> int:
    """Validate a config; print every problem (exit 1) or a one-line summary (exit 0)."""
    from .config import format_summary, summary

    try:
        cfg = _load(args.file)
    except ConfigError as exc:
        for problem in exc.problems:
            print(problem, file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(summary(cfg)))
    else:
        print(format_summary(cfg))
    return 0


def cmd_model(args: argparse.Namespace) -> int:
    """Model terms of one state or a list of states as JSON."""
    from .model import build_model
    from .modelio import model_output

    cfg = _load(args.config)
    text = sys.stdin.read() if args.state == "-" else Path(args.state).read_text()
    try:
        states = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UvmsError(f"{args.state}:{exc.lineno}: not valid JSON: {exc.msg}") from exc
    out = model_output(build_model(cfg.plant), states)
    print(json.dumps(out, indent=args.indent))
    return 0


def _progress(t: float, total: float) -> None:
    print(f"\r  {t:6.1f} / {total:.1f} s simulated", end="", file=sys.stderr, flush=True)


def cmd_sim(args: argparse.Namespace) -> int:
    """One scenario in closed loop, lock-step with the simulated ODIN; a summary table."""
    from .closedloop import run
    from .scenario import load_scenario

    cfg = _load(args.config)
    scenario = load_scenario(args.scenario)
    progress = None if args.json or not sys.stderr.isatty() else _progress
    summary, _ = run(cfg, scenario, args.controller, args.duration, progress)
    if progress is not None:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        width = max(len(k) for k in summary)
        for key, value in summary.items():
            shown = f"{value:.6g}" if isinstance(value, float) else str(value)
            print(f"{key:<{width}}  {shown}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """Run a benchmark and print its figures (a table, or JSON with --json)."""
    cfg = _load(args.config)
    if args.which == "model":
        from .bench import model as bench_model

        result = bench_model.run(cfg.plant, calls=args.calls)
        if args.json:
            print(json.dumps(result))
        else:
            print(
                f"full evaluation, {result['dof']} DOF: median {result['median_us']} µs, "
                f"p99 {result['p99_us']} µs; bare Pinocchio median "
                f"{result['baseline_median_us']} µs; ratio {result['ratio']}"
            )
            print(bench_model.markdown(result))
        return 0
    if args.which == "closed-loop":
        from .bench import closed_loop

        result = closed_loop.run(cfg, Path(args.results), args.duration, progress=not args.json)
        if args.json:
            print(json.dumps(result))
        else:
            print(closed_loop.markdown(result))
        if args.readme:
            closed_loop.write_readme(Path(args.readme), closed_loop.markdown(result))
        return 0
    raise UvmsError(f"unknown benchmark {args.which!r}")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uvmsd",
        description="Two-time-scale active damping control daemon for an underwater "
        "vehicle-manipulator system (ODIN + arm).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, fn: Callable[[argparse.Namespace], int], help_: str):
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(func=fn)
        return p

    p = add("check-config", cmd_check_config, "validate a config file (exit 0) or list problems")
    p.add_argument("file", help="YAML config file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")

    p = add("model", cmd_model, "model terms (M, h, g, J, ...) of states as JSON")
    p.add_argument("-c", "--config", help=f"config file (default {DEFAULT_CONFIG.name})")
    p.add_argument(
        "--state", required=True, help='STATE.json: {"eta","nu","q","qdot"} or a list; - = stdin'
    )
    p.add_argument("--indent", type=int, default=None, help="pretty-print with this indent")

    p = add("sim", cmd_sim, "a scenario in closed loop, lock-step with the simulated ODIN")
    p.add_argument("--scenario", required=True, help="scenario name in config/scenarios or a file")
    p.add_argument(
        "--controller",
        choices=["two_time_scale", "no_damping", "fixed_base"],
        help="controller (default: the config's control.controller)",
    )
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("-c", "--config", help="config file (default: the ODIN config)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    p = add("bench", cmd_bench, "benchmarks: median and p99 against a same-run baseline")
    p.add_argument("which", choices=["model", "closed-loop"], help="which benchmark")
    p.add_argument("--results", default="results", help="closed-loop: folder for the PNG plots")
    p.add_argument("--duration", type=float, help="closed-loop: seconds per run (default: own)")
    p.add_argument("--readme", help="closed-loop: write the table into this README")
    p.add_argument("-c", "--config", help="config file (default: the ODIN config)")
    p.add_argument("--calls", type=int, default=20000, help="timed calls (model benchmark)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `uvmsd` console script."""
    args = _parser().parse_args(argv)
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
