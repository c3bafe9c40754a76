"""`minarm replay`: a run's greedy sequence (or a recorded training episode) on the simulated
arm (`--port sim`), the board (`--port /dev/ttyUSB0`) or a Dynamixel servo bus (`--port
/dev/ttyUSB0 --bus BUS.toml`), through IK and the same Bridge calls, writing the replay log
(hw_bridge.replay; schema in docs/protocol.md, "Replay log").

The joint targets come from the scene's cell table for the run's board, so they are the
same bit for bit whatever the bridge. Everything that can be checked is checked before a
port is opened (move time, bus file), and a device that is not the model's arm (limits
hash, message schema; on a bus: missing servo, wrong model, hardware error, limits) is
refused before anything moves (exit 2). The arm eases in to the home pose first; Ctrl-C
lets the current leg end, stops and returns to rest (exit 130; a second Ctrl-C cuts the
servos' torque). Exit 1: the replay started but could not finish (the log's `end` record
says why).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hw_bridge import messages as m
from hw_bridge.bridge import MAX_DURATION_MS, Bridge, DeviceInfo
from hw_bridge.dynamixel.bridge import MAX_PROFILE_MS, DynamixelBridge
from hw_bridge.dynamixel.bus_file import SDK_BAUDS, BusFile, read_bus
from hw_bridge.errors import BridgeError, BusError, IncompatibleFirmware
from hw_bridge.replay import (
    CellGrid,
    ReplayInterrupted,
    ReplayLog,
    ReplayTask,
    ease_duration,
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
from minarm_mj.physics_arm import scene_arm_config
from minarm_mj.scene import BoardLayout, Scene, build_scene
from minarm_mj.sim_bridge import SimBridge

NAME = "replay"
HELP = "Replay a run's greedy sequence (or an episode) on the simulator or the board; log it."
SIM_PORT = "sim"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder of minarm train")
    parser.add_argument(
        "--port",
        metavar="PATH",
        help="'sim' for the simulated arm, else the board's (or with --bus the servo bus's) "
        "serial port, e.g. /dev/ttyUSB0",
    )
    parser.add_argument(
        "--bus",
        type=Path,
        metavar="BUS.toml",
        help="drive a Dynamixel servo bus described by this bus file (minarm calibrate)",
    )
    parser.add_argument(
        "--baud",
        type=int,
        default=None,
        help="serial baud rate (board: 1000000; bus: the bus file's)",
    )
    parser.add_argument(
        "--move-time",
        type=float,
        default=1.0,
        help=f"seconds per cell move, nominal (1.0; at most {MAX_DURATION_MS // 1000})",
    )
    parser.add_argument(
        "--log",
        type=Path,
        metavar="FILE.jsonl",
        help="replay log to write (default RUN_DIR/replay-<sim|serial|bus>-<time>.jsonl)",
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="print the plan (cells, q_cmd) and move nothing; with --bus, read the servos "
        "first (nothing is written to them)",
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
    home = scene.kin.home
    moves = plan_moves(table.hover, table.touch, start.position, cells, move_time, PHASES, home)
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


def open_bridge(
    port: str,
    baud: int | None,
    scene: Scene,
    realtime: bool = False,
    bus: BusFile | None = None,
) -> Bridge:
    """SimBridge for 'sim'; DynamixelBridge with a bus file; else a SerialBridge; the last
    two insist on the model's limits."""
    if port == SIM_PORT:
        return SimBridge(scene, realtime=realtime)
    if bus is not None:
        return DynamixelBridge(bus, scene_arm_config(scene), port=port, baud=baud)
    return SerialBridge(port, baud or 1_000_000, config=scene_arm_config(scene))


def connect(bridge: Bridge, task: ReplayTask) -> DeviceInfo:
    """Connect, refusing (one line, exit 2) a device that is not the model's arm."""
    try:
        info = bridge.connect()
    except (IncompatibleFirmware, BusError) as exc:
        raise UsageError(f"refusing to replay: {exc}") from None
    except BridgeError as exc:
        raise UsageError(f"cannot connect: {exc}") from None
    schema_ok = info.kind != "serial" or info.schema_hash == m.SCHEMA_HASH
    if info.limits_hash != task.model.limits_hash or not schema_ok:
        bridge.close()
        raise UsageError(
            f"refusing to replay: device limits hash {info.limits_hash:08x} / schema "
            f"{info.schema_hash:08x}, model {task.model.limits_hash:08x} / {m.SCHEMA_HASH:08x}"
        )
    return info


