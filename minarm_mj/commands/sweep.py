"""`minarm sweep`: a grid of `minarm train` runs from a TOML file, on a process pool or Ray."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from minarm_mj.commands.train import folder_argument
from minarm_mj.experiments.sweep import result_json, run_sweep
from minarm_mj.experiments.sweep_config import load_plan

NAME = "sweep"
HELP = "Run a grid of train runs (learners x boards x settings x seeds) and aggregate them."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "config",
        type=Path,
        metavar="CONFIG.toml",
        help="the grid (see minarm_mj/experiments/sweep_config.py)",
    )
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a spawn process pool on this machine; ray: Ray tasks (default: local)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        metavar="N",
        help="parallel runs (local pool size, or CPUs of a local Ray instance; default: all cores)",
    )
    parser.add_argument(
        "--out",
        type=folder_argument,
        default=Path("out/sweep"),
        metavar="DIR",
        help="sweep folder (default out/sweep)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="go on in DIR: finished runs are skipped"
    )
    parser.add_argument(
        "--address",
        metavar="ADDR",
        help="an existing Ray cluster (with --backend ray), e.g. ray://head:10001 or auto",
    )
    parser.add_argument(
        "--json", action="store_true", help="print the run counts as one JSON object"
    )


def run(args: argparse.Namespace) -> int:
    plan = load_plan(args.config)
    try:
        result = run_sweep(
            plan,
            args.out,
            backend=args.backend,
            workers=args.workers,
            resume=args.resume,
            address=args.address,
        )
    except KeyboardInterrupt:
        print(
            f"minarm sweep: interrupted; go on with: minarm sweep {args.config} "
            f"--out {args.out} --resume",
            file=sys.stderr,
        )
        return 130
    if args.json:
        print(result_json(result, args.out))
    print(
        f"sweep: {result.runs} runs, {result.skipped} skipped, {result.completed} completed, "
        f"{result.failed} failed in {result.wall_s:.1f} s; results in {args.out}/summary.json",
        file=sys.stderr,
    )
    for failure in result.failures[:5]:
        print(f"  failed {failure['run']}: {failure['error']}", file=sys.stderr)
    return 1 if result.failed else 0
