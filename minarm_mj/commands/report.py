"""`minarm report`: learning curves, real actions to optimum and compute, as PNG and HTML."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from minarm_mj.commands.train import folder_argument
from minarm_mj.experiments.report import CURVE_METRICS, build_report

NAME = "report"
HELP = "Figures (PNG) and a self-contained HTML page from a sweep folder or any run folders."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, metavar="DIR", help="a sweep folder (or run folders)")
    parser.add_argument(
        "--out",
        type=folder_argument,
        metavar="OUT",
        help="where to write the report (default DIR/report)",
    )
    parser.add_argument(
        "--metric",
        choices=tuple(CURVE_METRICS),
        default="l_t",
        help="episode index of the learning curves (mu_20; default l_t)",
    )
    parser.add_argument("--json", action="store_true", help="print what was written as JSON")


def run(args: argparse.Namespace) -> int:
    out = args.out if args.out is not None else args.dir / "report"
    result = build_report(args.dir, out, args.metric)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"report: {result['runs']} runs ({result['failed']} failed), "
            f"{len(result['figures'])} figures; open {result['html']}",
            file=sys.stderr,
        )
    return 0
