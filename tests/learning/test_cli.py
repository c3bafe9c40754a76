"""`minarm train` and `minarm policy`: JSON output, run folder, one-line errors (exit 2)."""

import json
from pathlib import Path

import numpy as np
import pytest

from minarm_mj.cli import main


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_train_and_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    args = ["train", "--board", "BW/WB/BW/WB", "--start", "3,0", "--agent", "factored"]
    args += ["--backend", "logic", "--no-plots"]
    code, out, _ = run_cli(
        [*args, "--actions", "25", "--seed", "1", "--out", str(run), "--json"], capsys
    )
    assert code == 0
    summary = json.loads(out)
    assert summary["real_actions"] == 25 and summary["first_optimal"] <= 20
    assert summary["greedy_path"] == [[3, 0], [3, 1], [2, 0], [1, 1], [0, 0]]
    assert summary["greedy_return"] == summary["optimal_return"] == -7.0
    stored = json.loads((run / "summary.json").read_text())
    assert stored["provenance"]["numpy"] == np.__version__
    assert stored["provenance"]["git_commit"]  # the tests run inside the repository
    assert {p.name for p in run.iterdir()} == {
        "config.json",
        "episodes.csv",
        "agent.npz",
        "checkpoint.npz",
        "summary.json",
    }
    code, out, _ = run_cli(
        ["policy", str(run), "--board", "BW/WB/BW/WB", "--start", "3,0", "--json"], capsys
    )
    assert code == 0 and json.loads(out)["optimal"] is True


def test_train_random_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(
        [
            "train",
            "--backend",
            "logic",
            "--out",
            str(tmp_path / "run"),
            "--random-starts",
            "--rows",
            "4",
            "--cols",
            "2",
            "--agent",
            "factored",
            "--actions",
            "60",
            "--json",
        ],
        capsys,
    )
    assert code == 0 and json.loads(out)["fraction_optimal"] == 1.0


@pytest.mark.parametrize(
    "args",
    [
        ["train", "--board", "BX/WB", "--start", "0,0"],
        ["train", "--board", "BW/WB", "--start", "2,0"],
        ["train", "--board", "WW/WW", "--start", "0,0"],
        ["train", "--board", "BW/WB", "--start", "0,1", "--agent", "nope"],
        [
            "train",
            "--random-starts",
            "--rows",
            "5",
            "--cols",
            "5",
            "--agent",
            "sarsa",
            "--param",
            "table=dense",
        ],
        ["train", "--board", "BW/WB"],
        [
            "train",
            "--board",
            "BW/WB",
            "--start",
            "0,1",
            "--param",
            "lam=null",
            "--agent",
            "predictive",
        ],
        ["train", "--board", "BW/WB", "--start", "0,1", "--param", "optimistic_cost=-1"],
        ["train", "--board", "BW/WB", "--start", "0,1", "--seed", "-3"],
        ["train", "--random-starts", "--rows", "4", "--cols", "2", "--start", "3,0"],
        ["train", "--random-starts", "--board", "BW/WW", "--start", "0,0"],
        ["policy", "/nonexistent/run", "--board", "BW", "--start", "0,1"],
    ],
)
def test_bad_input_is_one_line_exit_2(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_cli(args, capsys)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"minarm {args[0]}: error: ")
    assert "Traceback" not in err


def test_policy_refuses_a_board_it_cannot_represent(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert (
        run_cli(
            [
                "train",
                "--board",
                "BW/WB",
                "--start",
                "0,1",
                "--agent",
                "sarsa",
                "--actions",
                "10",
                "--backend",
                "logic",
                "--out",
                str(run),
            ],
            capsys,
        )[0]
        == 0
    )
    code, _, err = run_cli(["policy", str(run), "--board", "BWB", "--start", "0,1"], capsys)
    assert code == 2 and "cannot represent" in err and err.count("\n") == 1


def test_policy_refuses_a_config_with_a_bad_v_b(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    args = ["train", "--board", "BW/WB", "--start", "0,1", "--agent", "factored", "--seed", "0"]
    assert (
        run_cli([*args, "--actions", "5", "--backend", "logic", "--out", str(run)], capsys)[0] == 0
    )
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "v_b": [1]}))
    code, _, err = run_cli(["policy", str(run), "--board", "BW/WB", "--start", "0,1"], capsys)
    assert code == 2 and "v_b must be a finite number" in err and err.count("\n") == 1
