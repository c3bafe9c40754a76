"""Sweep speed-up: a 2-learner x 3-board x 10-seed logic sweep with 1 and with 2 workers.

Each repetition runs the same grid into fresh folders with 1 worker, then with 2 (local
spawn pool), and checks that both aggregate to the same metrics. The speed-up is the ratio
of the medians of the sweeps' wall times (pool start-up and aggregation included).

    .venv/bin/python scripts/bench_sweep.py [--repeats N] [--actions K] [--backend local|ray]

Prints one JSON document on stdout and a short table on stderr. The machine's load
(/proc/loadavg) is recorded before and after: other work on the cores skews the ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from minarm_mj.experiments.sweep import run_sweep
from minarm_mj.experiments.sweep_config import parse_plan


def grid(actions: int) -> dict[str, Any]:
    return {
        "seeds": 10,
        "actions": actions,
        "backend": "logic",
        "agent": [{"name": "q_learning"}, {"name": "factored"}],
        "board": [
            {"spec": "BW/WB/BW/WB", "start": [3, 0]},
            {"rows": 4, "cols": 4, "black": 8},
            {"rows": 5, "cols": 5, "black": 10},
        ],
    }


def metrics(out: Path) -> list[Any]:
    summary = json.loads((out / "summary.json").read_text())
    return [(c["id"], c["ok"], c["metrics"]) for c in summary["cells"]]


def loadavg() -> list[str]:
    return Path("/proc/loadavg").read_text().split()[:3]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="repetitions (median)")
    parser.add_argument("--actions", type=int, default=4000, help="real actions per run")
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    args = parser.parse_args(argv)
    plan = parse_plan(grid(args.actions))
    times: dict[int, list[float]] = {1: [], 2: []}
    same = True
    before = loadavg()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        for rep in range(args.repeats):
            outs = {}
            for workers in (1, 2):
                out = Path(tmp) / f"r{rep}-w{workers}"
                result = run_sweep(plan, out, backend=args.backend, workers=workers, progress=False)
                if result.failed:
                    raise SystemExit(f"{result.failed} runs failed: {result.failures[0]}")
                times[workers].append(result.wall_s)
                outs[workers] = out
                print(f"rep {rep}: {workers} worker(s) {result.wall_s:.2f} s", file=sys.stderr)
            same = same and metrics(outs[1]) == metrics(outs[2])
    t1, t2 = statistics.median(times[1]), statistics.median(times[2])
    report = {
        "grid": "2 learners (q_learning, factored) x 3 boards (4x2 config A, 4x4 8 black, "
        "5x5 10 black) x 10 seeds, logic back end",
        "runs": len(plan.cells) * len(plan.seeds),
        "actions_per_run": args.actions,
        "backend": args.backend,
        "wall_s": {"1": times[1], "2": times[2]},
        "median_s": {"1": t1, "2": t2},
        "speedup": t1 / t2,
        "target": 1.6,
        "identical_metrics": same,
        "loadavg_before": before,
        "loadavg_after": loadavg(),
    }
    print(json.dumps(report))
    print(
        f"1 worker {t1:.2f} s, 2 workers {t2:.2f} s: speed-up {t1 / t2:.2f}x "
        f"(target 1.6); identical metrics: {same}; load {before} -> {report['loadavg_after']}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