def _dry_run(task: ReplayTask, as_json: bool, servos: dict[str, object] | None = None) -> int:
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
    if servos is not None:
        home = task.model.home
        doc["servos"] = servos
        doc["ease_in_s"] = ease_duration(np.asarray(servos["q_measured"]), home)
    if as_json:
        print(json.dumps(doc))
        return 0
    if servos is not None:
        q = " ".join(f"{v:+.4f}" for v in servos["q_measured"])  # type: ignore[attr-defined]
        print(
            f"servos {servos['servos']} read, nothing written; measured q {q}; "
            f"the ease-in to home would take {doc['ease_in_s']:.1f} s",
            file=sys.stderr,
        )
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


def _check_options(args: argparse.Namespace) -> BusFile | None:
    """Everything that can be refused without a port (one line, exit 2); the bus file."""
    longest = MAX_PROFILE_MS / 1e3 if args.bus else MAX_DURATION_MS / 1e3
    least = 0.001 / min(PHASES)  # every leg at least one whole millisecond
    if not (math.isfinite(args.move_time) and least <= args.move_time <= longest):
        raise UsageError(
            f"--move-time must be {least:g}..{longest:g} s (every leg one servo profile), "
            f"got {args.move_time}"
        )
    if args.baud is not None and args.baud <= 0:
        raise UsageError("--baud must be positive")
    if args.baud is not None and args.bus and args.baud not in SDK_BAUDS:
        raise UsageError(f"--baud {args.baud} is not a rate the Dynamixel SDK can set")
    if not args.dry_run and not args.port and not args.bus:
        raise UsageError("--port is required (sim, or a serial port), unless --dry-run")
    if args.bus is None:
        return None
    if args.port == SIM_PORT:
        raise UsageError("--bus drives a servo bus: give its serial port, not 'sim'")
    return read_bus(args.bus)  # BusFileError: a ValueError, one line


def _interruptible() -> threading.Event:
    """Ctrl-C sets the event (the replay stops at the next leg and returns to rest); a
    second Ctrl-C raises KeyboardInterrupt as usual (the e-stop path)."""
    stop = threading.Event()

    def on_sigint(signum: int, frame: object) -> None:
        if stop.is_set():
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        stop.set()
        print("minarm replay: stopping after this leg, then back to rest", file=sys.stderr)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, on_sigint)
    return stop


def run(args: argparse.Namespace) -> int:
    bus = _check_options(args)
    source = load_source(args.run_dir, args.episode)
    scene = scene_for(source.board)
    task = make_task(
        scene, source.board, source.start, source.cells, source.v_b, args.move_time, source.header
    )
    port = args.port or (bus.port if bus else None)
    if args.dry_run:
        if bus is None or port is None:
            return _dry_run(task, args.json)
        reader = DynamixelBridge(bus, task.model, port=port, baud=args.baud)
        try:
            servos = reader.inspect()
        except BridgeError as exc:
            raise UsageError(f"cannot read the servos: {exc}") from None
        return _dry_run(task, args.json, servos)
    assert port is not None
    bridge = open_bridge(port, args.baud, scene, args.realtime, bus)
    kind = "sim" if port == SIM_PORT else ("bus" if bus else "serial")
    path = args.log or args.run_dir / f"replay-{kind}-{time.strftime('%Y%m%d-%H%M%S')}.jsonl"
    info = connect(bridge, task)
    stop = _interruptible()
    try:
        with ReplayLog(path) as log:
            result = replay(bridge, info, task, log, stop)
    except ReplayInterrupted as exc:
        print(f"minarm replay: {exc} (log: {path})", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        bridge.estop()
        print(f"minarm replay: interrupted twice: torque off (log: {path})", file=sys.stderr)
        return 130
    except BridgeError as exc:
        print(f"minarm replay: failed: {exc} (log: {path})", file=sys.stderr)
        return 1
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.default_int_handler)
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
