"""Benchmark the solvers and learners: prints one JSON document (stdout) and a table (stderr).

- ACO (500 iterations): time per solution and return-optimal fraction over the 4 x 2 start
  states (all 1016; every 8th with --quick), config A over seeds, 5 x 5 with 10 black cells.
- Held-Karp: time against the number of black cells (1..16) on a 5 x 5 board, cold (first
  call for that size, building the subset tables) and warm (median of repeats).
- Value iteration: 4 x 2 and 4 x 4.
- How often the return-optimal path is not length-optimal on 4 x 2 (TASK.md says ~14 %).
- Learners on the logic back end: compute per real action (agent act + observe) and real
  actions per second of the whole loop, on config A and for `factored` on 5 x 5.

Timings are wall-clock medians on whatever machine runs this; quote them with its load.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from learning.aco import aco_solve
from learning.agents import AGENTS, make_agent
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, State, valid_start_states
from learning.environment import LogicBoard
from learning.exact import describe, optimal_order
from learning.training import Trainer
from learning.value_iteration import value_iteration


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, (time.perf_counter() - t0) * 1e3


def random_state(board: Board, n_black: int, rng: np.random.Generator) -> State:
    cells = rng.permutation(board.n_cells)
    return State(int(cells[0]), int(sum(1 << int(c) for c in cells[1 : n_black + 1])))


def bench_aco(quick: bool) -> dict[str, Any]:
    board = Board(4, 2)
    states = valid_start_states(board)[:: 8 if quick else 1]
    times, hits = [], 0
    for i, state in enumerate(states):
        result, ms = timed(lambda s=state, i=i: aco_solve(board, s, seed=i))
        times.append(ms)
        hits += result.cost == optimal_order(board, state)[1]
    a = Board.from_spec(CONFIG_A_SPEC)
    start = a.index(*CONFIG_A_START)
    a_runs = [timed(lambda s=s: aco_solve(a, start, seed=s)) for s in range(5 if quick else 20)]
    big = Board(5, 5)
    rng = np.random.default_rng(0)
    big_states = [random_state(big, 10, rng) for _ in range(5 if quick else 30)]
    big_runs = [timed(lambda s=s, i=i: aco_solve(big, s, seed=i)) for i, s in enumerate(big_states)]
    big_hits = sum(
        r.cost == optimal_order(big, s)[1] for (r, _), s in zip(big_runs, big_states, strict=True)
    )
    return {
        "iterations": 500,
        "4x2_states": len(states),
        "4x2_ms_per_solution_median": statistics.median(times),
        "4x2_ms_per_solution_p90": float(np.percentile(times, 90)),
        "4x2_return_optimal_fraction": hits / len(states),
        "config_a_ms_median": statistics.median(ms for _, ms in a_runs),
        "config_a_optimal_fraction": sum(r.cost == 7.0 for r, _ in a_runs) / len(a_runs),
        "config_a_iteration_found_median": statistics.median(r.iteration_found for r, _ in a_runs),
        "5x5_10_black_states": len(big_states),
        "5x5_10_black_ms_median": statistics.median(ms for _, ms in big_runs),
        "5x5_10_black_return_optimal_fraction": big_hits / len(big_states),
    }


def bench_exact(quick: bool) -> list[dict[str, Any]]:
    board = Board(5, 5)
    rng = np.random.default_rng(1)
    rows = []
    for k in range(1, 17):
        repeats = 3 if quick or k >= 14 else 7
        states = [random_state(board, k, rng) for _ in range(repeats + 1)]
        _, cold = timed(lambda s=states[0]: optimal_order(board, s))
        warm = [timed(lambda s=s: optimal_order(board, s))[1] for s in states[1:]]
        rows.append({"black_cells": k, "cold_ms": cold, "warm_ms_median": statistics.median(warm)})
    return rows


def bench_value_iteration(quick: bool) -> list[dict[str, Any]]:
    rows = []
    for r, c in ((4, 2), (4, 4)):
        runs = [
            timed(lambda r=r, c=c: value_iteration(Board(r, c))) for _ in range(1 if quick else 3)
        ]
        rows.append(
            {
                "board": f"{r}x{c}",
                "states": Board(r, c).n_states,
                "sweeps": runs[0][0].sweeps,
                "ms_median": statistics.median(ms for _, ms in runs),
            }
        )
    return rows


def return_vs_length_4x2() -> dict[str, Any]:
    board = Board(4, 2)
    states = valid_start_states(board)
    longer = orders_differ = 0
    for s in states:
        by_return, _ = optimal_order(board, s, "return")
        by_length, shortest = optimal_order(board, s, "length")
        orders_differ += by_return != by_length
        longer += describe(board, s, by_return).length > shortest + 1e-9
    return {
        "states": len(states),
        "return_optimal_path_not_length_optimal": longer / len(states),
        "tie_broken_orders_differ": orders_differ / len(states),
    }


def bench_learners(quick: bool) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    a = Board.from_spec(CONFIG_A_SPEC)
    a_start = a.reset(a.index(*CONFIG_A_START))
    big = Board(5, 5)
    big_start = random_state(big, 10, np.random.default_rng(2))
    cases = [(name, a, a_start, 300 if quick else 2000) for name in AGENTS]
    cases.append(("factored", big.with_black(big_start.black), big_start, 80))
    for name, board, start, actions in cases:
        agent = make_agent(name, board, seed=0)
        trainer = Trainer(LogicBoard(board), agent, start=start, seed=0)
        loop, wall_ms = timed(lambda t=trainer, n=actions: t.run(n))
        key = f"{name}@{board.rows}x{board.cols}"
        rows[key] = {
            "real_actions": loop.real_actions,
            "compute_us_per_action": loop.compute_s / loop.real_actions * 1e6,
            "real_actions_per_s": loop.real_actions / (wall_ms / 1e3),
        }
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer states, seeds and repeats")
    args = parser.parse_args(argv)
    report = {
        "quick": args.quick,
        "aco": bench_aco(args.quick),
        "exact": bench_exact(args.quick),
        "value_iteration": bench_value_iteration(args.quick),
        "return_vs_length_4x2": return_vs_length_4x2(),
        "learners": bench_learners(args.quick),
    }
    print(json.dumps(report, indent=2))
    print_table(report)
    return 0


def print_table(report: dict[str, Any]) -> None:
    def line(text: str) -> None:
        print(text, file=sys.stderr)

    aco = report["aco"]
    line(
        f"ACO 4x2 ({aco['4x2_states']} states): {aco['4x2_ms_per_solution_median']:.2f} ms/"
        f"solution (median), optimal {aco['4x2_return_optimal_fraction']:.2%}; 5x5/10 black: "
        f"{aco['5x5_10_black_ms_median']:.1f} ms, optimal "
        f"{aco['5x5_10_black_return_optimal_fraction']:.0%}"
    )
    line("Held-Karp  black  cold ms  warm ms")
    for row in report["exact"]:
        k, cold, warm = row["black_cells"], row["cold_ms"], row["warm_ms_median"]
        line(f"           {k:5d}  {cold:7.2f}  {warm:7.2f}")
    for row in report["value_iteration"]:
        line(f"VI {row['board']}: {row['ms_median']:.1f} ms ({row['sweeps']} sweeps)")
    rl = report["return_vs_length_4x2"]
    share = rl["return_optimal_path_not_length_optimal"]
    line(f"4x2 return-optimal path not length-optimal: {share:.1%}")
    for key, row in report["learners"].items():
        line(
            f"{key:22s} {row['compute_us_per_action']:9.1f} us/action  "
            f"{row['real_actions_per_s']:10.0f} actions/s"
        )


if __name__ == "__main__":
    sys.exit(main())
