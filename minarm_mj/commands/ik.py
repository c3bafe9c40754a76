"""`minarm ik`: solve inverse kinematics for cell centres or targets from a CSV file."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from ik.crosscheck import SEED_MODES, solve_all
from ik.mink_solver import MinkConfig, MinkSolver
from ik.mmc import MMCConfig, MMCSolver
from minarm_mj.board_options import add_board_arguments, layout_from_args
from minarm_mj.cli import UsageError
from minarm_mj.scene import build_scene

NAME = "ik"
HELP = "Solve IK (MMC or mink) for every cell centre or the x,y,z targets of a CSV file."
EXIT_UNREACHABLE = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--solver", choices=("mmc", "mink"), default="mmc", help="IK solver")
    parser.add_argument(
        "--targets", metavar="FILE.csv", help="CSV with header x,y,z (world metres)"
    )
    pointer = parser.add_mutually_exclusive_group()
    pointer.add_argument(
        "--pointer-down",
        dest="pointer_down",
        action="store_true",
        default=True,
        help="keep the pointer vertical (default)",
    )
    pointer.add_argument(
        "--pointer-free", dest="pointer_down", action="store_false", help="let the pointer tilt"
    )
    parser.add_argument(
        "--seed",
        choices=SEED_MODES,
        default="home",
        help="start from home, the previous solution (warm) or a random pose",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON list")
    add_board_arguments(parser)


def read_targets(path: str) -> np.ndarray:
    """Targets from a CSV with header x,y,z; any malformed line is a one-line error."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"cannot read {path}: not a UTF-8 text file") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or [h.strip().lower() for h in rows[0]] != ["x", "y", "z"]:
        raise UsageError(f"{path}: first line must be the header x,y,z")
    targets = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            values = [float(c) for c in row]
        except ValueError:
            raise UsageError(f"{path}:{line}: expected three numbers, got {row}") from None
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise UsageError(f"{path}:{line}: expected three finite numbers, got {row}")
        targets.append(values)
    if not targets:
        raise UsageError(f"{path}: no targets")
    return np.array(targets)


def run(args: argparse.Namespace) -> int:
    layout = layout_from_args(args)
    targets = read_targets(args.targets) if args.targets else None
    scene = build_scene(layout, check_reach=False)
    if targets is None:
        targets = scene.tip_on_cells()
    if args.solver == "mmc":
        solver = MMCSolver(scene.kin, MMCConfig(pointer="hard" if args.pointer_down else "free"))
    else:
        solver = MinkSolver(scene.model, scene.kin, MinkConfig(pointer_down=args.pointer_down))
    results = solve_all(solver, targets, args.seed, np.random.default_rng(0))
    docs = [r.to_json(t) for r, t in zip(results, targets, strict=True)]
    if args.json:
        print(json.dumps(docs))
    else:
        for d in docs:
            print(
                f"{np.round(d['target'], 4)}: converged={d['converged']} "
                f"error={d['error_mm']:.3f} mm tilt={d['tilt_deg']:.2f} deg "
                f"iterations={d['iterations']} {d['time_ms']:.2f} ms"
            )
    missed = sum(not r.converged for r in results)
    if missed:
        print(f"{missed} of {len(results)} targets unreachable", file=sys.stderr)
        return EXIT_UNREACHABLE
    return 0
