"""Replay a cell sequence through any Bridge, and the replay log (HW_LINK.md "Replay log").

The plan is fixed before a bridge is touched: each cell is the simulator's cell move (lift
above where the tip last pressed, transfer above the cell, press), each leg one MOVE to
absolute joint angles from the scene's cell table, so the simulator, the board and a servo
bus receive bit-identical targets. The arm first eases in from wherever it is to the
model's home pose at a capped speed (its duration planned from the measured pose, so a
real arm left anywhere comes home slowly), approaches the hover pose of the start cell and
ends with a retreat to the hover pose of the last pressed cell. A stop request (Ctrl-C)
lets the leg in hand end, stops the arm, and brings it back to rest at the home pose at the
ease-in speed, from a press first straight up to the cell's hover pose (a joint-space path
from the board to home can sweep the tip across it); the log's end record says
"interrupted". Target ids go up by one per MOVE
from the device's last accepted id + 1; a move that a device reset aborted on the way is
sent again (the same absolute pose) under the next id, and the step lists the aborted ids.
Any other abort (STOP, e-stop, watchdog, servo fault) ends the replay: a person decides.

What was touched comes from the device's touch events and the measured pose (the model's
cell footprints); in a step that needed a recovery, where events may be late or lost with a
reset, from the measured pose by the model's touch rule (flagged). Board, reward and the
miss rule are those of the MuJoCo back end (a miss leaves the state as it was, costs v_b).

The log is JSONL, one self-contained record per line, each written with one write and
flushed, so a crash leaves at most a truncated last line, which `read_log` drops.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from hw_bridge.bridge import ArmConfig, Bridge, DeviceInfo, MoveAck, MoveDone
from hw_bridge.errors import BridgeError
from hw_bridge.messages import DoneResult, EventKind
from ik.trajectory import cell_move_legs
from learning.board import Board, State
from learning.reward import step as board_step
from learning.runs import git_commit

SCHEMA = "minarm-replay/1"
EASE_IN, APPROACH, LIFT, TRANSFER, PRESS, RETREAT = (
    "ease_in", "approach", "lift", "transfer", "press", "retreat",
)  # fmt: skip
REST = "rest"  # after a stop request: back to the home pose
MAX_RESENDS = 3  # a step whose move device resets abort more often than this fails
EASE_SPEED = 0.25  # rad/s: the fastest joint's peak speed on the ease-in and the way to rest
EASE_MIN_S = 1.0  # the ease-in never takes less (a zero-length ease-in still takes this)


def ease_duration(q_from: np.ndarray, q_to: np.ndarray) -> float:
    """Seconds for a minimum-jerk move whose fastest joint peaks at EASE_SPEED, rounded up
    to 0.1 s (so a pose read a tick apart plans the same ease-in)."""
    peak = 1.875 * float(np.max(np.abs(np.asarray(q_to) - np.asarray(q_from)), initial=0.0))
    return max(EASE_MIN_S, math.ceil(peak / EASE_SPEED * 10 - 1e-9) / 10)


class ReplayError(BridgeError):
    """The replay could not go on: a move refused or aborted (the log says which)."""


class ReplayLogError(ValueError):
    """A replay log that cannot be read (one-line message)."""


# ---- the plan ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlannedMove:
    step: int  # 1-based MOVE index
    cell_step: int  # 0 = approach, k = k-th cell of the sequence
    cell: int
    phase: str
    q_cmd: np.ndarray
    duration: float  # nominal seconds; the device stretches to its velocity limits


def plan_moves(
    hover: np.ndarray,
    touch: np.ndarray,
    start_cell: int,
    cells: Sequence[int],
    move_time: float,
    phases: Sequence[float],
    home: np.ndarray,
) -> list[PlannedMove]:
    """Ease-in to `home`, approach, then lift -> transfer -> press per cell, then retreat
    (see module doc); the ease-in's duration is a placeholder until the pose is measured."""
    if not move_time > 0:
        raise ValueError(f"move time must be positive, got {move_time}")
    n = len(hover)
    for c in (start_cell, *cells):
        if not 0 <= c < n:
            raise ValueError(f"cell {c} is not on the {n}-cell board")
    moves = [
        PlannedMove(1, 0, start_cell, EASE_IN, np.asarray(home, dtype=float).copy(), EASE_MIN_S),
        PlannedMove(2, 0, start_cell, APPROACH, hover[start_cell].copy(), move_time),
    ]
    names = (LIFT, TRANSFER, PRESS)
    setpoint, lift = hover[start_cell], hover[start_cell]
    for k, cell in enumerate(cells, start=1):
        points = [setpoint, lift, hover[cell], touch[cell]]
        for phase, q, duration in cell_move_legs(points, move_time, phases):
            moves.append(PlannedMove(len(moves) + 1, k, cell, names[phase], q.copy(), duration))
        setpoint, lift = touch[cell], hover[cell]
    if cells:
        last = cells[-1]
        moves.append(
            PlannedMove(
                len(moves) + 1, len(cells), last, RETREAT, hover[last].copy(), move_time * phases[0]
            )
        )
    return moves


