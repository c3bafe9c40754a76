"""Benchmark the structure-discovering learner on the task variants: issue 11's acceptance.

Every line runs over the same seeds (>= 20) and reports medians. "Optimal from K" means: the
greedy path (greedy policy, when moves slip) was optimal after K real actions and stayed so
to the end of the run, scored after every change of the learner's model; a run that ends
non-optimal counts as never (null, and as infinite in the median).

- eq9_config_a: protocol (a) on config A, eq. 9 costs. Target <= 20, moonshot <= 8.
- eq9_4x2_all_starts: protocol (b), all 1016 start states of 4 x 2 optimal. Target <= 30.
- random_table_4x2_all_starts: a position-dependent table drawn per seed (uniform in
  [1, 10)), protocol (b). Target <= 400; the best tabular learner, on the same tables and
  seeds, must need >= 10^4 (first grid point where all 1016 are optimal; grid in the JSON;
  first, not held: the favourable reading for the baseline).
- arm_time_4x2_all_starts / arm_time_5x5_10_black: `--cost arm-time` (minarm_mj.arm_time)
  on 4 x 2 (protocol b) and on 5 x 5 with 10 black cells and a start placed per seed
  (protocol a). Targets <= 400 and <= 1500.
- slip_0.05_config_a: slip 0.05, protocol (a), scored on the stochastic task (exact
  expected return of the greedy policy against value iteration on the true model). <= 150.
- unchanged: `factored` and `predictive` with their old settings, protocols (a) and (b)
  exactly as scripts/reproduce_paper.py runs them; with --baseline PAPER_JSON (that
  script's output from before this learner existed) every figure is compared.
Also, for context: `factored` on the same random tables and arm-time task.

Prints one JSON document on stdout (and OUT/structure.json), a table on stderr, and
OUT/structure.png: real actions to the optimum per line and seed.

    .venv/bin/python scripts/bench_structure.py [--seeds N] [--baseline paper.json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import reproduce_paper  # scripts/ is on sys.path when this script runs

from learning.agents import make_agent
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, State
from learning.environment import LogicBoard
from learning.runs import write_json
from learning.task import Task, random_cost_table, scaled_to_eq9
from learning.training import Trainer, fraction_optimal

CONFIG_A = Board.from_spec(CONFIG_A_SPEC)
START_A = CONFIG_A.reset(CONFIG_A.index(*CONFIG_A_START))
BOARD_4X2 = Board(4, 2)
TABULAR = ("sarsa", "sarsa_lambda", "q_learning", "dyna_q", "predictive")
TABULAR_GRID = (1000, 100_000, 10_000)  # check every 1000 real actions to 1e5, then 1e4
FACTORED_AT = (300, 1000)  # context: where `factored` stands on position-dependent costs


def held_from(flips: list[int]) -> int | None:
    """The real action from which a flip record stays optimal to the end, if it does."""
    return flips[-1] if len(flips) % 2 == 1 else None


def run_a(name: str, board: Board, task: Task, start: State, seed: int, actions: int) -> dict:
    """Protocol (a): the trainer scores the greedy path (policy) after every change."""
    agent = make_agent(name, board, seed)
    env = LogicBoard(board, task=task, seed=seed)
    trainer = Trainer(env, agent, start=start, seed=seed, check_start=start)
    trainer.run(actions)
    out = {
        "first_optimal": trainer.first_optimal,
        "optimal_from": held_from(trainer.loop.flips),
        "compute_ms_per_action": 1e3 * trainer.loop.compute_s / actions,
    }
    if hasattr(agent, "hypotheses"):
        out["hypotheses"] = agent.hypotheses()
    return out


def run_b(name: str, task: Task, seed: int, actions: int) -> dict:
    """Protocol (b), scoring all start states after every change of the learner's model."""
    board = task.board
    agent = make_agent(name, board, seed)
    trainer = Trainer(LogicBoard(board, task=task, seed=seed), agent, start=None, seed=seed)
    flips: list[int] = []
    last_version, all_optimal = None, False
    for k in range(0, actions + 1):
        if k:
            trainer.run(k)
        if agent.version != last_version:
            last_version = agent.version
            now = fraction_optimal(agent, board, task.v_b, task) == 1.0
            if now != all_optimal:
                flips.append(k)
                all_optimal = now
    out = {
        "first_all_optimal": flips[0] if flips else None,
        "all_optimal_from": held_from(flips),
        "fraction_at_end": fraction_optimal(agent, board, task.v_b, task),
    }
    if hasattr(agent, "hypotheses"):
        out["hypotheses"] = agent.hypotheses()
    return out


