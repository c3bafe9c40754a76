"""`minarm solve`: JSON fields, the human line, and one-line exit-2 errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from itertools import pairwise
from pathlib import Path

import pytest

from minarm_mj.cli import main

CONFIG_A_PATH = [[3, 0], [3, 1], [2, 0], [1, 1], [0, 0]]


def solve_json(capsys: pytest.CaptureFixture[str], *extra: str) -> dict:
    rc = main(["solve", "--board", "BW/WB/BW/WB", "--start", "3,0", "--json", *extra])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out)


@pytest.mark.parametrize("method", ["exact", "aco"])
def test_json_fields_on_config_a(capsys: pytest.CaptureFixture[str], method: str) -> None:
    summary = solve_json(capsys, "--method", method, "--seed", "0")
    assert summary["path"] == CONFIG_A_PATH
    assert summary["return"] == -7.0
    assert math.isclose(summary["length"], 1 + 3 * math.sqrt(2))
    assert summary["n_s"] == 1.0
    assert math.isclose(summary["l_t"], 3 * math.sqrt(2) / 4)


@pytest.mark.parametrize(("method", "solver"), [("exact", "optimal_order"), ("aco", "aco_solve")])
def test_time_ms_is_the_solver_time(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, method: str, solver: str
) -> None:
    """A solver made 80 ms slower shows up in time_ms, and time_ms never exceeds the call."""
    import time

    from minarm_mj.commands import solve

    real = getattr(solve, solver)

    def slow(*args: object, **kwargs: object) -> object:
        time.sleep(0.08)
        return real(*args, **kwargs)

    monkeypatch.setattr(solve, solver, slow)
    t0 = time.perf_counter()
    summary = solve_json(capsys, "--method", method)
    wall_ms = (time.perf_counter() - t0) * 1e3
    assert 80 <= summary["time_ms"] <= wall_ms


def test_length_objective_and_start_first(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["solve", "--board", "BBB/WWW", "--start", "1,2", "--objective", "length", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert summary["path"][0] == [1, 2]
    assert sorted(map(tuple, summary["path"][1:])) == [(0, 0), (0, 1), (0, 2)]
    assert math.isclose(summary["length"], 3.0)


def test_human_line_without_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solve", "--board", "BW/WB/BW/WB", "--start", "3,0"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    assert "(3,0) -> (3,1) -> (2,0) -> (1,1) -> (0,0)" in out and "return -7" in out


@pytest.mark.parametrize(
    ("board", "start", "message"),
    [
        ("BX/WB", "0,0", "bad character 'X'"),
        ("BW/WB", "2,0", "outside the 2x2 board"),
        ("BW/WB", "1", "expected R,C"),
        ("BW/WW", "0,0", "no black cell left"),
        ("WW/WW", "0,1", "no black cell left"),
        ("/".join(["BBBBB"] * 5), "2,2", "at most 18 targets"),
    ],
)
def test_bad_input_is_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], board: str, start: str, message: str
) -> None:
    assert main(["solve", "--board", board, "--start", start, "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("minarm solve: error: ") and message in captured.err
    assert captured.err.count("\n") == 1


def test_unknown_method_exits_2() -> None:
    with pytest.raises(SystemExit) as info:
        main(["solve", "--board", "BW", "--start", "0,1", "--method", "greedy"])
    assert info.value.code == 2


def test_entry_point_in_a_real_process() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "minarm_mj.cli",
            "solve",
            "--board",
            "bw/wb/bw/wb",
            "--start",
            "3,0",
            "--method",
            "aco",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["path"] == CONFIG_A_PATH


def test_cost_table_changes_the_optimum(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """Moves cost what their landed cell says, except one cheap move 0 -> 4: the optimum
    takes that move (17.5 instead of 22 for any other order)."""
    import numpy as np

    from learning.task import format_cost_table

    table = np.tile(np.arange(2.0, 10.0), (8, 1))
    table[0, 4] = 1.5
    path = tmp_path / "cost.csv"
    path.write_text(format_cost_table(table))
    for method in ("exact", "aco"):
        summary = solve_json(capsys, "--cost-table", str(path), "--method", method)
        assert summary["cost"] == "table" and summary["return"] == -17.5
        cells = [tuple(rc) for rc in summary["path"]]
        assert cells[cells.index((0, 0)) + 1] == (2, 0)  # cell 0, then cell 4


def test_slip_gives_the_expected_return_of_the_stochastic_optimum(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from learning.board import Board
    from learning.task import Task
    from learning.value_iteration import value_iteration

    summary = solve_json(capsys, "--slip", "0.05")
    board = Board.from_spec("BW/WB/BW/WB")
    truth = value_iteration(board, task=Task.make(board, slip=0.05))
    assert summary["expected_return"] == pytest.approx(truth.value(board, board.reset(6)))
    assert summary["slip"] == 0.05 and summary["expected_return"] < summary["return"] == -7.0
    assert summary["path"] == CONFIG_A_PATH  # here the stochastic optimum sends the same way


def test_arm_time_costs_come_from_the_simulated_arm(capsys: pytest.CaptureFixture[str]) -> None:
    from learning.board import Board
    from minarm_mj.arm_time import arm_time_cost
    from minarm_mj.scene import BoardLayout, build_scene

    summary = solve_json(capsys, "--cost", "arm-time")
    board = Board.from_spec("BW/WB/BW/WB")
    table = arm_time_cost(build_scene(BoardLayout(4, 2)))
    cells = [board.index(r, c) for r, c in summary["path"]]
    assert summary["cost"] == "arm-time"
    assert summary["return"] == pytest.approx(-sum(table[a, b] for a, b in pairwise(cells)))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--slip", "1"], "--slip must lie in [0, 1)"),
        (["--slip", "0.1", "--method", "aco"], "--slip is solved exactly"),
        (["--cost-table", "x.csv", "--cost", "arm-time"], "not both"),
        (["--cost-table", "/nonexistent/t.csv"], "no such file"),
    ],
)
def test_bad_task_options_are_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    assert main(["solve", "--board", "BW/WB/BW/WB", "--start", "3,0", *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
