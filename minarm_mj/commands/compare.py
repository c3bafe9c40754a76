"""`minarm compare LOG_A LOG_B`: are two replay logs the same replay (hw_bridge.compare)?

Exit 0: equal; 1: different (the differences are listed); 2: a log that cannot be read.
Re-issued steps (a pose sent again after a cold reset) are listed either way.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from hw_bridge.compare import compare_logs
from hw_bridge.replay import read_log
from minarm_mj.cli import UsageError

NAME = "compare"
HELP = "Compare two replay logs: same cells and joint targets, final poses within tolerance."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log_a", type=Path, metavar="LOG_A", help="replay log (JSONL)")
    parser.add_argument("log_b", type=Path, metavar="LOG_B", help="replay log (JSONL)")
    parser.add_argument(
        "--tolerance-rad",
        type=float,
        default=None,
        metavar="X",
        help="largest joint difference of the final measured poses (default: one encoder "
        "tick of the coarser log, at least 2*pi/4096)",
    )
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")


def run(args: argparse.Namespace) -> int:
    if args.tolerance_rad is not None and not (
        math.isfinite(args.tolerance_rad) and args.tolerance_rad >= 0
    ):
        raise UsageError(f"--tolerance-rad must be >= 0, got {args.tolerance_rad}")
    a, b = read_log(args.log_a), read_log(args.log_b)
    result = compare_logs(a, b, args.tolerance_rad)
    doc = {
        **result.as_dict(),
        "truncated": {"a": a.truncated, "b": b.truncated},
        "bridges": {"a": a.header.get("bridge"), "b": b.header.get("bridge")},
    }
    if args.json:
        print(json.dumps(doc))
    else:
        verdict = "equal" if result.equal else f"DIFFERENT ({len(result.differences)})"
        err = "n/a" if result.final_error_rad is None else f"{result.final_error_rad:.3g} rad"
        lines = [
            f"{verdict}: {result.steps} steps, final pose difference {err}",
            *(f"  - {d}" for d in result.differences),
            f"re-issued steps: A {result.reissued['a']}, B {result.reissued['b']}",
            *(f"note: {n}" for n in result.notes),
        ]
        lines += [
            f"note: log {k.upper()} had a truncated last line"
            for k, t in doc["truncated"].items()
            if t
        ]
        print("\n".join(lines), file=sys.stderr)
    return 0 if result.equal else 1