def run_at(name: str, task: Task, seed: int, ks: tuple[int, ...]) -> dict:
    """Protocol (b) scored at the real-action counts `ks` only: `factored` changes its model
    on nearly every real action of a position-dependent task, and scoring it after each
    would cost 1016 plans apiece."""
    board = task.board
    agent = make_agent(name, board, seed)
    trainer = Trainer(LogicBoard(board, task=task, seed=seed), agent, start=None, seed=seed)
    fraction_at = {}
    for k in ks:
        trainer.run(k)
        fraction_at[k] = fraction_optimal(agent, board, task.v_b, task)
    return {"fraction_at": fraction_at}


def run_tabular_b(name: str, task: Task, seed: int, cap: int) -> dict:
    """First grid point at which a tabular learner has all start states optimal."""
    board = task.board
    agent = make_agent(name, board, seed)
    trainer = Trainer(LogicBoard(board, task=task, seed=seed), agent, start=None, seed=seed)
    fine, switch, coarse = TABULAR_GRID
    k = 0
    t0 = time.perf_counter()
    fraction = 0.0
    while k < cap:
        k += fine if k < switch else coarse
        trainer.run(k)
        fraction = fraction_optimal(agent, board, task.v_b, task)
        if fraction == 1.0:
            return {"first_all_optimal": k, "wall_s": time.perf_counter() - t0}
    return {
        "first_all_optimal": None,
        "fraction_at_cap": fraction,
        "cap": cap,
        "wall_s": time.perf_counter() - t0,
    }


def job(spec: tuple) -> tuple[str, str, int, dict]:
    """One run: (line, learner, seed, result)."""
    line, name, seed, *rest = spec
    if line == "eq9_config_a":
        result = run_a(name, CONFIG_A, Task.make(CONFIG_A), START_A, seed, rest[0])
    elif line == "eq9_4x2_all_starts":
        result = run_b(name, Task.make(BOARD_4X2), seed, rest[0])
    elif line in ("random_table_4x2_all_starts", "arm_time_4x2_all_starts"):
        if line == "arm_time_4x2_all_starts":
            task = Task.make(BOARD_4X2, cost=rest.pop(0), cost_source="arm-time")
        else:
            task = Task.make(
                BOARD_4X2, cost=random_cost_table(BOARD_4X2, np.random.default_rng(seed))
            )
        if name in TABULAR:
            result = run_tabular_b(name, task, seed, rest[0])
        elif name == "factored":
            result = run_at(name, task, seed, FACTORED_AT)
        else:
            result = run_b(name, task, seed, rest[0])
    elif line == "arm_time_5x5_10_black":
        table, actions = rest
        board, start = reproduce_paper.board_5x5(seed)
        task = Task.make(board, cost=table, cost_source="arm-time")
        result = run_a(name, board, task, start, seed, actions)
        result["start_or_black_on_cell"] = sorted([start.position, *board.black_cells()])
    elif line == "slip_0.05_config_a":
        result = run_a(name, CONFIG_A, Task.make(CONFIG_A, slip=0.05), START_A, seed, rest[0])
    else:
        raise ValueError(f"unknown line {line}")
    return line, name, seed, result


