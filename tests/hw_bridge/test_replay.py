"""Replay of a small run through SimBridge and SerialBridge + emulator, the replay log, and
`minarm compare`: in process, with faults, and end to end through the CLI."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hw_bridge import messages as m
from hw_bridge.bridge import ArmConfig
from hw_bridge.compare import compare_logs
from hw_bridge.emulator.board import BoardEmulator
from hw_bridge.replay import (
    PRESS,
    LogContents,
    ReplayLog,
    ReplayLogError,
    ReplayTask,
    plan_moves,
    read_log,
    replay,
)
from ik.trajectory import CELL_MOVE_PHASES as PHASES
from learning.board import Board
from minarm_mj.cli import main
from minarm_mj.commands.replay import connect, make_task, open_bridge
from minarm_mj.physics_arm import model_arm_config
from minarm_mj.scene import Scene
from minarm_mj.simulator import Simulator
from tests.hw_bridge.conftest import MOVE_TIME, assert_exactly_once, physics_arm, true_bus
from tests.hw_bridge.conftest import cli as _cli
from tests.hw_bridge.conftest import replay_to as _replay


def assert_log_executed_once(record: list, log: LogContents) -> int:
    """The emulator's own record against the log: every target id the replay used (a move a
    reset aborted is sent again under the next id) ran once, in order, with its q_cmd."""
    poses = [s["q_cmd"] for s in log.steps for _ in range(1 + len(s["aborted_target_ids"]))]
    return assert_exactly_once(record, np.array(poses), log.header["first_target_id"])


def test_plan_follows_the_simulators_cell_move(scene: Scene) -> None:
    """The replay's legs are the simulator's own lift -> transfer -> press waypoints, with its
    shares of the move time (5 s per cell: nothing is stretched)."""
    table = scene.cell_table
    cells = [7, 7, 4]
    sim = Simulator(scene, move_time=5.0)
    sim.rest_above(6)
    moves = plan_moves(table.hover, table.touch, 6, cells, 5.0, PHASES, scene.kin.home)
    assert [mv.phase for mv in moves[:2]] == ["ease_in", "approach"]
    assert moves[-1].phase == "retreat" and np.array_equal(moves[0].q_cmd, scene.kin.home)
    assert np.array_equal(moves[-1].q_cmd, table.hover[4])
    for k, cell in enumerate(cells, start=1):
        trajectory = sim.press_trajectory(table.hover[cell], table.touch[cell])
        mine = [mv for mv in moves if mv.cell_step == k and mv.phase != "retreat"]
        assert [mv.phase for mv in mine][-1] == PRESS
        assert np.array_equal([mv.q_cmd for mv in mine], [s.q1 for s in trajectory.segments])
        assert np.allclose([mv.duration for mv in mine], [s.duration for s in trajectory.segments])
        sim.execute_cell(cell)


def test_sim_board_and_bus_replays_of_one_run_compare_equal(
    short_run_dir: Path,
    scene: Scene,
    short_task: ReplayTask,
    make_emulator,
    make_bus,
    tmp_path: Path,
) -> None:
    task = short_task
    emu = make_emulator(arm=physics_arm())
    bus_emu = make_bus("dynamixel")
    _replay(emu.port, scene, task, tmp_path / "serial.jsonl")
    _replay("sim", scene, task, tmp_path / "sim.jsonl")
    _replay(bus_emu.port, scene, task, tmp_path / "bus.jsonl", true_bus(bus_emu))
    a, b = read_log(tmp_path / "serial.jsonl"), read_log(tmp_path / "sim.jsonl")
    bus = read_log(tmp_path / "bus.jsonl")
    for x, y in ((a, bus), (b, bus)):  # one physics behind all three: one replay
        result = compare_logs(x, y)
        assert result.equal, result.differences
    assert assert_log_executed_once(emu.record, a) == 0
    assert [s["target_id"] for s in a.steps] == list(range(1, len(task.moves) + 1))
    assert a.completed and b.completed and not a.truncated
    assert a.header["bridge"]["kind"] == "serial" and b.header["bridge"]["kind"] == "sim"
    assert a.header["policy_hash"] == b.header["policy_hash"]
    presses = [s for s in b.steps if s["phase"] == PRESS]
    assert [s["touch"] for s in presses] == list(task.cells)  # every press hit its cell
    assert {s["done"] for s in presses} <= {"stall", "timeout"}  # held by the cell: contact
    assert [s["done"] for s in a.steps] == [s["done"] for s in b.steps]
    summary = json.loads((short_run_dir / "summary.json").read_text())
    assert b.end["final_board"] == task.board.spec(0)
    assert b.end["return"] == summary["greedy_return"]  # what training found, on the arm
    result = compare_logs(a, b)
    assert result.equal, result.differences
    assert result.reissued == {"a": [], "b": []}
    # and a replay that went elsewhere is told apart
    other = make_task(scene, task.board, task.start, task.cells[:-1], task.v_b, MOVE_TIME)
    _replay("sim", scene, other, tmp_path / "short.jsonl")
    worse = compare_logs(a, read_log(tmp_path / "short.jsonl"))
    assert not worse.equal and any("cells" in d for d in worse.differences)


def test_replay_with_faults_compares_equal_and_lists_reissues(
    scene: Scene, short_task: ReplayTask, make_emulator, tmp_path: Path
) -> None:
    task = short_task
    # every kind of the matrix a pty can express but "gone", about every 8th frame
    emu = make_emulator(arm=physics_arm(), faults="every=8,seed=4")
    _replay(emu.port, scene, task, tmp_path / "faults.jsonl")
    _replay("sim", scene, task, tmp_path / "sim.jsonl")
    a = read_log(tmp_path / "faults.jsonl")
    reissues = assert_log_executed_once(emu.record, a)
    assert emu.counters.faults >= 5
    result = compare_logs(a, read_log(tmp_path / "sim.jsonl"))
    assert result.equal, result.differences
    step_of = {t: s["step"] for s in a.steps for t in (s["target_id"], *s["aborted_target_ids"])}
    flagged = sorted({step_of[e.target_id] for e in emu.record if e.reissue})
    assert result.reissued["a"] == flagged and reissues <= len(flagged)  # repeats are flagged
    assert any(e.get("event") == "recover" for e in a.events)


def test_cli_end_to_end_emulator_replay_compare(short_run_dir: Path, tmp_path: Path) -> None:
    run_dir = short_run_dir
    link = tmp_path / "ttyMINARM"
    cli = [sys.executable, "-m", "minarm_mj.cli"]
    emulator = subprocess.Popen(
        [*cli, "emulator", "--link", str(link), "--faults", "every=20,seed=2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        assert emulator.stdout is not None
        assert emulator.stdout.readline().decode().strip() == str(link)
        common = [str(run_dir), "--move-time", str(MOVE_TIME), "--json"]
        for port, log in ((str(link), "a.jsonl"), ("sim", "b.jsonl")):
            out = subprocess.run(
                [*cli, "replay", *common, "--port", port, "--log", str(tmp_path / log)],
                capture_output=True, text=True, timeout=120,
            )  # fmt: skip
            assert out.returncode == 0, out.stderr
            assert json.loads(out.stdout)["final_board"] == "WW/WW/WW/WW"
    finally:
        emulator.terminate()
        _, err = emulator.communicate(timeout=20)
    steps = len(read_log(tmp_path / "b.jsonl").steps)
    executed, injected = re.search(r"(\d+) moves executed, (\d+) faults", err.decode()).groups()
    assert int(executed) >= steps and int(injected) > 0
    out = subprocess.run(
        [*cli, "compare", str(tmp_path / "a.jsonl"), str(tmp_path / "b.jsonl"), "--json"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    doc = json.loads(out.stdout)
    assert doc["equal"] and doc["steps"] == steps and doc["final_error_rad"] <= 1e-3


def _foreign_config() -> ArmConfig:
    model = model_arm_config()
    return ArmConfig(
        model.joint_names, model.lower, model.upper, model.velocity_limit * 2, model.home
    )


@pytest.mark.parametrize("mismatch", ["limits", "schema"])
def test_a_foreign_device_is_refused_before_anything_moves(
    mismatch: str, run_dir: Path, make_emulator, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    if mismatch == "limits":
        emu: BoardEmulator = make_emulator(config=_foreign_config())
    else:
        emu = make_emulator(config=model_arm_config(), schema_hash=m.SCHEMA_HASH ^ 1)
    log = tmp_path / "refused.jsonl"
    code = main(["replay", str(run_dir), "--port", emu.port, "--log", str(log)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith("minarm replay: error: refusing to replay:")
    assert ("limits hash" if mismatch == "limits" else "schema") in err
    assert emu.record == [] and not log.exists()


def test_dry_run_prints_the_plan_and_moves_nothing(run_dir: Path, task: ReplayTask) -> None:
    code, out = _cli("replay", str(run_dir), "--dry-run", "--move-time", str(MOVE_TIME), "--json")
    doc = json.loads(out)
    assert code == 0 and [tuple(rc) for rc in doc["cells"]] == [
        task.board.rc(c) for c in task.cells
    ]
    assert [mv["q_cmd"] for mv in doc["moves"]] == [mv.q_cmd.tolist() for mv in task.moves]
    target_ids = [mv["step"] for mv in doc["moves"]]
    assert target_ids == list(range(1, len(task.moves) + 1))


def test_truncated_last_line_is_dropped_and_a_bad_line_refused(
    scene: Scene, task: ReplayTask, tmp_path: Path
) -> None:
    full = tmp_path / "full.jsonl"
    _replay("sim", scene, task, full)
    text = full.read_text()
    cut = tmp_path / "cut.jsonl"
    cut.write_text(text[: len(text) - 40])  # a crash in the middle of the end record
    log = read_log(cut)
    assert log.truncated and log.end is None and len(log.steps) == len(task.moves)
    code, out = _cli("compare", str(full), str(cut), "--json")
    doc = json.loads(out)
    assert code == 1 and doc["truncated"] == {"a": False, "b": True}
    assert any("did not complete (truncated)" in d for d in doc["differences"])
    lines = text.splitlines(keepends=True)
    bad = tmp_path / "bad.jsonl"
    bad.write_text("".join(lines[:3]) + lines[3][:20] + "\n" + "".join(lines[4:]))
    with pytest.raises(ReplayLogError, match=r"bad\.jsonl:4: not a JSON record"):
        read_log(bad)
    assert _cli("compare", str(full), str(bad))[0] == 2


def test_a_recorded_episode_replays_its_commanded_cells(tmp_path: Path) -> None:
    from minarm_mj.moves import MOVES, read_moves

    folder = tmp_path / "arm"
    code, _ = _cli(
        "train", "--backend", "mujoco", "--agent", "factored", "--actions", "8",
        "--out", str(folder), "--no-plots", "--json",
    )  # fmt: skip
    assert code == 0
    code, out = _cli("replay", str(folder), "--episode", "0", "--dry-run", "--json")
    doc = json.loads(out)
    board = Board.from_spec(doc["board"])
    commanded = read_moves(folder / MOVES).episode_actions(0)
    assert code == 0 and doc["source"] == "episode 0"
    assert [board.index(*rc) for rc in doc["cells"]] == commanded
    code, out = _cli("replay", str(folder), "--episode", "7", "--dry-run")
    assert code == 2


def test_link_entries_appended_meanwhile_are_not_lost(tmp_path: Path) -> None:
    """The heartbeat thread appends to the bridge's log while the replay copies it."""
    from hw_bridge.replay import _Replay

    class GrowingLog(list):
        def __getitem__(self, index):  # another thread appends right after our slice
            out = super().__getitem__(index)
            if isinstance(index, slice) and len(self) < 3:
                self.append({"event": "recover", "n": len(self)})
            return out

    run = object.__new__(_Replay)
    run.bridge = type("B", (), {"log": GrowingLog([{"event": "open", "n": 0}])})()
    run._link_seen = 0
    with ReplayLog(tmp_path / "link.jsonl") as log:
        run.log = log
        for step in range(4):
            run.link_events(step)
    written = [json.loads(line)["n"] for line in (tmp_path / "link.jsonl").read_text().split()]
    assert written == [0, 1, 2]


