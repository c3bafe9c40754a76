"""Replay acceptance (issue 5): ~1000 cell-waypoint targets through the emulator (another
process, real pty, realistic timing off) with a fault every ~20 frames of mixed kinds, and
the same targets through SimBridge; counts duplicated / skipped moves from the emulator's
own record (target 0 / 0) and compares the two replay logs (target: equal).

Prints one JSON document on stdout and a short table on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from bench_link import EmulatorProcess, count_executions

from hw_bridge import messages as m
from hw_bridge.compare import compare_logs
from hw_bridge.replay import LogContents, ReplayLog, ReplayTask, read_log, replay
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board
from learning.reward import default_v_b
from minarm_mj.commands.replay import connect, make_task, open_bridge
from minarm_mj.scene import build_scene


def _cells(n: int, n_cells: int, start: int, seed: int) -> tuple[int, ...]:
    """n random cells, never the same twice in a row (each then costs exactly 3 MOVEs)."""
    rng = np.random.default_rng(seed)
    cells, last = [], start
    for _ in range(n):
        last = int((last + rng.integers(1, n_cells)) % n_cells)
        cells.append(last)
    return tuple(cells)


def _run(port: str, scene: Any, task: ReplayTask, log: Path) -> float:
    bridge = open_bridge(port, 1_000_000, scene)
    info = connect(bridge, task)
    start = time.perf_counter()
    try:
        with ReplayLog(log) as writer:
            replay(bridge, info, task, writer)
    finally:
        bridge.close()
    return time.perf_counter() - start


def _expected(log: LogContents) -> dict[int, tuple[int, ...]]:
    """Target id -> pose sent, from the log (a move a reset aborted is resent under the next id)."""
    out = {}
    for s in log.steps:
        pose = tuple(int(v) for v in m.to_urad(np.array(s["q_cmd"])))
        for target_id in (*s["aborted_target_ids"], s["target_id"]):
            out[target_id] = pose
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=1000, help="MOVEs (3 per cell + 1)")
    parser.add_argument("--fault-every", type=int, default=20)
    parser.add_argument("--move-time", type=float, default=0.1, help="nominal s per cell")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    scene = build_scene()
    board = Board.from_spec(CONFIG_A_SPEC)
    start = board.reset(board.index(*CONFIG_A_START))
    cells = _cells((args.targets - 1) // 3, board.n_cells, start.position, args.seed)
    task = make_task(
        scene, board, start, cells, default_v_b(board), args.move_time, {"source": "bench"}
    )
    folder = Path(tempfile.mkdtemp(prefix="minarm-bench-replay-"))
    sim_s = _run("sim", scene, task, folder / "sim.jsonl")
    emu = EmulatorProcess(faults=f"every={args.fault_every},seed={args.seed}", seed=args.seed)
    serial_s = _run(emu.link, scene, task, folder / "serial.jsonl")
    record = emu.record()
    serial, sim = read_log(folder / "serial.jsonl"), read_log(folder / "sim.jsonl")
    comparison = compare_logs(serial, sim)
    counts = count_executions(record, _expected(serial))
    end = serial.end or {}
    counters = end.get("counters", {})
    result = {
        "targets": len(task.moves),
        "cells": len(cells),
        "fault_every": args.fault_every,
        "move_time": args.move_time,
        **counts,
        "steps_logged": len(serial.steps),
        "record_entries": len(record),
        "reissued_steps": len(comparison.reissued["a"]),
        "resent_steps": len(comparison.resent["a"]),
        "resumed_steps": len(comparison.resumed["a"]),
        "faults_injected": sum(emu.by_fault.values()),
        "faults_by_kind": emu.by_fault,
        "recoveries": counters.get("recoveries"),
        "retransmits": counters.get("link_retransmits"),
        "compare_equal": comparison.equal,
        "differences": comparison.differences,
        "notes": comparison.notes,
        "final_error_rad": comparison.final_error_rad,
        "serial_wall_s": serial_s,
        "sim_wall_s": sim_s,
        "logs": str(folder),
        "note": "emulator in another process on a pty; shared, loaded machine",
    }
    print(json.dumps(result, indent=2))
    table = [
        f"{result['targets']} targets ({len(cells)} cells), {result['faults_injected']} faults"
        f" (every ~{args.fault_every} frames)",
        f"duplicated {counts['duplicated']}  skipped {counts['skipped']}  out of order "
        f"{counts['out_of_order']}  wrong pose {counts['wrong_pose']}",
        f"re-issued {result['reissued_steps']}  resent {result['resent_steps']}  recoveries "
        f"{result['recoveries']}  retransmits {result['retransmits']}",
        f"compare with the simulator: {'equal' if comparison.equal else 'DIFFERENT'}"
        f"  final pose {comparison.final_error_rad:.2g} rad",
        f"wall: emulator {serial_s:.1f} s, simulator {sim_s:.1f} s",
    ]
    print("\n".join(table), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