def median_of(values: list[int | None]) -> float | None:
    """Median with None as infinity; None when the median itself is infinite."""
    med = float(np.median([math.inf if v is None else v for v in values]))
    return None if math.isinf(med) else med


def summary(values: list[int | None], target: float, moonshot: float | None = None) -> dict:
    med = median_of(values)
    out: dict[str, Any] = {
        "target": target,
        "median": med,
        "max": None if None in values else max(values),  # type: ignore[type-var]
        "never": sum(v is None for v in values),
        "values": values,
        "pass": med is not None and med <= target,
    }
    if moonshot is not None:
        out["moonshot"] = moonshot
        out["moonshot_pass"] = med is not None and med <= moonshot
    return out


def arm_time_tables(log: Any) -> dict[str, np.ndarray]:
    from minarm_mj.arm_time import move_times
    from minarm_mj.scene import BoardLayout, build_scene

    tables = {}
    for rows, cols in ((4, 2), (5, 5)):
        t0 = time.perf_counter()
        times = move_times(build_scene(BoardLayout(rows, cols)))
        tables[f"{rows}x{cols}"] = scaled_to_eq9(times, Board(rows, cols))
        log(f"arm-time table {rows}x{cols}: {time.perf_counter() - t0:.1f} s of simulation")
    return tables