@pytest.mark.parametrize("move_time", ["1e9", "61", "0.001", "nan", "-1"])
def test_a_move_time_no_device_can_run_is_refused_before_connecting(
    move_time: str, run_dir: Path, make_emulator, capsys: pytest.CaptureFixture
) -> None:
    emu = make_emulator(config=model_arm_config())
    code = main(["replay", str(run_dir), "--port", emu.port, "--move-time", move_time])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "--move-time" in err
    assert emu.counters.rx_frames == 0 and emu.record == []


def test_compare_tells_how_each_move_ended_and_quantises_by_the_coarser_log(
    scene: Scene, task: ReplayTask, tmp_path: Path
) -> None:
    _replay("sim", scene, task, tmp_path / "sim.jsonl")
    base = read_log(tmp_path / "sim.jsonl")
    assert compare_logs(base, base).equal
    press = next(i for i, s in enumerate(base.steps) if s["phase"] == PRESS)
    other = read_log(tmp_path / "sim.jsonl")
    other.steps[press]["done"] = "reached" if other.steps[press]["done"] != "reached" else "stall"
    assert any("done" in d for d in compare_logs(base, other).differences)
    # a servo bus executes whole ticks: q_exec within half the coarser log's tick is equal
    bus = read_log(tmp_path / "sim.jsonl")
    bus.header["bridge"]["resolution_rad"] = 2 * math.pi / 4096
    for s in bus.steps[1:]:
        s["q_exec"] = [q + 0.7e-3 for q in s["q_exec"]]
    assert compare_logs(base, bus).equal
    bus.steps[3]["q_exec"][0] += 0.2e-3  # 0.9 mrad: more than half a tick
    assert any("q_exec" in d for d in compare_logs(base, bus).differences)


