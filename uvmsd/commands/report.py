"""`uvmsd report LOG.mcap [-o DIR]`: PNG plots and a markdown summary of a recorded run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NAME = "report"
HELP = "plots (PNG) and a markdown summary of a recorded run (MCAP, crashed files too)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap", help="one run (its rotated files)")
    parser.add_argument("-o", "--output", help="output directory (default: LOG-report beside it)")
    parser.add_argument("--json", action="store_true", help="print the summary numbers as JSON")


def main(args: argparse.Namespace) -> int:
    from ..telemetry.report import load_run, markdown, plot, summarize

    missing = [p for p in args.logs if not Path(p).is_file()]
    if missing:
        print(f"uvmsd report: no such file: {', '.join(missing)}", file=sys.stderr)
        return 1
    run = load_run(args.logs)
    if not len(run.seq):
        print("uvmsd report: no state records in the log", file=sys.stderr)
        return 1
    first = Path(sorted(args.logs)[0])
    outdir = Path(args.output) if args.output else first.with_name(first.stem + "-report")
    summary = summarize(run)
    try:
        images = plot(run, outdir)
    except ImportError:
        print("uvmsd report: plots need matplotlib (pip install 'uvmsd[plots]')", file=sys.stderr)
        images = []
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "summary.md").write_text(markdown(summary, images), encoding="utf-8")
    if args.json:
        print(json.dumps({**summary, "output": str(outdir), "images": images}))
    else:
        print(f"{summary['records']} records, {summary.get('duration_s', 0)} s -> {outdir}")
        for image in [*images, str(outdir / "summary.md")]:
            print(f"  {image}")
    return 0
