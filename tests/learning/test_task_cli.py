"""Task variants from the command line, sweeps and the Gymnasium env: run folders that hold
their task, resumes that draw the same slips, one-line refusals."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from learning.board import Board
from learning.task import TABLE_FILE, format_cost_table, random_cost_table, read_cost_table
from minarm_mj.experiments.sweep_config import parse_plan, train_argv
from tests.learning.cli_helpers import cli, one_line_error

LOGIC = ("train", "--backend", "logic", "--no-plots", "--json")


@pytest.fixture
def table_file(tmp_path: Path) -> tuple[Path, np.ndarray]:
    table = random_cost_table(Board(4, 2), np.random.default_rng(3))
    path = tmp_path / "costs.csv"
    path.write_text(format_cost_table(table))
    return path, table


def test_a_cost_table_run_keeps_its_table_and_refuses_a_changed_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], table_file: tuple[Path, np.ndarray]
) -> None:
    path, table = table_file
    run = tmp_path / "run"
    args = [*LOGIC, "--agent", "structure", "--random-starts", "--rows", "4", "--cols", "2"]
    code, out, err = cli(
        capsys, *args, "--cost-table", str(path), "--actions", "250", "--out", str(run)
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["task"]["cost"] == "table" and summary["fraction_optimal"] == 1.0
    np.testing.assert_array_equal(read_cost_table(run / TABLE_FILE, Board(4, 2)), table)
    config = json.loads((run / "config.json").read_text())
    assert config["cost"] == "table" and config["cost_table"] == TABLE_FILE
    changed = table.copy()
    changed[0, 1] += 1.0
    (run / TABLE_FILE).write_text(format_cost_table(changed))
    code, _, err = cli(capsys, "train", "--resume", str(run), "--actions", "300", "--json")
    one_line_error(code, err, "not the table this run used")


def test_a_slipping_run_resumed_draws_the_slips_of_an_uninterrupted_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = [*LOGIC, "--agent", "structure", "--slip", "0.3", "--seed", "4"]
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert cli(capsys, *common, "--actions", "90", "--out", str(whole))[0] == 0
    assert cli(capsys, *common, "--actions", "41", "--out", str(split))[0] == 0
    code, out, _ = cli(capsys, "train", "--resume", str(split), "--actions", "90", "--json")
    assert code == 0
    assert (whole / "episodes.csv").read_text() == (split / "episodes.csv").read_text()
    summary = json.loads(out)
    assert summary["task"] == {"cost": "eq9", "slip": 0.3, "v_b": 10.0}
    # with slip the returns are expected returns of the greedy policy, checked exactly
    assert summary["greedy_optimal"] is True
    assert summary["greedy_return"] == pytest.approx(summary["optimal_return"])
    code, out, _ = cli(
        capsys, "policy", str(split), "--board", "BW/WB/BW/WB", "--start", "3,0", "--json"
    )
    policy = json.loads(out)
    assert code == 0 and policy["optimal"] is True and policy["return"] == -7.0
    assert policy["expected_return"] == pytest.approx(summary["optimal_return"])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--slip", "1.5"], "--slip must lie in [0, 1)"),
        (["--slip", "nan"], "--slip must lie in [0, 1)"),
        (["--cost-table", "a.csv", "--cost", "arm-time"], "not both"),
        (["--cost-table", "a.csv", "--cost", "eq9"], "--cost eq9, not both"),
        (["--cost-table", "/nonexistent.csv"], "no such file"),
    ],
)
def test_bad_task_options_are_refused_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    run = tmp_path / "run"
    code, _, err = cli(capsys, *LOGIC, "--out", str(run), *extra)
    one_line_error(code, err, message)
    assert not (run / "config.json").exists()


def test_resume_takes_the_run_s_own_task(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert cli(capsys, *LOGIC, "--agent", "factored", "--actions", "5", "--out", str(run))[0] == 0
    code, _, err = cli(capsys, "train", "--resume", str(run), "--slip", "0.1")
    one_line_error(code, err, "drop --slip")


def test_sweep_axes_for_cost_and_slip(table_file: tuple[Path, np.ndarray]) -> None:
    path, _ = table_file
    base = {
        "agent": [{"name": "structure"}],
        "board": [{"spec": "BW/WB/BW/WB", "start": [3, 0]}],
    }
    plain = parse_plan(base)
    varied = parse_plan({**base, "cost": ["eq9", "arm-time", str(path)], "slip": [0.0, 0.05]})
    assert len(varied.cells) == 6
    # a cell on the default task keeps the id it had before task variants existed
    assert varied.cells[0].id == plain.cells[0].id == "structure-4x2-57f87d59"
    argvs = [" ".join(train_argv(cell, 0)) for cell in varied.cells]
    assert "--cost arm-time" in argvs[2] and "--slip 0.05" in argvs[3]
    assert f"--cost-table {path}" in argvs[4] and "--slip" not in argvs[4]
    bad_cases = (
        ({"cost": "speed"}, "cost"),
        ({"slip": [0.1, 2]}, "slip.1.: must"),
        ({"cost": ["eq9", str(path) + ".gone.csv"]}, "cost.1.: .*no such file"),
    )
    for bad, message in bad_cases:
        with pytest.raises(ValueError, match=message):
            parse_plan({**base, **bad})


def test_gymnasium_env_takes_a_cost_table_and_slip(table_file: tuple[Path, np.ndarray]) -> None:
    path, table = table_file
    env = gym.make("minarm/Checkerboard-v0", cost_table=str(path), slip=0.2)
    check_env(env.unwrapped)

    def episode() -> list[tuple[int, int, int, bool, float]]:
        """(from, target, landed, target black, reward) of each move, cycling the cells."""
        obs, _ = env.reset(seed=5)
        moves = []
        for i in range(40):
            p, a, black = int(obs["position"]), (3 * i + 1) % 8, bool(obs["board"][(3 * i + 1) % 8])
            obs, r, done, *_ = env.step(a)
            moves.append((p, a, int(obs["position"]), black, float(r)))
            if done:
                obs, _ = env.reset()
        return moves

    moves = episode()
    assert moves == episode()  # seeded slips
    assert any(landed != a for _, a, landed, _, _ in moves)  # slips are drawn
    sent = [(p, a, r) for p, a, landed, black, r in moves if landed == a and black and p != a]
    assert sent and all(r == -table[p, a] for p, a, r in sent)  # the table's cost, not eq. 9
    core = env.unwrapped.core
    assert core.task.slip == 0.2 and np.array_equal(core.task.cost, table)
    with pytest.raises(ValueError, match="must be positive"):
        gym.make("minarm/Checkerboard-v0", cost_table=-np.ones((8, 8)))
