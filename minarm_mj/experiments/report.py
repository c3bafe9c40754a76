"""`minarm report`: figures and a self-contained HTML page from a folder of train runs.

Any folder holding run folders will do (a sweep's DIR, or hand-made runs): every folder
with config.json and summary.json counts, and failed sweep runs (error.json) are listed.
Runs are grouped by learner (agent name plus the hyper-parameters it was given away from
its defaults, and the back end when it is not the logic board) and by board (size, number
of black cells or random starts). The statistics are `minarm_mj.experiments.results`' own, so the
tables agree with the sweep's summary.json. The HTML page embeds the PNGs as data URIs and
needs nothing else.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from learning.agents import UnknownAgentError, agent_class
from learning.metrics import moving_average
from learning.plots import WINDOW, pyplot, save_figure
from learning.runs import (
    CONFIG,
    EPISODES,
    SUMMARY,
    RunFolderError,
    read_episodes,
    read_json,
    write_atomic,
)
from minarm_mj.experiments.results import ERROR, RunRow, metric_values, read_run, stats

CURVE_METRICS = {"l_t": "l_t (mu_20)", "n_s": "n_s (mu_20)", "ret": "return (mu_20)"}
GRID_POINTS = 101
HTML = "report.html"


@dataclass(frozen=True)
class Run:
    folder: Path
    learner: str
    board: str
    board_order: tuple[int, int]  # (cells, black cells or -1) to sort boards by size
    row: RunRow


def learner_label(config: dict[str, Any]) -> str:
    name = str(config.get("agent", "?"))
    params = config.get("agent_params") or {}
    try:
        defaults = agent_class(name).defaults
    except UnknownAgentError:
        defaults = {}
    changed = "".join(f" {k}={v}" for k, v in sorted(params.items()) if defaults.get(k) != v)
    backend = config.get("backend", "logic")
    return f"{name}{changed}" + ("" if backend == "logic" else f" [{backend}]")


def board_label(config: dict[str, Any]) -> tuple[str, tuple[int, int]]:
    rows, cols = int(config.get("rows", 0)), int(config.get("cols", 0))
    if config.get("random_starts"):
        return f"{rows}x{cols} random starts", (rows * cols, -1)
    black = str(config.get("board", "")).upper().count("B")
    return f"{rows}x{cols}, {black} black", (rows * cols, black)


def discover(root: Path) -> tuple[list[Run], list[dict[str, str]]]:
    """Finished runs under root, and the failed or unreadable ones (folder, error).

    Runs of one learner with different K are not one sample: the label then carries K.
    """
    runs: list[Run] = []
    failed = []
    for summary in sorted(root.rglob(SUMMARY)):
        folder = summary.parent
        if not (folder / CONFIG).is_file():
            continue  # e.g. a sweep's own summary.json
        name = str(folder.relative_to(root))
        try:
            config = read_json(folder / CONFIG)
            seed = int(config.get("seed", 0))
            board, order = board_label(config)
            learner = learner_label(config)
        except (RunFolderError, TypeError, ValueError, AttributeError) as exc:
            failed.append({"run": name, "error": f"unreadable run folder: {exc}"})
            continue
        row = read_run(folder, name, seed)
        if row.status == "missing":  # stopped by a signal before its K real actions
            failed.append({"run": name, "error": "interrupted before its last real action"})
            continue
        runs.append(Run(folder, learner, board, order, row))
    if len({r.row.values.get("actions") for r in runs}) > 1:
        runs = [replace(r, learner=f"{r.learner} K={r.row.values.get('actions')}") for r in runs]
    for error in sorted(root.rglob(ERROR)):
        if not (error.parent / SUMMARY).exists():
            row = read_run(error.parent, "", 0)
            failed.append(
                {"run": str(error.parent.relative_to(root)), "error": row.values["error"]}
            )
    return runs, failed


def mu20_on_grid(folder: Path, metric: str, grid: np.ndarray) -> np.ndarray:
    """mu_20 of an episode index at each real-action count (NaN before the first episode)."""
    records = [r for r in read_episodes(folder / EPISODES) if r.complete]
    if not records:
        return np.full(len(grid), np.nan)
    ends = np.array([r.real_actions for r in records])
    mu = moving_average([getattr(r, metric) for r in records], WINDOW)
    i = np.searchsorted(ends, grid, side="right") - 1
    return np.where(i >= 0, mu[np.maximum(i, 0)], np.nan)


def _learners(runs: Sequence[Run]) -> list[str]:
    return sorted({r.learner for r in runs})


def _boards(runs: Sequence[Run]) -> list[str]:
    order = {r.board: r.board_order for r in runs}
    return sorted(order, key=lambda b: (order[b], b))


def curves_figure(runs: Sequence[Run], board: str, metric: str) -> Any:
    """Median mu_20 over seeds with its IQR band, one line per learner."""
    plt = pyplot()
    group = [r for r in runs if r.board == board]
    top = max(int(r.row.values.get("real_actions") or 0) for r in group)
    grid = np.linspace(0, max(top, 1), GRID_POINTS)
    fig, ax = plt.subplots(figsize=(7, 4))
    for learner in _learners(group):
        curves = np.array(
            [mu20_on_grid(r.folder, metric, grid) for r in group if r.learner == learner]
        )
        ok = ~np.all(np.isnan(curves), axis=0)
        if not ok.any():
            continue
        q1, med, q3 = np.nanpercentile(curves[:, ok], [25, 50, 75], axis=0)
        (line,) = ax.plot(grid[ok], med, lw=1.6, label=f"{learner} (n={len(curves)})")
        ax.fill_between(grid[ok], q1, q3, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("real actions")
    ax.set_ylabel(CURVE_METRICS[metric])
    ax.set_title(f"{board}: median and IQR over seeds")
    ax.legend(fontsize=8)
    return fig


def _by_board_figure(runs: Sequence[Run], metric: str, ylabel: str, title: str) -> Any:
    """Median with IQR whiskers per learner at each board; log scale.

    A quartile beyond the runs' real actions (not reached) is drawn at that cap, the median
    then as an open triangle, so a learner that never got there is seen, not left out.
    """
    plt = pyplot()
    boards, learners = _boards(runs), _learners(runs)
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(boards) + 3), 4))
    width = 0.8 / max(len(learners), 1)
    lowest = np.inf
    for k, learner in enumerate(learners):
        points: dict[bool, list[tuple[float, float, float, float]]] = {True: [], False: []}
        for i, board in enumerate(boards):
            group = [r.row for r in runs if r.board == board and r.learner == learner]
            s = stats(metric_values(group, metric))
            if s is None:
                continue
            cap = max(float(r.values.get("real_actions") or 0) for r in group)
            q1, med, q3 = (cap if s[q] is None else s[q] for q in ("q1", "median", "q3"))
            points[s["median"] is not None].append((i - 0.4 + width * (k + 0.5), med, q1, q3))
        for reached, marker, label in (
            (True, "o", learner),
            (False, "^", f"{learner}: median not reached (drawn at the cap)"),
        ):
            if points[reached]:
                x, med, q1, q3 = np.array(points[reached]).T
                lowest = min(lowest, q1.min())
                ax.errorbar(
                    x,
                    med,
                    yerr=[med - q1, q3 - med],
                    fmt=marker,
                    color=f"C{k}",
                    mfc=f"C{k}" if reached else "none",
                    capsize=3,
                    label=label,
                )
    ax.set_xticks(range(len(boards)), boards, rotation=15, fontsize=8)
    ax.set_xlim(-0.5, len(boards) - 0.5)
    if lowest > 0:
        ax.set_yscale("log")
    else:  # optimal from the first real action on: 0 has no place on a log axis
        ax.set_yscale("symlog", linthresh=1)
        ax.set_ylim(bottom=0)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if learners:
        ax.legend(fontsize=8)
    return fig


def _fmt(s: dict[str, Any] | None, digits: int = 0) -> str:
    if s is None:
        return "-"

    def num(x: float | None) -> str:
        return "beyond K" if x is None else f"{x:.{digits}f}"

    return f"{num(s['median'])} [{num(s['q1'])}, {num(s['q3'])}]"


def table_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    out = []
    for board in _boards(runs):
        for learner in _learners(runs):
            group = [r.row for r in runs if r.board == board and r.learner == learner]
            if not group:
                continue
            first = stats(metric_values(group, "first_optimal"))
            final = metric_values(group, "final_optimal")
            frac = stats(metric_values(group, "fraction_optimal"))
            out.append(
                {
                    "board": board,
                    "learner": learner,
                    "runs": len(group),
                    "first_optimal": _fmt(first),
                    "reached": "-" if first is None else f"{first['finite']}/{first['n']}",
                    "final_optimal": "-" if not final else f"{np.mean(final):.2f}",
                    "fraction_optimal": _fmt(frac, 3),
                    "compute_ms": _fmt(stats(metric_values(group, "compute_ms_per_action")), 4),
                }
            )
    return out


TABLE_HEAD = {
    "board": "board",
    "learner": "learner",
    "runs": "runs",
    "first_optimal": "real actions to optimum: median [IQR]",
    "reached": "reached",
    "final_optimal": "greedy optimal at end",
    "fraction_optimal": "fraction of starts optimal",
    "compute_ms": "compute ms per real action",
}


def _table(rows: Sequence[dict[str, Any]], head: dict[str, str]) -> str:
    cells = "".join(f"<th>{html.escape(v)}</th>" for v in head.values())
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(r[k]))}</td>" for k in head) + "</tr>" for r in rows
    )
    return f"<table><tr>{cells}</tr>{body}</table>"


def page(title: str, tables: str, images: Sequence[tuple[str, bytes]]) -> str:
    figures = "".join(
        f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,'
        f'{base64.b64encode(data).decode()}"><figcaption>{html.escape(name)}</figcaption></figure>'
        for name, data in images
    )
    style = (
        "body{font-family:sans-serif;margin:2em;max-width:70em}"
        "table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #999;padding:.25em .5em;font-size:90%}"
        "th{background:#eee}img{max-width:100%}figure{margin:1em 0}"
    )
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
        f"</title><style>{style}</style></head><body><h1>{html.escape(title)}</h1>"
        f"{tables}<h2>Figures</h2>{figures}</body></html>\n"
    )


def build_report(root: Path, out: Path, metric: str = "l_t") -> dict[str, Any]:
    """Write the PNGs and report.html into `out`; what was written."""
    if metric not in CURVE_METRICS:
        raise ValueError(f"metric must be one of {', '.join(CURVE_METRICS)}, got {metric!r}")
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise ValueError(f"{root}: not a folder")
    runs, failed = discover(root)
    if not runs:
        raise ValueError(f"{root}: holds no finished run folder (config.json + summary.json)")
    names: list[str] = []
    for i, board in enumerate(_boards(runs)):
        name = f"curves_{i:02d}_{_slug(board)}.png"
        save_figure(curves_figure(runs, board, metric), out / name)
        names.append(name)
    tracked = [r for r in runs if r.row.values.get("optimal_return") is not None]
    if tracked:
        fig = _by_board_figure(
            tracked,
            "first_optimal",
            "real actions to optimum",
            "Real actions until the greedy path is optimal (median, IQR)",
        )
        save_figure(fig, out / "real_actions_to_optimum.png")
        names.append("real_actions_to_optimum.png")
    fig = _by_board_figure(
        runs, "compute_ms_per_action", "ms per real action", "Compute per real action"
    )
    save_figure(fig, out / "compute_per_action.png")
    names.append("compute_per_action.png")
    rows = table_rows(runs)
    tables = "<h2>Learners by board</h2>" + _table(rows, TABLE_HEAD)
    tables += (
        "<p>IQR = [25th, 75th percentile] over seeds; 'beyond K' = not reached within the "
        "run's real actions. Compute times are wall-clock and depend on the machine's load.</p>"
    )
    if failed:
        tables += f"<h2>Failed runs ({len(failed)})</h2>" + _table(
            failed, {"run": "run", "error": "error"}
        )
    images = [(n, (out / n).read_bytes()) for n in names]
    text = page(f"minarm report: {root.name or root}", tables, images)
    write_atomic(out / HTML, text.encode())
    return {
        "html": str(out / HTML),
        "figures": [str(out / n) for n in names],
        "runs": len(runs),
        "failed": len(failed),
        "table": rows,
    }


def _slug(text: str) -> str:
    slug = "".join(ch if ch.isalnum() else "_" for ch in text)
    while "__" in slug:
        slug = slug.replace("__", "_")
    return slug.strip("_")[:40] or "board"
