"""How the learners and solvers scale with the board: 4x2 to 6x6 with 6-12 black cells, 8x8 with 6.

Per learner and board (random configurations with a start off the black cells, drawn from
the seed as `minarm sweep` draws them): real actions until the greedy path from the start
is first optimal (median over seeds; a run stops there, at the cap of real actions or at
its time budget, and one that did not get there is reported as not within the cap), compute
per real action (agent time only, measured in a second run of the same seed without the
per-action optimality check, whose greedy-path planning would otherwise fill the factored
learner's plan cache for free) and peak RSS. Every run is a fresh spawn child process, so
peak RSS is that run's own (Python and numpy included; `baseline_rss_mb` is a child's RSS
before the learner is built). Then Held-Karp and ACO time against black cells on 6x6, and
the one-line refusals of what cannot scale.

    .venv/bin/python scripts/bench_scale.py [--quick] [--workers N] [--out FILE]

Prints one JSON document on stdout and a short table on stderr. Timings are wall-clock on
whatever else the machine is running.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

# 8x8: state indices beyond int64 (stored as 64-bit words), few black cells to learn
BOARDS = ((4, 2, 6), (4, 4, 8), (5, 5, 10), (6, 6, 12), (8, 8, 6))
SOLVER_BLACK = (6, 8, 10, 12, 14, 16)
COMPUTE_ACTIONS = 20_000  # real actions of the check-free run that times the agent


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def configuration(rows: int, cols: int, black: int, seed: int) -> tuple[Any, Any]:
    from learning.board import Board, parse_start
    from minarm_mj.experiments.sweep_config import random_configuration

    spec, start = random_configuration(rows, cols, black, seed)
    board = Board.from_spec(spec)
    return board, board.reset(parse_start(f"{start[0]},{start[1]}", board))


def learner_run(job: tuple[str, int, int, int, int, int, float]) -> dict[str, Any]:
    """One learner, one seed, in a fresh process: actions to optimum, compute, peak RSS."""
    from learning.agents import make_agent
    from learning.environment import LogicBoard
    from learning.training import Trainer

    name, rows, cols, black, seed, cap, budget_s = job
    board, start = configuration(rows, cols, black, seed)
    baseline = rss_mb()
    agent = make_agent(name, board, seed)
    trainer = Trainer(LogicBoard(board), agent, start=start, seed=seed, check_start=start)
    t0 = time.perf_counter()
    until, stop = 0, "cap"
    while until < cap:
        until = min(cap, max(100, 2 * until))
        trainer.run(until)
        if trainer.first_optimal is not None:
            stop = "optimal"
            break
        if time.perf_counter() - t0 > budget_s:
            stop = "time budget"
            break
    wall = time.perf_counter() - t0
    used = trainer.loop.real_actions
    timed = min(used, COMPUTE_ACTIONS)
    fresh = make_agent(name, board, seed)
    plain = Trainer(LogicBoard(board), fresh, start=start, seed=seed)
    plain.run(timed)
    return {
        "agent": name,
        "board": f"{rows}x{cols}",
        "black": black,
        "seed": seed,
        "first_optimal": trainer.first_optimal,
        "real_actions": used,
        "stopped_by": stop,
        "compute_ms_per_action": 1e3 * plain.loop.compute_s / max(timed, 1),
        "compute_ms_with_check": 1e3 * trainer.loop.compute_s / max(used, 1),
        "wall_s": wall,
        "peak_rss_mb": rss_mb(),
        "baseline_rss_mb": baseline,
    }


def summarise(results: list[dict[str, Any]], cap: int) -> list[dict[str, Any]]:
    rows = []
    keys = sorted({(r["board"], r["black"], r["agent"]) for r in results}, key=str)
    for board, black, agent in keys:
        rs = [r for r in results if (r["board"], r["black"], r["agent"]) == (board, black, agent)]
        reached = sorted(r["first_optimal"] for r in rs if r["first_optimal"] is not None)
        # the median exists only if more than half the seeds got there
        median = statistics.median(reached + [float("inf")] * (len(rs) - len(reached)))
        rows.append(
            {
                "board": board,
                "black": black,
                "agent": agent,
                "seeds": len(rs),
                "reached": len(reached),
                "first_optimal_median": median if median != float("inf") else None,
                "first_optimal_max": max(reached) if len(reached) == len(rs) else None,
                "verdict": "reached"
                if median != float("inf")
                else f"not within cap ({max(r['real_actions'] for r in rs)} real actions, "
                + ", ".join(sorted({r["stopped_by"] for r in rs}))
                + ")",
                "compute_ms_per_action_median": statistics.median(
                    r["compute_ms_per_action"] for r in rs
                ),
                "compute_ms_per_action_max": max(r["compute_ms_per_action"] for r in rs),
                "peak_rss_mb_max": max(r["peak_rss_mb"] for r in rs),
                "baseline_rss_mb": statistics.median(r["baseline_rss_mb"] for r in rs),
                "wall_s_median": statistics.median(r["wall_s"] for r in rs),
                "cap": cap,
            }
        )
    return rows


def solvers(quick: bool) -> list[dict[str, Any]]:
    from learning.aco import aco_solve
    from learning.exact import optimal_order

    out = []
    configs = 3 if quick else 5
    for black in SOLVER_BLACK:
        hk, aco, gaps = [], [], []
        for seed in range(configs):
            board, start = configuration(6, 6, black, seed)
            t0 = time.perf_counter()
            _, best = optimal_order(board, start)
            hk.append(time.perf_counter() - t0)
            if black <= 12 or not quick:
                t0 = time.perf_counter()
                result = aco_solve(board, start, seed=seed)
                aco.append(time.perf_counter() - t0)
                gaps.append(result.cost / best - 1)
        out.append(
            {
                "board": "6x6",
                "black": black,
                "configs": configs,
                "held_karp_ms_median": 1e3 * statistics.median(hk),
                "aco_ms_median": 1e3 * statistics.median(aco) if aco else None,
                "aco_share_optimal": sum(g <= 1e-9 for g in gaps) / len(gaps) if gaps else None,
                "aco_gap_max": max(gaps) if gaps else None,
            }
        )
    return out


def refusals() -> dict[str, str]:
    """What cannot scale says so in one line instead of allocating."""
    from learning.agents import make_agent
    from learning.board import Board, BoardSpecError
    from learning.value_iteration import value_iteration

    attempts = {
        "value_iteration 5x5": lambda: value_iteration(Board(5, 5)),
        "value_iteration 6x6": lambda: value_iteration(Board(6, 6)),
        "sarsa table=dense 6x6": lambda: make_agent("sarsa", Board(6, 6), 0, table="dense"),
        "board 1000x1000": lambda: Board(1000, 1000),
    }
    out = {}
    for what, attempt in attempts.items():
        try:
            attempt()
            out[what] = "accepted"
        except BoardSpecError as exc:
            out[what] = str(exc)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small caps and few seeds")
    parser.add_argument("--workers", type=int, default=2, help="child processes at a time")
    parser.add_argument("--cap", type=int, help="real actions per run (default 10**6)")
    parser.add_argument("--budget", type=float, help="seconds per run before it is cut")
    parser.add_argument("--seeds", type=int, help="seeds per tabular learner and board")
    parser.add_argument("--factored-seeds", type=int, help="seeds for factored (default 30)")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args(argv)
    from learning.agents import AGENTS
    from learning.runs import write_atomic

    cap = args.cap or (20_000 if args.quick else 1_000_000)
    budget = args.budget or (10.0 if args.quick else 120.0)
    seeds = args.seeds or (2 if args.quick else 3)
    factored_seeds = args.factored_seeds or (5 if args.quick else 30)
    jobs = [
        (name, rows, cols, black, seed, cap, budget)
        for rows, cols, black in BOARDS
        for name in AGENTS
        for seed in range(factored_seeds if name == "factored" else seeds)
    ]
    t0 = time.perf_counter()
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    results = []
    context = get_context("spawn")
    with ProcessPoolExecutor(args.workers, mp_context=context, max_tasks_per_child=1) as pool:
        futures = [pool.submit(learner_run, job) for job in jobs]
        for i, future in enumerate(as_completed(futures), 1):
            results.append(future.result())
            if i % 10 == 0 or i == len(jobs):
                print(f"{i}/{len(jobs)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.out:  # the raw runs first: a long run must not be lost to a summary mistake
        write_atomic(args.out, (json.dumps({"runs": results}) + "\n").encode())
    report = {
        "cap_real_actions": cap,
        "budget_s_per_run": budget,
        "seeds_tabular": seeds,
        "seeds_factored": factored_seeds,
        "learners": summarise(results, cap),
        "solvers_6x6": solvers(args.quick),
        "refusals": refusals(),
        "runs": sorted(results, key=lambda r: (r["board"], r["agent"], r["seed"])),
        "loadavg_before": load_before,
        "loadavg_after": Path("/proc/loadavg").read_text().split()[:3],
        "wall_s": time.perf_counter() - t0,
    }
    text = json.dumps(report)
    if args.out:
        write_atomic(args.out, (text + "\n").encode())
    print(text)
    print(
        f"{'board':6s} {'blk':>3s} {'agent':13s} {'reached':>8s} {'median':>8s} "
        f"{'ms/act':>8s} {'peakMB':>7s}  verdict",
        file=sys.stderr,
    )
    for r in report["learners"]:
        median = r["first_optimal_median"]
        print(
            f"{r['board']:6s} {r['black']:3d} {r['agent']:13s} "
            f"{r['reached']:>3d}/{r['seeds']:<4d} {median if median is not None else '-':>8} "
            f"{r['compute_ms_per_action_median']:8.4f} {r['peak_rss_mb_max']:7.1f}  {r['verdict']}",
            file=sys.stderr,
        )
    for r in report["solvers_6x6"]:
        print(
            f"6x6 {r['black']:2d} black: Held-Karp {r['held_karp_ms_median']:.2f} ms, "
            f"ACO {r['aco_ms_median'] or float('nan'):.1f} ms "
            f"(optimal {r['aco_share_optimal']})",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
