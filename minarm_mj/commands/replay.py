"""`minarm replay`: a run's greedy sequence (or a recorded training episode) on the simulated
arm (`--port sim`) or the board (`--port /dev/ttyUSB0`), through IK and the same Bridge
calls, writing the replay log (hw_bridge.replay; schema in docs/protocol.md, "Replay log").

The joint targets come from the scene's cell table for the run's board, so they are the
same bit for bit whatever the bridge. A device whose limits hash or message schema differs
from the model's is refused before anything moves (exit 2). Exit 1: the replay started
but could not finish (the log's `end` record says why).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hw_bridge import messages as m
from hw_bridge.bridge import Bridge, DeviceInfo
from hw_bridge.errors import BridgeError, IncompatibleFirmware
from hw_bridge.replay import (
    CellGrid,
    ReplayLog,
    ReplayTask,
    plan_moves,
    replay,
)
from hw_bridge.serial_bridge import SerialBridge
from ik.cell_table import HOVER_HEIGHT, PRESS_DEPTH
from ik.trajectory import CELL_MOVE_PHASES as PHASES
from learning.board import Board, State
from learning.runs import AGENT, CONFIG, EPISODES, load_agent, read_episodes
from learning.training import greedy_path
from minarm_mj.cli import UsageError
from minarm_mj.scene import BoardLayout, Scene, build_scene
from minarm_mj.sim_bridge import SimBridge, scene_arm_config

NAME = "replay"
HELP = "Replay a run's greedy sequence (or an episode) on the simulator or the board; log it."
SIM_PORT = "sim"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of minarm train")
    parser.add_argument(
        "--port",
        metavar="PATH",
        help="'sim' for the simulated arm, else the board's serial port (e.g. /dev/ttyUSB0)",
    )
    parser.add_argument("--baud", type=int, default=1_000_000, help="serial baud rate (1000000)")
    parser.add_argument(
        "--move-time", type=float, default=1.0, help="seconds per cell move, nominal (1.0)"
    )
    parser.add_argument(
        "--log",
        type=Path,
        metavar="FILE.jsonl",
        help="replay log to write (default RUN_DIR/replay-<sim|serial>-<time>.jsonl)",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the plan (cells, q_cmd) and move nothing"
    )
    parser.add_argument(
        "--episode",
        type=int,
        metavar="N",
        help="replay training episode N from moves.csv instead of the greedy sequence",
    )
    parser.add_argument(
        "--realtime", action="store_true", help="--port sim: pace the simulator by the clock"
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


@dataclass(frozen=True)
class Source:
    """What to replay, read from a run folder."""

    board: Board
    start: State
    cells: tuple[int, ...]
    v_b: float
    header: dict[str, Any]


def _policy_hash(run_dir: Path) -> str:
    return hashlib.sha256((run_dir / AGENT).read_bytes()).hexdigest()[:16]


def load_source(run_dir: Path, episode: int | None = None) -> Source:
    """The greedy sequence from the run's start (a random-starts run: its last episode's
    start, as `minarm render`), or the commanded cells of a recorded episode."""
    agent, config = load_agent(run_dir)
    try:
        board = Board.from_spec(str(config["board"]))
        v_b = float(config["v_b"])
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{run_dir / CONFIG}: bad board or v_b ({exc})") from None
    header: dict[str, Any] = {
        "run_dir": str(run_dir.resolve()),
        "policy_hash": _policy_hash(run_dir),
        "agent": agent.name,
    }
    if episode is None and config.get("start") is not None:
        start = board.reset(board.index(*config["start"]))
    else:
        records = read_episodes(run_dir / EPISODES)
        if episode is None:
            if not records:
                raise UsageError(f"{run_dir} has no episode to take a start state from")
            record = records[-1]
        else:
            chosen = [r for r in records if r.episode == episode]
            if not chosen:
                raise UsageError(f"{run_dir} has no episode {episode} in {EPISODES}")
            record = chosen[0]
        start = State(record.start_position, record.start_black)
    if episode is not None:
        from minarm_mj.moves import MOVES, read_moves

        if not (run_dir / MOVES).exists():
            raise UsageError(f"{run_dir} has no {MOVES} (episodes are recorded on mujoco runs)")
        cells = tuple(read_moves(run_dir / MOVES).episode_actions(episode))
        return Source(board, start, cells, v_b, {**header, "source": f"episode {episode}"})
    path = greedy_path(agent, board, start, v_b)
    header.update(source="greedy", greedy_done=path.done, greedy_return=path.ret)
    return Source(board, start, path.cells, v_b, header)


def make_task(
    scene: Scene,
    board: Board,
    start: State,
    cells: tuple[int, ...],
    v_b: float,
    move_time: float,
    header: dict[str, Any] | None = None,
) -> ReplayTask:
    """The plan of moves through the scene's cell table, and what the log header records."""
    table = scene.cell_table
    if table is None:
        raise UsageError("the scene has no cell table")
    moves = plan_moves(table.hover, table.touch, start.position, cells, move_time, PHASES)
    grid = CellGrid(
        scene.cell_centres[:, :2].copy(), scene.model.geom_size[scene.cell_geom_ids, :2].copy()
    )
    extra = {
        "ik": {
            "solver": "MMCSolver",
            "cell_table_key": table.key,
            "hover_height": HOVER_HEIGHT,
            "press_depth": PRESS_DEPTH,
        },
        "trajectory": {
            "profile": "min-jerk",
            "phases": list(PHASES),
            "move_time": move_time,
            "legs": "lift, transfer, press per cell; approach and retreat at hover",
        },
        **(header or {}),
    }
    return ReplayTask(board, start, v_b, cells, moves, scene_arm_config(scene), grid, extra)