@dataclass(frozen=True)
class CellGrid:
    """Cell footprints in the table plane: which cell the tip is over."""

    centres: np.ndarray  # (n, 2) metres
    half: np.ndarray  # (n, 2) half sizes

    def locate(self, xy: np.ndarray) -> int | None:
        inside = np.all(np.abs(np.asarray(xy)[:2] - self.centres) <= self.half, axis=1)
        hits = np.flatnonzero(inside)
        return int(hits[0]) if len(hits) else None


@dataclass(eq=False)
class ReplayTask:
    """Everything a replay needs besides the bridge; `header` holds what identifies it."""

    board: Board
    start: State
    v_b: float
    cells: tuple[int, ...]
    moves: list[PlannedMove]
    model: ArmConfig  # the model's arm: touch rule and forward kinematics
    grid: CellGrid
    header: dict[str, Any] = field(default_factory=dict)


# ---- the log ----------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


class ReplayLog:
    """Append-only JSONL writer: one record per line, flushed per line."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._file: IO[str] | None = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(path, "w", encoding="utf-8")  # noqa: SIM115  (closed in close)

    def write(self, record: dict[str, Any]) -> None:
        if self._file is None:
            return
        self._file.write(json.dumps(_plain(record), separators=(",", ":")) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None and not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()

    def __enter__(self) -> ReplayLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class LogContents:
    header: dict[str, Any]
    steps: list[dict[str, Any]]
    events: list[dict[str, Any]]  # device events and link events, in order
    end: dict[str, Any] | None  # None: the replay did not finish writing (crash)
    truncated: bool  # the last line was cut short and was dropped

    @property
    def completed(self) -> bool:
        return self.end is not None and self.end.get("status") == "completed"


def read_log(path: Path) -> LogContents:
    """A replay log; a truncated last line is dropped (and reported), any other bad line,
    a missing header or another schema is a ReplayLogError."""
    try:
        text = Path(path).read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise ReplayLogError(f"{path}: cannot read ({exc.strerror or exc})") from None
    lines = text.split("\n")
    tail = lines.pop()  # "" when the file ends with a newline
    truncated = tail != ""
    records = []
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            raise ReplayLogError(f"{path}:{number}: not a JSON record") from None
        if not isinstance(record, dict) or "type" not in record:
            raise ReplayLogError(f"{path}:{number}: not a replay log record")
        records.append(record)
    if not records or records[0]["type"] != "header":
        raise ReplayLogError(f"{path}: no replay log header")
    header = records[0]
    if header.get("schema") != SCHEMA:
        raise ReplayLogError(f"{path}: schema {header.get('schema')!r}, expected {SCHEMA!r}")
    steps = [r for r in records if r["type"] == "step"]
    events = [r for r in records if r["type"] in ("event", "link")]
    ends = [r for r in records if r["type"] == "end"]
    return LogContents(header, steps, events, ends[-1] if ends else None, truncated)


def device_header(info: DeviceInfo) -> dict[str, Any]:
    return {
        "kind": info.kind,
        "resolution_rad": info.resolution_rad,
        "touch": info.touch,
        "port": info.port,
        "baud": info.baud,
        "protocol": info.protocol,
        "firmware": ".".join(map(str, info.firmware)),
        "schema_hash": f"{info.schema_hash:08x}",
        "boot_id": info.boot_id,
        "limits_hash": f"{info.limits_hash:08x}",
        "reset_cause": int(info.reset_cause),
    }


# ---- running it ---------------------------------------------------------------------------------


@dataclass
class ReplayResult:
    steps: int
    visited: list[int | None]  # the touched cell of every press (None: a miss)
    final: State
    ret: float
    reissued: list[int]  # steps whose pose was re-issued after a cold reset
    resumed: list[int]  # steps whose answer came after a reconnect or reset
    resent: list[int]  # steps sent again under a new target id after a reset aborted them
    retries: int
    wall_s: float


class _Replay:
    def __init__(self, bridge: Bridge, info: DeviceInfo, task: ReplayTask, log: ReplayLog):
        self.bridge, self.info, self.task, self.log = bridge, info, task, log
        self.senses_touch = info.touch == "contact"
        self.steps_done = 0
        self._link_seen = 0
        self._boot = info.boot_id
        st = bridge.status()
        self.base = self.next_id = st.last_target + 1
        self.touching = task.model.touching(st.q_measured)
        self.state = task.start
        self.last_move: PlannedMove | None = None  # the last leg completed
        self.ret = 0.0
        self.visited: list[int | None] = []
        self.reissued: list[int] = []
        self.resumed: list[int] = []
        self.resent: list[int] = []
        self.retries = 0

    def link_events(self, step: int) -> int:
        """Write the bridge's new link log entries; return how many were recoveries."""
        entries: list[dict[str, Any]] = getattr(self.bridge, "log", [])
        new = entries[self._link_seen :]
        self._link_seen += len(new)  # the heartbeat thread may append meanwhile
        for entry in new:
            self.log.write({"type": "link", "step": step, **entry})
        return sum(1 for e in new if e.get("event") == "recover")

    def device_events(self, step: int) -> list[EventKind]:
        kinds = []
        for ev in self.bridge.events():
            kinds.append(ev.kind)
            self.log.write(
                {
                    "type": "event",
                    "step": step,
                    "kind": ev.kind.name.lower(),
                    "device_time": ev.device_time,
                    "arg": ev.arg,
                    "q_measured": ev.q_measured,
                }
            )
        return kinds

    def run(self, moves: Sequence[PlannedMove], stop: threading.Event) -> bool:
        """Every move, or until `stop` is set; False when stopped early."""
        self.device_events(0)
        self.link_events(0)
        for mv in moves:
            if stop.is_set():
                return False
            if mv.phase == EASE_IN:
                q = self.bridge.status().q_measured  # the ease-in is timed from the pose
                mv = dataclasses.replace(mv, duration=ease_duration(q, mv.q_cmd))
            self.step(mv)
            self.steps_done = mv.step
            self.last_move = mv
        return True

    def to_rest(self, step: int) -> None:
        """Stop, then back to the home pose at the ease-in speed (after a stop request);
        from a press, first up to the hover pose of that cell (its transfer's target)."""
        self.bridge.stop()
        last = self.last_move
        poses = [(-1, np.asarray(self.task.model.home, float))]
        if last is not None and last.phase == PRESS:
            hover = next(
                mv.q_cmd
                for mv in reversed(self.task.moves[: last.step - 1])
                if mv.phase == TRANSFER and mv.cell == last.cell
            )
            poses.insert(0, (last.cell, hover))
        for k, (cell, pose) in enumerate(poses):
            q = self.bridge.status().q_measured
            self.step(PlannedMove(step + k, -1, cell, REST, pose, ease_duration(q, pose)))

    def _send(self, mv: PlannedMove, record: dict[str, Any]) -> tuple[MoveAck, MoveDone]:
        """One MOVE with a fresh target id, answered and completed; refused -> ReplayError."""
        target_id = self.next_id
        self.next_id += 1
        ack = self.bridge.move(target_id, mv.q_cmd, mv.duration)
        record.update(
            target_id=target_id,
            ack=ack.status.value,
            q_exec=ack.q_exec,
            duration=ack.duration,
            retries=record.get("retries", 0) + ack.retries,
        )
        if not ack.accepted:
            self.link_events(mv.step)
            self.log.write(record)
            why = f" ({ack.reason})" if ack.reason else ""
            raise ReplayError(
                f"step {mv.step} ({mv.phase} cell {mv.cell}): {ack.status.value}{why}"
            )
        return ack, self.bridge.wait_done(target_id)

    def step(self, mv: PlannedMove) -> None:
        t0 = time.perf_counter()
        what = f"step {mv.step} ({mv.phase} cell {mv.cell})"
        record: dict[str, Any] = {
            "type": "step",
            "step": mv.step,
            "cell_step": mv.cell_step,
            "cell": mv.cell,
            "phase": mv.phase,
            "q_cmd": mv.q_cmd,
            "duration_cmd": mv.duration,
        }
        boot = self._boot
        aborted: list[int] = []
        ack, done = self._send(mv, record)
        while done.result == DoneResult.ABORTED:
            st = self.bridge.status()
            if st.boot_id == boot:  # STOP, e-stop, watchdog or a servo fault: a person decides
                self.link_events(mv.step)
                self.log.write({**record, "done": "aborted", "q_measured": st.q_measured})
                raise ReplayError(f"{what}: move aborted ({st.faults!r})")
            if len(aborted) >= MAX_RESENDS:
                raise ReplayError(f"{what}: aborted by {len(aborted) + 1} device resets")
            # a warm reset stopped the arm on the way: the same absolute pose, a new id
            aborted.append(done.target_id)
            boot = st.boot_id
            ack, done = self._send(mv, record)
        kinds = self.device_events(mv.step)
        st = self.bridge.status()  # re-read measured joints: after a recovery, trust nothing else
        recoveries = self.link_events(mv.step)
        boot_change = st.boot_id != self._boot
        self._boot = st.boot_id
        reissued = ack.reissued or done.reissued
        resumed = ack.recovered or done.from_status
        recovered = bool(recoveries or record["retries"] or reissued or resumed or boot_change)
        touches = [k for k in kinds if k in (EventKind.TOUCH_DOWN, EventKind.TOUCH_UP)]
        if touches:
            self.touching = touches[-1] == EventKind.TOUCH_DOWN
        # after a recovery a press's own event may be late, or lost with a reset (a device
        # that senses no touch infers it from the pose itself, knowing more than we do)
        touch_from_pose = self.senses_touch and recovered and (mv.phase == PRESS or not touches)
        if touch_from_pose:
            self.touching = self.task.model.touching(st.q_measured)
        record.update(
            done=done.result.name.lower(),
            q_measured=st.q_measured,
            device_time=done.device_time,
            touching=self.touching,
            touch=None,
            board_after=None,
            position_after=None,
            reward=None,
            reissued=reissued,
            resumed=resumed,
            aborted_target_ids=aborted,
            boot_change=boot_change,
            recoveries=recoveries,
            touch_from_pose=touch_from_pose,
        )
        if mv.phase == PRESS:
            self._score(record, st.q_measured)
        self.retries += record["retries"] + recoveries
        for flag, steps in (
            (reissued, self.reissued),
            (resumed, self.resumed),
            (aborted, self.resent),
        ):
            if flag:
                steps.append(mv.step)
        record["wall_s"] = time.perf_counter() - t0
        self.log.write(record)

    def _score(self, record: dict[str, Any], q: np.ndarray) -> None:
        task = self.task
        touched = None
        if self.touching and task.model.fk is not None:
            touched = task.grid.locate(task.model.fk(q))
        if touched is None:
            reward = -task.v_b  # a miss: nothing changes, the move was wasted
        else:
            self.state, reward, _ = board_step(task.board, self.state, touched, task.v_b)
        self.ret += reward
        self.visited.append(touched)
        record.update(
            touch=touched,
            board_after=task.board.spec(self.state.black),
            position_after=self.state.position,
            reward=reward,
        )


