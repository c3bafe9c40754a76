"""MMC against mink, interleaved in one process (design/MMC.md cross-check rules).

Targets: the cell centres (tip resting on the cell) of the default 4x2/40 mm board and a
6x6/30 mm board, and 200 random targets inside the default board's footprint between touch
and hover height; seeds home, warm (previous answer) and random. Scores come from forward
kinematics of the returned joint angles. Also times building the full 8x8/20 mm cell table.
Prints a short table on stderr and one JSON document on stdout (also written to --out).

    .venv/bin/python scripts/bench_ik.py [--repeats 3] [--out out/bench_ik.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from ik.cell_table import HOVER_HEIGHT, build_cell_table, clear_memory_cache
from ik.crosscheck import run_interleaved, summarize
from ik.mink_solver import MinkSolver
from ik.mmc import MMCSolver
from learning.runs import write_atomic
from minarm_mj.scene import BoardLayout, build_scene

BOARDS = {"4x2@40mm": BoardLayout(4, 2, 0.04), "6x6@30mm": BoardLayout(6, 6, 0.03)}
TABLE_BOARD = BoardLayout(8, 8, 0.02)
N_FOOTPRINT = 200
CELL_TOL_MM, FOOTPRINT_TOL_MM, MAX_TILT_DEG = 0.5, 1.0, 5.0


def footprint_targets(layout: BoardLayout, tip_radius: float, rng: np.random.Generator):
    half = np.array([layout.rows, layout.cols]) * layout.pitch / 2
    xy = np.array(layout.origin) + rng.uniform(-half, half, size=(N_FOOTPRINT, 2))
    z = layout.cell_centres()[0, 2] + tip_radius + rng.uniform(0, HOVER_HEIGHT, N_FOOTPRINT)
    return np.column_stack([xy, z])


def bench_set(scene, targets, seed, tol_mm, repeats):
    """Summaries of both solvers; time medians pooled over `repeats` interleaved passes."""
    solvers = {"mmc": MMCSolver(scene.kin), "mink": MinkSolver(scene.model, scene.kin)}
    runs = [
        run_interleaved(solvers, targets, seed, np.random.default_rng(1)) for _ in range(repeats)
    ]
    out = {}
    for name in solvers:
        out[name] = summarize(scene.kin, runs[0][name], tol_mm, MAX_TILT_DEG)
        out[name]["time_ms_median"] = float(
            np.median([r.time_ms for run in runs for r in run[name]])
        )
    out["time_ratio_mmc_over_mink"] = out["mmc"]["time_ms_median"] / out["mink"]["time_ms_median"]
    return out


def bench_table(repeats: int) -> dict[str, float]:
    scene = build_scene(TABLE_BOARD, check_reach=False)
    solver = MMCSolver(scene.kin)
    times = []
    for _ in range(repeats):
        clear_memory_cache()
        t0 = time.perf_counter()
        table = build_cell_table(solver, scene.cell_centres, tip_radius=scene.tip_radius)
        times.append(time.perf_counter() - t0)
    return {
        "board": "8x8@20mm",
        "solves": 2 * table.n_cells,
        "build_s_median": float(np.median(times)),
        "build_s_all": times,
        "error_mm_max": float(table.error_mm.max()),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved passes per set")
    parser.add_argument("--out", default="out/bench_ik.json", help="JSON output file")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    rng = np.random.default_rng(2024)
    results: dict[str, object] = {
        "versions": {"python": platform.python_version(), "mujoco": mujoco.__version__},
        "note": "wall-clock timings; medians over all solves of all repeats",
        "sets": {},
    }
    sets = results["sets"]
    default = None
    for label, layout in BOARDS.items():
        scene = build_scene(layout, check_reach=False)
        default = default or scene
        centres = scene.tip_on_cells()
        for seed in ("home", "warm", "random"):
            sets[f"cells {label} seed={seed}"] = bench_set(  # type: ignore[index]
                scene, centres, seed, CELL_TOL_MM, args.repeats
            )
    targets = footprint_targets(default.layout, default.tip_radius, rng)  # type: ignore[union-attr]
    for seed in ("home", "warm", "random"):
        sets[f"footprint 200 seed={seed}"] = bench_set(  # type: ignore[index]
            default, targets, seed, FOOTPRINT_TOL_MM, args.repeats
        )
    results["cell_table"] = bench_table(max(args.repeats, 5))

    header = f"{'set':34s} {'solver':6s} {'succ%':>6s} {'err med/p95/max mm':>20s} "
    header += f"{'tilt max':>8s} {'viol':>4s} {'it med':>6s} {'ms med':>7s} {'ratio':>6s}"
    print(header, file=sys.stderr)
    for name, res in sets.items():  # type: ignore[union-attr]
        for solver in ("mmc", "mink"):
            s = res[solver]
            print(
                f"{name:34s} {solver:6s} {100 * s['success_rate']:6.1f} "
                f"{s['error_mm_median']:6.3f}/{s['error_mm_p95']:6.3f}/{s['error_mm_max']:6.3f} "
                f"{s['tilt_deg_max']:8.3f} {s['limit_violations']:4d} "
                f"{s['iterations_median']:6.0f} {s['time_ms_median']:7.3f}"
                + (f" {res['time_ratio_mmc_over_mink']:6.3f}" if solver == "mmc" else ""),
                file=sys.stderr,
            )
    t = results["cell_table"]
    print(f"cell table {t['board']}: {t['build_s_median']:.3f} s median", file=sys.stderr)  # type: ignore[index]
    text = json.dumps(results, indent=1)
    write_atomic(Path(args.out), text.encode())
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
