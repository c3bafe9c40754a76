"""Sweep results: one row per run from its folder, and median / IQR per grid cell.

Everything here is read back from the run folders, so the numbers do not depend on which
back end ran them or in what order: local and Ray sweeps of the same seeds aggregate to the
same `metrics`. Wall-clock figures (compute per real action, wall time) are kept apart
under `timing`; they are the only fields that differ between two identical sweeps.

Censoring: a run that never reached the optimum has first_optimal = +inf (beyond its K real
actions) and a greedy path that does not finish has return -inf; quantiles are taken with
them, and a quantile that lands on an infinite value is null ("not within the cap").
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from learning.runs import CONFIG, SUMMARY, RunFolderError, read_json, write_atomic, write_json
from learning.training import close_to
from minarm_mj.experiments.sweep_config import SweepPlan, run_dir

ERROR, LOG = "error.json", "train.log"
RESULTS_CSV, SUMMARY_JSON = "results.csv", "summary.json"
METRICS = ("first_optimal", "final_greedy_return", "final_optimal", "fraction_optimal")
TIMINGS = ("compute_ms_per_action", "wall_s")
CSV_FIELDS = (
    "cell",
    "seed",
    "status",
    "agent",
    "backend",
    "rows",
    "cols",
    "n_black",
    "board",
    "start",
    "random_starts",
    "actions",
    "params",
    "cost",
    "slip",
    "real_actions",
    "episodes",
    *METRICS,
    "optimal_return",
    *TIMINGS,
    "error",
)


@dataclass(frozen=True)
class RunRow:
    """What one run folder says; metric values are None where the run did not track them."""

    cell: str
    seed: int
    status: str  # ok, failed, missing
    values: dict[str, Any]

    def csv_row(self) -> list[str]:
        def text(v: Any) -> str:
            if v is None:
                return ""
            if isinstance(v, float):
                return repr(v)
            if isinstance(v, list | dict):
                return json.dumps(v, sort_keys=True)
            return str(v)

        data = {"cell": self.cell, "seed": self.seed, "status": self.status, **self.values}
        return [text(data.get(k)) for k in CSV_FIELDS]


def read_run(folder: Path, cell: str, seed: int) -> RunRow:
    """One row from a run folder: finished, failed (error.json) or missing (unfinished)."""
    if (folder / SUMMARY).is_file():
        try:
            summary, config = read_json(folder / SUMMARY), read_json(folder / CONFIG)
        except RunFolderError as exc:
            return RunRow(cell, seed, "failed", {"error": str(exc)})
        if not summary.get("interrupted"):
            return RunRow(cell, seed, "ok", run_values(summary, config))
    if (folder / ERROR).is_file():
        try:
            error = str(read_json(folder / ERROR).get("error", "unknown error"))
        except RunFolderError as exc:
            error = str(exc)
        return RunRow(cell, seed, "failed", {"error": error})
    return RunRow(cell, seed, "missing", {})


def run_values(summary: dict[str, Any], config: dict[str, Any]) -> dict[str, Any]:
    optimum = summary.get("optimal_return")
    greedy = summary.get("greedy_return")
    final_optimal = None
    if optimum is not None:
        final_optimal = greedy is not None and close_to(greedy, optimum)
    board = str(config.get("board", ""))
    return {
        "agent": config.get("agent"),
        "backend": config.get("backend"),
        "rows": config.get("rows"),
        "cols": config.get("cols"),
        "n_black": board.upper().count("B") if not config.get("random_starts") else None,
        "board": board,
        "start": config.get("start"),
        "random_starts": bool(config.get("random_starts")),
        "actions": config.get("actions"),
        "params": config.get("agent_params"),
        "cost": config.get("cost", "eq9"),
        "slip": config.get("slip", 0.0),
        "real_actions": summary.get("real_actions"),
        "episodes": summary.get("episodes"),
        # tracked only with a start to score from; None there means "not within K"
        "first_optimal": summary.get("first_optimal") if optimum is not None else None,
        "final_greedy_return": greedy,
        "final_optimal": final_optimal,
        "fraction_optimal": summary.get("fraction_optimal"),
        "optimal_return": optimum,
        "compute_ms_per_action": summary.get("compute_ms_per_action"),
        "wall_s": summary.get("wall_s"),
    }


# --- statistics --------------------------------------------------------------------------


def quantile(sorted_values: Sequence[float], p: float) -> float:
    """Linear interpolation between order statistics (numpy's default), infinity-safe."""
    h = (len(sorted_values) - 1) * p
    lo, hi = math.floor(h), math.ceil(h)
    a, b = sorted_values[lo], sorted_values[hi]
    if lo == hi or a == b:
        return a
    if math.isinf(a):  # interpolating towards an infinity: the quantile is not finite
        return a
    if math.isinf(b):
        return b
    return a + (b - a) * (h - lo)


def stats(values: Iterable[float]) -> dict[str, Any] | None:
    """Median and IQR (q1, q3) with n and how many are finite; None without values."""
    xs = sorted(float(v) for v in values)
    if not xs:
        return None

    def finite(x: float) -> float | None:
        return x if math.isfinite(x) else None

    return {
        "n": len(xs),
        "finite": sum(math.isfinite(x) for x in xs),
        "median": finite(quantile(xs, 0.5)),
        "q1": finite(quantile(xs, 0.25)),
        "q3": finite(quantile(xs, 0.75)),
    }


def metric_values(rows: Iterable[RunRow], metric: str) -> list[float]:
    """A metric's values over finished runs, censored ones as +-inf (see module docstring)."""
    out: list[float] = []
    for row in rows:
        if row.status != "ok":
            continue
        v = row.values
        tracked = v.get("optimal_return") is not None
        if metric == "first_optimal":
            if tracked:
                out.append(math.inf if v["first_optimal"] is None else v["first_optimal"])
        elif metric == "final_greedy_return":
            if tracked:
                g = v["final_greedy_return"]
                out.append(-math.inf if g is None else g)
        elif metric == "final_optimal":
            if tracked:
                out.append(float(v["final_optimal"]))
        elif v.get(metric) is not None:
            out.append(float(v[metric]))
    return out


def cell_summary(rows: Sequence[RunRow]) -> dict[str, Any]:
    return {
        "runs": len(rows),
        "ok": sum(r.status == "ok" for r in rows),
        "failed": sum(r.status == "failed" for r in rows),
        "missing": sum(r.status == "missing" for r in rows),
        "metrics": {m: stats(metric_values(rows, m)) for m in METRICS},
        "timing": {t: stats(metric_values(rows, t)) for t in TIMINGS},
    }


# --- a whole sweep -----------------------------------------------------------------------


def collect(plan: SweepPlan, out: Path) -> list[RunRow]:
    return [
        read_run(run_dir(out, cell.id, seed), cell.id, seed)
        for cell in plan.cells
        for seed in plan.seeds
    ]


def aggregate(plan: SweepPlan, rows: Sequence[RunRow]) -> dict[str, Any]:
    by_cell: dict[str, list[RunRow]] = {c.id: [] for c in plan.cells}
    for row in rows:
        by_cell[row.cell].append(row)
    cells = [
        {"id": c.id, "label": c.label, **c.key(), **cell_summary(by_cell[c.id])} for c in plan.cells
    ]
    failures = [
        {"cell": r.cell, "seed": r.seed, "error": r.values.get("error", "")}
        for r in rows
        if r.status == "failed"
    ]
    return {
        "seeds": list(plan.seeds),
        "runs": len(rows),
        "ok": sum(r.status == "ok" for r in rows),
        "failed": len(failures),
        "cells": cells,
        "failures": failures,
        "notes": "metrics: median and IQR over seeds, deterministic; timing: wall clock; "
        "null quantiles lie beyond the run's real actions (not reached)",
    }


def csv_text(rows: Iterable[RunRow]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_FIELDS)
    for row in rows:
        writer.writerow(row.csv_row())
    return buf.getvalue()


def aggregate_sweep(plan: SweepPlan, out: Path) -> dict[str, Any]:
    """Write results.csv (one row per run) and summary.json (per cell), atomically."""
    rows = collect(plan, out)
    summary = aggregate(plan, rows)
    write_atomic(out / RESULTS_CSV, csv_text(rows).encode())
    write_json(out / SUMMARY_JSON, summary)
    return summary