@pytest.mark.parametrize(("where", "stop_at"), [("sim", 4), ("bus", 4), ("sim", 6), ("bus", 6)])
def test_a_stop_request_ends_the_leg_stops_and_returns_to_rest(
    where: str, stop_at: int, scene: Scene, task: ReplayTask, make_bus, tmp_path: Path
) -> None:
    """Ctrl-C's path: the replay sees the request before its next leg, stops the arm and
    brings it home at the ease-in speed; the log ends "interrupted". Stopped after a press
    (step 4), the tip first goes up to the cell's hover pose, off the board; after a
    transfer (step 6, at hover) straight home."""
    import threading

    from hw_bridge.replay import REST, ReplayInterrupted

    if where == "sim":
        bridge = open_bridge("sim", None, scene)
    else:
        emu = make_bus("dynamixel")
        bridge = open_bridge(emu.port, None, scene, bus=true_bus(emu))
    stop = threading.Event()
    moves = bridge.move

    def move_then_ask_to_stop(target_id, q, duration, **kw):  # Ctrl-C during that step
        ack = moves(target_id, q, duration, **kw)
        if target_id == stop_at:
            stop.set()
        return ack

    bridge.move = move_then_ask_to_stop  # type: ignore[method-assign]
    info = connect(bridge, task)
    try:
        with ReplayLog(tmp_path / "stopped.jsonl") as writer, pytest.raises(ReplayInterrupted):
            replay(bridge, info, task, writer, stop)
        home = bridge.measured_joints()
    finally:
        bridge.close()
    log = read_log(tmp_path / "stopped.jsonl")
    assert log.end["status"] == "interrupted" and log.end["steps"] == stop_at
    assert [mv.phase for mv in task.moves[2:6]] == ["transfer", "press", "lift", "transfer"]
    rests = log.steps[stop_at:]
    assert [s["phase"] for s in rests] == [REST] * len(rests)
    if stop_at == 4:  # up first, to the hover pose of the pressed cell
        assert len(rests) == 2 and rests[0]["q_cmd"] == task.moves[2].q_cmd.tolist()
        assert not rests[0]["touching"] and rests[0]["done"] == "reached"
    else:
        assert len(rests) == 1
    assert log.steps[-1]["q_cmd"] == scene.kin.home.tolist() and log.steps[-1]["done"] == "reached"
    assert np.allclose(home, scene.kin.home, atol=2e-3)
