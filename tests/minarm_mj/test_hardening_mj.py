"""Refusals in the commands around a run folder: crafted files in render and replay, the
control rate recorded as used, huge boards in model/ik and sweep grids, busy sweep folders."""

import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from minarm_mj.experiments.sweep_config import SweepConfigError, parse_plan
from tests.learning.cli_helpers import cli, one_line_error

ROOT = Path(__file__).resolve().parents[2]
MODEL_INFO = [sys.executable, "-m", "minarm_mj.cli", "model", "--info"]


@pytest.fixture
def run(tmp_path: Path, capsys) -> Path:
    folder = tmp_path / "run"
    args = ["train", "--backend", "logic", "--agent", "sarsa", "--actions", "40", "--no-plots"]
    assert cli(capsys, *args, "--out", str(folder))[0] == 0
    return folder


def test_render_and_replay_refuse_a_header_claiming_a_huge_array(run: Path, capsys) -> None:
    import numpy as np

    with zipfile.ZipFile(run / "agent.npz") as z:
        members = {n: z.read(n) for n in z.namelist()}
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**11,)}
    with zipfile.ZipFile(run / "agent.npz", "w") as z:
        for name, data in members.items():
            if name == "q.npy":
                buf = io.BytesIO()
                np.lib.format.write_array_header_1_0(buf, header)
                data = buf.getvalue() + b"\0" * 16
            z.writestr(name, data)
    code, _, err = cli(capsys, "render", str(run), "--out", str(run / "g.mp4"))
    one_line_error(code, err, "claims a (100000000000,) float64 array")
    code, _, err = cli(capsys, "replay", str(run), "--dry-run")
    one_line_error(code, err, "claims a (100000000000,) float64 array")


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [("start", "a,b", "start must be null"), ("v_b", "far", "v_b must be a finite number")],
)
def test_render_and_replay_check_config_types(run: Path, capsys, field, value, needle) -> None:
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, field: value}))
    code, _, err = cli(capsys, "render", str(run), "--out", str(run / "g.mp4"))
    one_line_error(code, err, needle)
    code, _, err = cli(capsys, "replay", str(run), "--dry-run")
    one_line_error(code, err, needle)


def test_a_clamped_control_rate_is_recorded_as_used(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "arm"
    args = ["train", "--agent", "factored", "--actions", "2", "--no-plots", "--json"]
    code, _, err = cli(capsys, *args, "--control-hz", "1e6", "--out", str(folder))
    assert code == 0, err
    config = json.loads((folder / "config.json").read_text())
    from learning.board import Board
    from minarm_mj.arm_env import ArmEnv

    arm = ArmEnv(Board.from_spec(config["board"]), control_hz=config["control_hz"])
    assert config["control_hz"] == pytest.approx(1.0 / arm.sim.model.opt.timestep)
    assert config["control_hz"] < 1e6 and "runs as" in err
    # resumable with the rate it recorded (the config digest holds it)
    assert cli(capsys, "train", "--resume", str(folder), "--actions", "3")[0] == 0


def test_model_info_refuses_a_huge_board_at_once() -> None:
    for rows, cols, pitch, needle in (
        ("1000", "1000", "0.04", "at most 1024"),
        ("12", "12", "0.04", "the arm reaches at most"),
    ):
        result = subprocess.run(
            [*MODEL_INFO, "--rows", rows, "--cols", cols, "--pitch", pitch],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=60,
        )
        one_line_error(result.returncode, result.stderr, needle)


def test_sweep_grids_are_capped_before_they_are_enumerated() -> None:
    board = [{"spec": "BW/WB", "start": [0, 0]}]
    huge = {
        "seeds": 1000,
        "agent": [{"name": "sarsa", "grid": {"alpha": [0.1] * 100, "gamma": [1.0] * 100}}],
        "board": board,
    }
    with pytest.raises(SweepConfigError, match="the grid has 10000000 runs"):
        parse_plan(huge)
    big = {"agent": [{"name": "sarsa"}], "board": [{"rows": 40, "cols": 40, "black": 3}]}
    with pytest.raises(SweepConfigError, match=r"board\[0\]: a board of 1600 cells"):
        parse_plan(big)
    spec = {"agent": [{"name": "sarsa"}], "board": [{"spec": "B" * 1100, "start": [0, 0]}]}
    with pytest.raises(SweepConfigError, match="1100 cells"):
        parse_plan(spec)


def test_a_sweep_folder_in_use_is_refused(tmp_path: Path, capsys) -> None:
    from learning.lifecycle import RunLock

    grid = tmp_path / "g.toml"
    grid.write_text('[[agent]]\nname = "sarsa"\n[[board]]\nspec = "BW"\nstart = [0, 0]\n')
    with RunLock(tmp_path / "out") as lock:
        lock.acquire("another sweep")
        code, _, err = cli(capsys, "sweep", str(grid), "--out", str(tmp_path / "out"))
    one_line_error(code, err, "in use by another sweep")
    assert not (tmp_path / "out" / "sweep.json").exists()


@pytest.mark.parametrize("command", [["run"], ["sweep", "grid.toml"], ["report", "."]])
def test_an_empty_out_is_refused_everywhere(command, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "grid.toml").write_text('[[agent]]\nname = "sarsa"\n[[board]]\nspec = "BW"\n')
    code, _, err = cli(capsys, *command, "--out", "")
    one_line_error(code, err, "current folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.toml"]