class ReplayInterrupted(ReplayError):
    """A stop request ended the replay; the arm was brought back to rest."""


def replay(
    bridge: Bridge,
    info: DeviceInfo,
    task: ReplayTask,
    log: ReplayLog,
    stop: threading.Event | None = None,
) -> ReplayResult:
    """Run the task's moves on a connected bridge, writing every record as it happens.

    Bridge errors and ReplayError propagate after an `end` record that names them; a set
    `stop` ends the replay at the next step with the arm back at rest (ReplayInterrupted)."""
    stop = stop or threading.Event()
    t0 = time.perf_counter()
    board = task.board
    header = {
        "type": "header",
        "schema": SCHEMA,
        "git_commit": git_commit(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "bridge": device_header(info),
        "model_limits_hash": f"{task.model.limits_hash:08x}",
        "board": board.spec(task.start.black),
        "rows": board.rows,
        "cols": board.cols,
        "start": list(board.rc(task.start.position)),
        "v_b": task.v_b,
        "cells": list(task.cells),
        **task.header,
    }
    run = _Replay(bridge, info, task, log)
    header["first_target_id"] = run.base
    log.write(header)
    try:
        finished = run.run(task.moves, stop)
        if not finished:
            done = run.steps_done
            run.to_rest(len(task.moves) + 1)
            log.write({"type": "end", "status": "interrupted", "steps": done, "rest": True})
            raise ReplayInterrupted(f"stopped after step {done} of {len(task.moves)}; arm at rest")
    except ReplayInterrupted:
        raise
    except (BridgeError, OSError) as exc:
        run.link_events(-1)
        log.write({"type": "end", "status": "failed", "error": f"{type(exc).__name__}: {exc}"})
        raise
    result = ReplayResult(
        len(task.moves),
        run.visited,
        run.state,
        run.ret,
        run.reissued,
        run.resumed,
        run.resent,
        run.retries,
        time.perf_counter() - t0,
    )
    st = bridge.status()
    log.write(
        {
            "type": "end",
            "status": "completed",
            "steps": result.steps,
            "visited": result.visited,
            "final_board": board.spec(result.final.black),
            "final_position": result.final.position,
            "return": result.ret,
            "reissued_steps": result.reissued,
            "resumed_steps": result.resumed,
            "resent_steps": result.resent,
            "retries": result.retries,
            "q_measured": st.q_measured,
            "counters": st.counters,
            "wall_s": result.wall_s,
        }
    )
    return result
