"""`minarm solve`: the optimal (exact) or ACO path through one board's black cells."""

from __future__ import annotations

import argparse
import json
import time

from learning.aco import aco_solve
from learning.board import Board, BoardSpecError, parse_start
from learning.exact import describe, optimal_order

NAME = "solve"
HELP = "Shortest path from a start cell through every black cell (Held-Karp or ACO)."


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


def run(args: argparse.Namespace) -> int:
    board = Board.from_spec(args.board)
    start = parse_start(args.start, board)
    state = board.reset(start)
    if state.black == 0:
        raise BoardSpecError(
            f"board {board.spec()} has no black cell left once the start cell "
            f"{board.rc(start)} is touched"
        )
    t0 = time.perf_counter()
    if args.method == "exact":
        order, _ = optimal_order(board, state, args.objective)
        extra = {}
    else:
        result = aco_solve(board, state, seed=args.seed, objective=args.objective)
        order = list(result.order)
        extra = {"seed": args.seed, "iteration_found": result.iteration_found}
    time_ms = (time.perf_counter() - t0) * 1e3
    episode = describe(board, state, order)
    path = [list(board.rc(c)) for c in episode.path]
    if args.json:
        summary = {
            "board": board.spec(),
            "start": list(board.rc(start)),
            "method": args.method,
            "objective": args.objective,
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
        print(
            f"{args.method} ({args.objective}): {cells}  return {episode.episode_return:g}  "
            f"length {episode.length:.4f}  n_s {episode.n_s:.3f}  l_t {episode.l_t:.4f}  "
            f"[{time_ms:.2f} ms]"
        )
    return 0
