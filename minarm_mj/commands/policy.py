"""`minarm policy`: the greedy path of a trained agent from any valid start."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from learning.board import Board, BoardSpecError, parse_start
from learning.metrics import episode_metrics
from learning.reward import default_v_b
from learning.runs import load_agent
from learning.training import greedy_path, is_optimal, optimal_return
from minarm_mj.cli import UsageError

NAME = "policy"
HELP = "Print the greedy path of a trained agent (a run folder) from a board and start cell."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of minarm train")
    parser.add_argument(
        "--board", required=True, metavar="SPEC", help="board spec, e.g. BW/WB/BW/WB"
    )
    parser.add_argument("--start", required=True, metavar="R,C", help="start cell (row, column)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    board = Board.from_spec(args.board)
    start = board.reset(parse_start(args.start, board))
    if not start.black:
        raise BoardSpecError(f"board {args.board!r} has no black cell besides the start cell")
    agent, config = load_agent(args.run_dir)
    if not agent.can_represent(board):
        raise UsageError(
            f"the {agent.name} agent of {args.run_dir} was trained on a "
            f"{agent.board.rows}x{agent.board.cols} board and cannot represent "
            f"a {board.rows}x{board.cols} one"
        )
    v_b = float(config.get("v_b", default_v_b(board)))  # load_agent checked its type
    path = greedy_path(agent, board, start, v_b)
    best = optimal_return(board, start, v_b)
    n_s, l_t = episode_metrics(board, start, path.cells)
    result = {
        "agent": agent.name,
        "path": [list(board.rc(c)) for c in (start.position, *path.cells)],
        "done": path.done,
        "return": path.ret,
        "optimal_return": best,
        "optimal": is_optimal(path, best),
        "n_s": n_s,
        "l_t": l_t,
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:15s} {value}", file=sys.stderr)
    return 0
