"""`minarm train`: train a learner for K real actions and write a run folder."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from learning.agents import AGENTS, Agent, make_agent
from learning.board import Board, BoardSpecError, State, parse_start
from learning.environment import Environment, LogicBoard
from learning.runs import (
    CONFIG,
    EPISODES,
    LOOP,
    SUMMARY,
    save_agent,
    save_loop,
    write_episodes,
    write_json,
)
from learning.training import (
    MAX_FRACTION_STATES,
    EpisodeRecord,
    Trainer,
    fraction_optimal,
    greedy_path,
    optimal_return,
)
from minarm_mj.cli import UsageError

NAME = "train"
HELP = "Train a learner on the checkerboard task for K real actions; write a run folder."

BACKENDS = ("logic",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend", choices=BACKENDS, default="logic", help="environment back end (logic board)"
    )
    parser.add_argument("--board", metavar="SPEC", help="board spec, e.g. BW/WB/BW/WB")
    parser.add_argument("--start", metavar="R,C", help="start cell (row, column)")
    parser.add_argument(
        "--random-starts",
        action="store_true",
        help="start every episode from a uniformly drawn valid start state",
    )
    parser.add_argument("--rows", type=int, help="board rows (with --random-starts)")
    parser.add_argument("--cols", type=int, help="board columns (with --random-starts)")
    parser.add_argument(
        "--agent", default="factored", help=f"learner: {', '.join(AGENTS)} (default factored)"
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="agent hyper-parameter (VALUE read as JSON, else as text); repeatable",
    )
    parser.add_argument("--actions", type=int, default=1000, metavar="K", help="real actions")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--out", type=Path, metavar="RUN_DIR", help="run folder to write")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def make_env(backend: str, board: Board) -> Environment:
    """The one place a back end is built: later back ends (MuJoCo, hardware) go here."""
    if backend == "logic":
        return LogicBoard(board)
    raise UsageError(f"unknown backend {backend!r}")


def parse_params(items: list[str]) -> dict[str, Any]:
    params: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--param {item!r}: expected KEY=VALUE")
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value
    return params


def _setup(args: argparse.Namespace) -> tuple[Board, State | None]:
    """The board and the fixed start (None for random starts), validated."""
    if args.random_starts:
        if args.board:
            board = Board.from_spec(args.board)
        elif args.rows is not None and args.cols is not None:
            board = Board(args.rows, args.cols)
        else:
            raise UsageError("--random-starts needs --rows and --cols (or --board)")
        if board.n_cells < 2:
            raise UsageError("random starts need a board of at least 2 cells")
        check = None
        if args.start:
            check = board.reset(parse_start(args.start, board))
        return board, check
    if not args.board or not args.start:
        raise UsageError("give --board SPEC and --start R,C, or --random-starts --rows R --cols C")
    board = Board.from_spec(args.board)
    if not board.black:
        raise BoardSpecError(f"board {args.board!r} has no black cell")
    start = board.reset(parse_start(args.start, board))
    if not start.black:
        raise BoardSpecError(f"board {args.board!r} has no black cell besides the start cell")
    return board, start


def _cells(board: Board, cells: Any) -> list[list[int]]:
    return [list(board.rc(int(c))) for c in cells]


def summary(trainer: Trainer, agent: Agent, check: State | None, wall_s: float) -> dict[str, Any]:
    loop, board = trainer.loop, trainer.board
    out: dict[str, Any] = {
        "real_actions": loop.real_actions,
        "episodes": loop.episodes,
        "first_optimal": trainer.first_optimal if trainer.check_start is not None else None,
        "greedy_path": None,
        "greedy_return": None,
        "optimal_return": None,
        "fraction_optimal": None,
        "compute_ms_per_action": 1e3 * loop.compute_s / max(loop.real_actions, 1),
        "wall_s": wall_s,
    }
    if check is not None:
        path = greedy_path(agent, board, check, trainer.v_b)
        out["greedy_path"] = _cells(board, [check.position, *path.cells])
        out["greedy_return"] = path.ret if path.done else None
        out["optimal_return"] = optimal_return(board, check, trainer.v_b)
    if trainer.start is None:
        n_valid = board.n_cells * ((1 << (board.n_cells - 1)) - 1)
        if n_valid <= MAX_FRACTION_STATES:
            out["fraction_optimal"] = fraction_optimal(agent, board, trainer.v_b)
    return out


def run(args: argparse.Namespace) -> int:
    if args.actions < 0:
        raise UsageError("--actions must be >= 0")
    board, start = _setup(args)
    params = parse_params(args.param)
    agent = make_agent(args.agent, board, args.seed, **params)
    limit = getattr(agent, "max_black_cells", None)
    if (
        limit is not None
        and (board.n_cells - 1 if args.random_starts else board.black.bit_count()) > limit
    ):
        raise BoardSpecError(
            f"{agent.name} plans over at most {limit} black cells; this board can have more"
        )
    env = make_env(args.backend, board)
    records: list[EpisodeRecord] = []
    trainer = Trainer(
        env,
        agent,
        start=None if args.random_starts else start,
        seed=args.seed,
        check_start=start,
        on_episode=[records.append],
    )
    t0 = time.perf_counter()
    trainer.run(args.actions)
    result = summary(trainer, agent, start, time.perf_counter() - t0)
    result.update(agent=agent.name, seed=args.seed, backend=args.backend)
    if args.out:
        out: Path = args.out
        config = {
            "backend": args.backend,
            "board": board.spec(),
            "rows": board.rows,
            "cols": board.cols,
            "start": None if start is None else list(board.rc(start.position)),
            "random_starts": bool(args.random_starts),
            "agent": agent.name,
            "agent_params": agent.params,
            "seed": args.seed,
            "actions": args.actions,
            "v_b": trainer.v_b,
        }
        write_json(out / CONFIG, config)
        write_episodes(out / EPISODES, records)
        save_agent(out / "agent.npz", agent)
        save_loop(out / LOOP, trainer.loop)
        write_json(out / SUMMARY, result)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:22s} {value}", file=sys.stderr)
    return 0