def scene_for(board: Board) -> Scene:
    return build_scene(BoardLayout(board.rows, board.cols))


def open_bridge(port: str, baud: int, scene: Scene, realtime: bool = False) -> Bridge:
    """SimBridge for 'sim', else a SerialBridge that insists on the model's limits."""
    if port == SIM_PORT:
        return SimBridge(scene, realtime=realtime)
    return SerialBridge(port, baud, config=scene_arm_config(scene))


def connect(bridge: Bridge, task: ReplayTask) -> DeviceInfo:
    """Connect, refusing (one line, exit 2) a device that is not the model's arm."""
    try:
        info = bridge.connect()
    except IncompatibleFirmware as exc:
        raise UsageError(f"refusing to replay: {exc}") from None
    except BridgeError as exc:
        raise UsageError(f"cannot connect: {exc}") from None
    if info.limits_hash != task.model.limits_hash or info.schema_hash != m.SCHEMA_HASH:
        bridge.close()
        raise UsageError(
            f"refusing to replay: device limits hash {info.limits_hash:08x} / schema "
            f"{info.schema_hash:08x}, model {task.model.limits_hash:08x} / {m.SCHEMA_HASH:08x}"
        )
    return info


def _dry_run(task: ReplayTask, as_json: bool) -> int:
    board = task.board
    plan = [
        {
            "step": mv.step,
            "cell_step": mv.cell_step,
            "cell": mv.cell,
            "rc": list(board.rc(mv.cell)),
            "phase": mv.phase,
            "q_cmd": mv.q_cmd.tolist(),
            "duration": mv.duration,
        }
        for mv in task.moves
    ]
    doc = {
        "board": board.spec(task.start.black),
        "start": list(board.rc(task.start.position)),
        "cells": [list(board.rc(c)) for c in task.cells],
        "moves": plan,
        **task.header,
    }
    if as_json:
        print(json.dumps(doc))
        return 0
    print(
        f"board {doc['board']} start {doc['start']} cells {doc['cells']} "
        f"({len(plan)} moves, {task.header.get('source', '')})",
        file=sys.stderr,
    )
    for row in plan:
        q = " ".join(f"{v:+.6f}" for v in row["q_cmd"])
        print(
            f"{row['step']:4d} cell {row['cell']:3d} {row['phase']:9s} {row['duration']:6.3f} s"
            f"  q_cmd {q}",
            file=sys.stderr,
        )
    return 0


def run(args: argparse.Namespace) -> int:
    if not args.move_time > 0 or args.move_time == float("inf"):
        raise UsageError(f"--move-time must be a positive number, got {args.move_time}")
    if args.baud <= 0:
        raise UsageError("--baud must be positive")
    if not args.dry_run and not args.port:
        raise UsageError("--port is required (sim, or a serial port), unless --dry-run")
    source = load_source(args.run_dir, args.episode)
    scene = scene_for(source.board)
    task = make_task(
        scene, source.board, source.start, source.cells, source.v_b, args.move_time, source.header
    )
    if args.dry_run:
        return _dry_run(task, args.json)
    bridge = open_bridge(args.port, args.baud, scene, args.realtime)
    kind = "sim" if args.port == SIM_PORT else "serial"
    path = args.log or args.run_dir / f"replay-{kind}-{time.strftime('%Y%m%d-%H%M%S')}.jsonl"
    info = connect(bridge, task)
    try:
        with ReplayLog(path) as log:
            result = replay(bridge, info, task, log)
    except BridgeError as exc:
        print(f"minarm replay: failed: {exc} (log: {path})", file=sys.stderr)
        return 1
    finally:
        bridge.close()
    board = task.board
    summary = {
        "log": str(path),
        "bridge": info.kind,
        "port": args.port,
        "steps": result.steps,
        "cells": [list(board.rc(c)) for c in task.cells],
        "visited": [None if c is None else list(board.rc(c)) for c in result.visited],
        "final_board": board.spec(result.final.black),
        "return": result.ret,
        "reissued_steps": result.reissued,
        "resumed_steps": result.resumed,
        "retries": result.retries,
        "wall_s": result.wall_s,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:15s} {value}", file=sys.stderr)
    return 0
