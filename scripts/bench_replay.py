"""Replay acceptance (issues 5 and 10): one run of ~200 cell-waypoint targets replayed through
each stand-in of the arm with a fault about every 20 packets of mixed kinds - the board
emulator (SerialBridge), the Dynamixel Protocol 2.0 bus and the Protocol 1.0 bus
(DynamixelBridge) - each in another process on a real pty, all over the simulator's MuJoCo
arm, and the same targets through SimBridge. Counts duplicated and skipped moves from each
emulator's own record (target 0 / 0) and compares each log with the simulator's (target:
equal, touches and press endings included).

Prints one JSON document on stdout and a short table on stderr.
"""

from __future__ import annotations

import argparse
import difflib
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from bench_link import count_executions

from hw_bridge import messages as m
from hw_bridge.compare import compare_logs
from hw_bridge.dynamixel.bus_file import BusFile, JointServo
from hw_bridge.dynamixel.tables import MODELS
from hw_bridge.emulator.board import Executed
from hw_bridge.replay import LogContents, ReplayLog, ReplayTask, read_log, replay
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board
from learning.reward import default_v_b
from minarm_mj.commands.replay import connect, make_task, open_bridge
from minarm_mj.scene import build_scene

PROTOCOLS = ("board", "dynamixel", "dynamixel-1")


def _serve(link: str, protocol: str, faults: str, seed: int, q: Any, stop: Any) -> None:
    from hw_bridge.emulator.board import BoardEmulator
    from hw_bridge.emulator.bus import BusEmulator
    from minarm_mj.physics_arm import PhysicsArm

    arm = PhysicsArm(build_scene(check_reach=False))
    if protocol == "board":
        emu: Any = BoardEmulator(arm, link, faults=faults, seed=seed)
        q.put(None)
    else:
        emu = BusEmulator(arm, protocol, link, faults=faults, seed=seed)
        q.put([(s.id, s.model.name, s.direction, s.zero) for s in emu.servos])
    emu.start()
    stop.wait()
    emu.stop()
    record = [e.__dict__ for e in emu.record]
    q.put({"record": record, "by_fault": emu.counters.by_fault, "rx": emu.counters.rx_packets})


class EmulatorProcess:
    """One emulator in a spawned child; `mounting` is a bus's drawn truth (its bus file)."""

    def __init__(self, protocol: str, faults: str, seed: int) -> None:
        ctx = mp.get_context("spawn")
        self.link = os.path.join(tempfile.mkdtemp(prefix="minarm-bench-replay-"), "tty")
        self._q, self._stop = ctx.Queue(), ctx.Event()
        args = (self.link, protocol, faults, seed, self._q, self._stop)
        self._proc = ctx.Process(target=_serve, args=args)
        self._proc.start()
        self.mounting = self._q.get(timeout=120)

    def finish(self) -> dict[str, Any]:
        self._stop.set()
        out = self._q.get(timeout=60)
        self._proc.join(timeout=30)
        return out


def _cells(n: int, n_cells: int, start: int, seed: int) -> tuple[int, ...]:
    """n random cells, never the same twice in a row (each then costs exactly 3 MOVEs)."""
    rng = np.random.default_rng(seed)
    cells, last = [], start
    for _ in range(n):
        last = int((last + rng.integers(1, n_cells)) % n_cells)
        cells.append(last)
    return tuple(cells)


def _run(port: str, scene: Any, task: ReplayTask, log: Path, bus: BusFile | None) -> float:
    bridge = open_bridge(port, None, scene, bus=bus)
    info = connect(bridge, task)
    start = time.perf_counter()
    try:
        with ReplayLog(log) as writer:
            replay(bridge, info, task, writer)
    finally:
        bridge.close()
    return time.perf_counter() - start


def _board_counts(record: list[dict[str, Any]], log: LogContents) -> dict[str, int]:
    """Target id -> pose sent, from the log (a move a reset aborted is resent under the next id)."""
    expected = {}
    for s in log.steps:
        pose = tuple(int(v) for v in m.to_urad(np.array(s["q_cmd"])))
        for target_id in (*s["aborted_target_ids"], s["target_id"]):
            expected[target_id] = pose
    return count_executions([Executed(**r) for r in record], expected)


