"""`minarm solve`: the optimal (exact) or ACO path through one board's black cells.

With `--cost-table` / `--cost arm-time` the moves onto black cells cost that table; with
`--slip P` the task is stochastic and its exact optimum (an expected return) comes from
dynamic programming over the subsets of the black cells (`learning.value_iteration`); the
path printed is then the optimal policy's intended path, as if no move slipped.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

from learning.aco import aco_solve
from learning.board import Board, BoardSpecError, State, parse_start
from learning.exact import describe, optimal_order
from learning.reward import step
from learning.task import Task
from learning.value_iteration import solve_subsets, value_iteration
from minarm_mj.cli import UsageError
from minarm_mj.task_options import add_task_arguments, task_from_args

NAME = "solve"
HELP = "Shortest path from a start cell through every black cell (Held-Karp or ACO)."
MAX_SLIP_BLACK_CELLS = 16  # the stochastic optimum solves n * 2**k states


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--board", required=True, metavar="SPEC", help="board spec, e.g. BW/WB/BW/WB"
    )
    parser.add_argument(
        "--start", required=True, metavar="R,C", help="start cell (row, column); it is touched"
    )
    parser.add_argument(
        "--method",
        choices=("exact", "aco"),
        default="exact",
        help="exact: Held-Karp dynamic programming; aco: Ant Colony System (default: exact)",
    )
    parser.add_argument(
        "--objective",
        choices=("return", "length"),
        default="return",
        help="minimise the sum of squared steps (the learner's return) or the Euclidean "
        "length (default: return)",
    )
    parser.add_argument("--seed", type=int, default=0, help="ACO random seed (default: 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_task_arguments(parser)


def policy_path(board: Board, task: Task, state: State, act: Callable[[State], int]) -> list[int]:
    """Cells an optimal policy sends the pointer to from `state` when every move lands."""
    cells: list[int] = []
    s = state
    while s.black and len(cells) <= 4 * board.n_cells:
        cells.append(int(act(s)))
        s, _, _ = step(board, s, cells[-1], task.v_b, task.cost)
    return cells


def solve(args: argparse.Namespace, board: Board, task: Task, state: State) -> tuple[list, dict]:
    """The visiting order and the method's extra JSON fields."""
    exact = args.method == "exact"
    if task.slip > 0:
        if not exact or args.objective != "return":
            raise UsageError("--slip is solved exactly, for the return: use the defaults")
        blacks = board.black_cells(state.black)
        if len(blacks) > MAX_SLIP_BLACK_CELLS:
            raise BoardSpecError(
                f"--slip solves at most {MAX_SLIP_BLACK_CELLS} black cells, got {len(blacks)}"
            )
        solution = solve_subsets(task.cost, task.v_b, task.landing, blacks)
        return policy_path(board, task, state, solution.action), {
            "expected_return": solution.value(state)
        }
    if exact and args.objective == "return" and task.white_detours_pay():
        result = value_iteration(board, task=task)  # white detours can pay: the full MDP
        return policy_path(board, task, state, lambda s: result.policy[board.state_index(s)]), {}
    if exact:
        return optimal_order(board, state, args.objective, task)[0], {}
    result = aco_solve(board, state, seed=args.seed, objective=args.objective, task=task)
    return list(result.order), {"seed": args.seed, "iteration_found": result.iteration_found}


def run(args: argparse.Namespace) -> int:
    board = Board.from_spec(args.board)
    start = parse_start(args.start, board)
    state = board.reset(start)
    if state.black == 0:
        raise BoardSpecError(
            f"board {board.spec()} has no black cell left once the start cell "
            f"{board.rc(start)} is touched"
        )
    task = task_from_args(args, board)
    t0 = time.perf_counter()
    order, extra = solve(args, board, task, state)
    time_ms = (time.perf_counter() - t0) * 1e3
    episode = describe(board, state, order, task=task)
    path = [list(board.rc(c)) for c in episode.path]
    if args.json:
        summary = {
            "board": board.spec(),
            "start": list(board.rc(start)),
            "method": args.method,
            "objective": args.objective,
            "cost": task.cost_source,
            "slip": task.slip,
            "path": path,
            "return": episode.episode_return,
            "length": episode.length,
            "n_s": episode.n_s,
            "l_t": episode.l_t,
            "time_ms": time_ms,
            **extra,
        }
        print(json.dumps(summary))
    else:
        cells = " -> ".join(f"({r},{c})" for r, c in path)
        expected = f"  expected return {extra['expected_return']:g}" if task.slip else ""
        print(
            f"{args.method} ({args.objective}): {cells}  return {episode.episode_return:g}"
            f"{expected}  length {episode.length:.4f}  n_s {episode.n_s:.3f}  "
            f"l_t {episode.l_t:.4f}  [{time_ms:.2f} ms]"
        )
    return 0