def compare(old: Any, new: Any, path: str = "") -> list[str]:
    """Paths where two JSON figures differ (floats to 1e-9 relative)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            if key not in old or key not in new:
                out.append(f"{path}/{key} (only in {'new' if key in new else 'old'})")
            else:
                out += compare(old[key], new[key], f"{path}/{key}")
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [
            d
            for i, (a, b) in enumerate(zip(old, new, strict=True))
            for d in compare(a, b, f"{path}[{i}]")
        ]
    if isinstance(old, float | int) and isinstance(new, float | int) and not isinstance(old, bool):
        same = math.isclose(old, new, rel_tol=1e-9, abs_tol=1e-12)
        return [] if same else [f"{path}: {old} -> {new}"]
    return [] if old == new else [f"{path}: {old} -> {new}"]


UNCHANGED_KEYS = (
    "first_optimal",
    "first_stable_500",
    "share_optimal_at",
    "mu20_l_t_at",
    "mu20_n_s_at",
)


def unchanged_line(pool: Any, seeds: int, actions: int, baseline: dict | None) -> dict:
    names = ["factored", "predictive"]
    jobs = [(n, s, actions) for n in names for s in range(seeds)]
    a = reproduce_paper.summarise_a(pool.map(reproduce_paper.protocol_a, jobs), actions, names)
    b = reproduce_paper.summarise_b(pool.map(reproduce_paper.protocol_b, jobs), actions, names)
    figures = {
        "protocol_a_config_A": {n: {k: a[n][k] for k in UNCHANGED_KEYS} for n in names},
        "protocol_b_4x2_random_starts": b,
    }
    out: dict[str, Any] = {"seeds": seeds, "actions": actions, "figures": figures}
    if baseline is not None:
        old = {
            "protocol_a_config_A": {
                n: {k: baseline["protocol_a_config_A"][n][k] for k in UNCHANGED_KEYS} for n in names
            },
            "protocol_b_4x2_random_starts": {
                n: baseline["protocol_b_4x2_random_starts"][n] for n in names
            },
        }
        # JSON keys of K are text in the baseline file
        differences = compare(old, json.loads(json.dumps(figures)))
        out["differences_from_baseline"] = differences
        out["pass"] = not differences
    return out


def figure(path: Path, lines: dict[str, Any]) -> None:
    """Real actions until optimal, one row per line: the learner's seeds and, on random
    tables, the tabular learners' (a run that never got there: a triangle at the cap)."""
    from learning.plots import pyplot, save_figure

    plt = pyplot()
    random_line = lines["random_table_4x2_all_starts"]
    rows = [(f"structure, {n}", row["values"], "C0") for n, row in lines.items() if "values" in row]
    rows += [(f"{n}, random table", r["values"], "C3") for n, r in random_line["tabular"].items()]
    cap = random_line["tabular_grid"]["cap"]
    fig, ax = plt.subplots(figsize=(7.5, 0.32 * len(rows) + 1.4))
    for y, (_, vs, colour) in enumerate(rows):
        done = [max(v, 0.5) for v in vs if v is not None]
        ax.plot(done, [y] * len(done), "o", ms=3, alpha=0.6, color=colour)
        if len(done) < len(vs):
            ax.plot([cap], [y], ">", ms=6, color=colour)
        med = median_of(vs)
        ax.plot([cap if med is None else max(med, 0.5)], [y], "|", ms=14, color="k")
    ax.set_xscale("log")
    ax.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=7)
    ax.set_xlabel("real actions until optimal (0 drawn at 0.5)")
    ax.set_title(f"issue 11 lines, {len(rows[0][1])} seeds each; | median, > never by {cap}")
    ax.invert_yaxis()
    save_figure(fig, path, 80)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds per line (default 20)")
    parser.add_argument("--quick", action="store_true", help="5 seeds, short tabular cap")
    parser.add_argument("--baseline", type=Path, help="reproduce_paper.py JSON from before")
    parser.add_argument("--out", type=Path, default=Path("out/structure"), help="output folder")
    parser.add_argument("--workers", type=int, default=2, help="processes (spawn)")
    parser.add_argument("--tabular-cap", type=int, default=300_000, help="real actions")
    args = parser.parse_args(argv)
    seeds = 5 if args.quick else args.seeds
    cap = 20_000 if args.quick else args.tabular_cap
    baseline = json.loads(args.baseline.read_text()) if args.baseline else None

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    load_before = os.getloadavg()
    tables = arm_time_tables(log)
    specs: list[tuple] = []
    for seed in range(seeds):
        specs += [
            ("eq9_config_a", "structure", seed, 300),
            ("eq9_4x2_all_starts", "structure", seed, 300),
            ("random_table_4x2_all_starts", "structure", seed, 1000),
            ("random_table_4x2_all_starts", "factored", seed),
            ("arm_time_4x2_all_starts", "structure", seed, tables["4x2"], 1000),
            ("arm_time_4x2_all_starts", "factored", seed, tables["4x2"]),
            ("arm_time_5x5_10_black", "structure", seed, tables["5x5"], 2000),
            ("slip_0.05_config_a", "structure", seed, 400),
        ]
        specs += [("random_table_4x2_all_starts", name, seed, cap) for name in TABULAR]
    results: dict[tuple[str, str], list[dict]] = {}
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for i, (line, name, seed, result) in enumerate(pool.imap_unordered(job, specs), 1):
            results.setdefault((line, name), []).append({"seed": seed, **result})
            if i % 20 == 0 or i == len(specs):
                log(f"{i}/{len(specs)} runs ({time.perf_counter() - t0:.0f} s)")
        unchanged = unchanged_line(pool, baseline["seeds"] if baseline else seeds, 2000, baseline)
        log(f"factored and predictive unchanged: done ({time.perf_counter() - t0:.0f} s)")

    def values(line: str, name: str, key: str) -> list[int | None]:
        return [r[key] for r in sorted(results[(line, name)], key=lambda r: r["seed"])]

    tabular = {
        name: summary(values("random_table_4x2_all_starts", name, "first_all_optimal"), 1e4)
        for name in TABULAR
    }
    for name in TABULAR:
        rs = results[("random_table_4x2_all_starts", name)]
        tabular[name]["fraction_at_cap_median"] = float(
            np.median([r.get("fraction_at_cap", 1.0) for r in rs])
        )
    # the fewest real actions; among learners that never got there, the highest share
    best = min(
        TABULAR,
        key=lambda n: (tabular[n]["median"] or math.inf, -tabular[n]["fraction_at_cap_median"]),
    )
    random_line = summary(
        values("random_table_4x2_all_starts", "structure", "all_optimal_from"), 400
    )
    random_line["best_tabular"] = best
    random_line["best_tabular_median"] = tabular[best]["median"]
    random_line["baseline_target"] = 1e4
    random_line["baseline_pass"] = (tabular[best]["median"] or math.inf) >= 1e4
    random_line["tabular"] = tabular
    random_line["tabular_grid"] = {
        "every": TABULAR_GRID[0],
        "to": TABULAR_GRID[1],
        "then_every": TABULAR_GRID[2],
        "cap": cap,
    }
    five = sorted(results[("arm_time_5x5_10_black", "structure")], key=lambda r: r["seed"])
    lines = {
        "eq9_config_a": summary(values("eq9_config_a", "structure", "optimal_from"), 20, 8),
        "eq9_4x2_all_starts": summary(
            values("eq9_4x2_all_starts", "structure", "all_optimal_from"), 30
        ),
        "random_table_4x2_all_starts": random_line,
        "arm_time_4x2_all_starts": summary(
            values("arm_time_4x2_all_starts", "structure", "all_optimal_from"), 400
        ),
        "arm_time_5x5_10_black": {
            **summary(values("arm_time_5x5_10_black", "structure", "optimal_from"), 1500),
            "seeds_using_cell_22": sum(22 in r["start_or_black_on_cell"] for r in five),
        },
        "slip_0.05_config_a": summary(
            values("slip_0.05_config_a", "structure", "optimal_from"), 150
        ),
        "unchanged_factored_predictive": unchanged,
    }
    hypotheses = {}  # line: how many seeds ended on each (black, white, transitions) level
    for (line, name), rs in results.items():
        if name == "structure":
            levels = Counter(
                "/".join(r["hypotheses"][k] for k in ("cost_black", "cost_white", "transitions"))
                for r in rs
            )
            hypotheses[line] = dict(sorted(levels.items()))
    slips = [r["hypotheses"]["slip"] for r in results[("slip_0.05_config_a", "structure")]]

    def factored_at(line: str) -> dict[int, float]:
        rs = results[(line, "factored")]
        return {k: float(np.median([r["fraction_at"][k] for r in rs])) for k in FACTORED_AT}

    context = {
        "factored_random_table_fraction_optimal_median_at": factored_at(
            "random_table_4x2_all_starts"
        ),
        "factored_arm_time_4x2_fraction_optimal_median_at": factored_at("arm_time_4x2_all_starts"),
        "structure_hypotheses_at_end": hypotheses,
        "slip_estimate_at_400": {
            "median": float(np.median(slips)),
            "min": min(slips),
            "max": max(slips),
        },
        "compute_ms_per_action_median": {
            line: float(
                np.median([r["compute_ms_per_action"] for r in results[(line, "structure")]])
            )
            for line in ("eq9_config_a", "arm_time_5x5_10_black", "slip_0.05_config_a")
        },
    }
    report = {
        "seeds": seeds,
        "lines": lines,
        "context": context,
        "load_avg_before": load_before,
        "load_avg_after": os.getloadavg(),
        "wall_s": time.perf_counter() - t0,
    }
    write_json(args.out / "structure.json", report)
    figure(args.out / "structure.png", lines)
    print(json.dumps(report))
    log(f"{'line':34s} {'target':>7s} {'median':>8s} {'max':>6s} pass")
    for name, row in lines.items():
        if "median" not in row:
            log(f"{name:34s} {'':>7s} {'':>8s} {'':>6s} {row.get('pass', 'n/a (no --baseline)')}")
            continue
        med = "never" if row["median"] is None else f"{row['median']:g}"
        top = "-" if row["max"] is None else str(row["max"])
        log(f"{name:34s} {row['target']:7g} {med:>8s} {top:>6s} {row['pass']}")
    log(
        f"best tabular on random tables: {best}, median {tabular[best]['median']} (>= 1e4: "
        f"{random_line['baseline_pass']})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