def _bus_counts(record: list[dict[str, Any]], log: LogContents, bus: BusFile, home: Any) -> dict:
    """Per servo: the goals it took with torque on against the replay's executed targets
    (consecutive repeats move nothing): extra ones are duplicated, missing ones skipped."""
    duplicated = skipped = wrong_order = 0
    for k, joint in enumerate(bus.joints):
        seq = [
            round(joint.raw(float(home[k]))),
            *(round(joint.raw(s["q_exec"][k])) for s in log.steps),
        ]
        expected = [t for i, t in enumerate(seq) if i and t != seq[i - 1]]
        taken = [r["goal"] for r in record if r["servo_id"] == joint.servo_id and r["torque"]]
        common = sum(
            b.size for b in difflib.SequenceMatcher(a=expected, b=taken).get_matching_blocks()
        )
        duplicated += len(taken) - common
        skipped += len(expected) - common
        wrong_order += taken != expected and len(taken) == len(expected) == common
    return {"duplicated": duplicated, "skipped": skipped, "out_of_order": wrong_order}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=200, help="MOVEs (3 per cell + 3)")
    parser.add_argument("--fault-every", type=int, default=20)
    parser.add_argument("--move-time", type=float, default=0.5, help="nominal s per cell")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--protocols", default=",".join(PROTOCOLS))
    args = parser.parse_args()
    scene = build_scene()
    board = Board.from_spec(CONFIG_A_SPEC)
    start = board.reset(board.index(*CONFIG_A_START))
    cells = _cells(-(-(args.targets - 3) // 3), board.n_cells, start.position, args.seed)
    task = make_task(
        scene, board, start, cells, default_v_b(board), args.move_time, {"source": "bench"}
    )
    folder = Path(tempfile.mkdtemp(prefix="minarm-bench-replay-"))
    sim_s = _run("sim", scene, task, folder / "sim.jsonl", None)
    sim = read_log(folder / "sim.jsonl")
    results: dict[str, Any] = {}
    faults = f"every={args.fault_every},seed={args.seed}"
    for protocol in args.protocols.split(","):
        emu = EmulatorProcess(protocol, faults, args.seed)
        bus = None
        if emu.mounting is not None:
            joints = tuple(
                JointServo(name, sid, MODELS[model], direction, zero)
                for name, (sid, model, direction, zero) in zip(
                    scene.kin.joint_names, emu.mounting, strict=True
                )
            )
            bus = BusFile(emu.link, 1_000_000, 2 if protocol == "dynamixel" else 1, joints)
        log_path = folder / f"{protocol}.jsonl"
        try:
            wall = _run(emu.link, scene, task, log_path, bus)
            error = None
        except Exception as exc:  # report, and go on with the next protocol
            wall, error = float("nan"), f"{type(exc).__name__}: {exc}"
        out = emu.finish()
        if not log_path.exists():  # refused before the log was opened
            results[protocol] = {"completed": False, "error": error, "faults": out["by_fault"]}
            continue
        log = read_log(log_path)
        counts = (
            _board_counts(out["record"], log)
            if bus is None
            else _bus_counts(out["record"], log, bus, scene.kin.home)
        )
        comparison = compare_logs(log, sim)
        results[protocol] = {
            **counts,
            "completed": log.completed,
            "error": error,
            "steps_logged": len(log.steps),
            "faults_injected": sum(out["by_fault"].values()),
            "faults_by_kind": out["by_fault"],
            "packets_received": out["rx"],
            "compare_equal": comparison.equal,
            "differences": comparison.differences,
            "final_error_rad": comparison.final_error_rad,
            "reissued_steps": len(comparison.reissued["a"]),
            "resent_steps": len(comparison.resent["a"]),
            "recoveries": sum(1 for e in log.events if e.get("event") == "recover"),
            "wall_s": wall,
        }
    result = {
        "targets": len(task.moves),
        "cells": len(cells),
        "fault_every": args.fault_every,
        "move_time": args.move_time,
        "sim_wall_s": sim_s,
        "by_protocol": results,
        "logs": str(folder),
        "load": os.getloadavg(),
        "note": "each emulator in another process on a pty; shared, loaded machine",
    }
    print(json.dumps(result, indent=2))
    every = args.fault_every
    table = [f"{result['targets']} targets ({len(cells)} cells), a fault every ~{every} packets"]
    for protocol, r in results.items():
        if "duplicated" not in r:
            table.append(f"{protocol:12s} FAILED: {r['error']}")
            continue
        table.append(
            f"{protocol:12s} duplicated {r['duplicated']}  skipped {r['skipped']}  faults "
            f"{r['faults_injected']:4d}  vs sim: {'equal' if r['compare_equal'] else 'DIFFERENT'}"
            f"  ({r['wall_s']:.0f} s)"
        )
    print("\n".join(table), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
