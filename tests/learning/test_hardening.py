"""Inputs that cannot work are refused in one line (exit 2), and everything accepted finishes:
boards of any size, any seed, crafted files, values out of range, the Gymnasium ids."""

import io
import json
import subprocess
import sys
import tomllib
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.learning.cli_helpers import cli, one_line_error

LOGIC = ["--backend", "logic", "--no-plots", "--json"]
# 63 cells: state indices p * 2**63 + mask no longer fit int64
BIG = "BWWWWWWWW/WWWWWWWWW/WWWWWWWWW/WWWWWWWWB/WWWWWWWWW/WWWWWWWWW/WWWWWWWWB"
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("agent", ["sarsa", "sarsa_lambda", "q_learning", "dyna_q", "predictive"])
def test_a_board_of_63_cells_finishes_resumes_and_answers_policy(agent, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", *LOGIC, "--agent", agent, "--board", BIG, "--start", "3,3"]
    code, out, err = cli(capsys, *args, "--actions", "300", "--out", str(run))
    assert code == 0, err
    assert (run / "agent.npz").is_file() and (run / "summary.json").is_file()
    code, out, err = cli(capsys, "train", "--resume", str(run), "--actions", "500", "--json")
    assert code == 0 and json.loads(out)["real_actions"] == 500, err
    code, out, err = cli(capsys, "policy", str(run), "--board", BIG, "--start", "3,3", "--json")
    assert code == 0 and json.loads(out)["agent"] == agent, err


def test_random_starts_on_an_8x8_board_finish(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", *LOGIC, "--agent", "q_learning", "--random-starts", "--rows", "8"]
    code, out, err = cli(capsys, *args, "--cols", "8", "--actions", "400", "--out", str(run))
    assert code == 0 and json.loads(out)["real_actions"] == 400, err
    assert cli(capsys, "train", "--resume", str(run), "--actions", "600")[0] == 0


def test_a_seed_beyond_int64_is_used_and_resumed(tmp_path, capsys):
    run = tmp_path / "run"
    seed = str(2**64 + 5)
    args = ["train", *LOGIC, "--agent", "predictive", "--seed", seed, "--actions", "30"]
    code, out, err = cli(capsys, *args, "--out", str(run))
    assert code == 0 and json.loads(out)["seed"] == 2**64 + 5, err
    code, out, err = cli(capsys, "train", "--resume", str(run), "--actions", "60", "--json")
    assert code == 0 and json.loads(out)["real_actions"] == 60, err


def test_a_huge_board_is_refused_before_it_allocates(tmp_path, capsys):
    args = ["train", *LOGIC, "--agent", "sarsa", "--random-starts", "--rows", "1000"]
    code, _, err = cli(capsys, *args, "--cols", "1000", "--out", str(tmp_path / "r"))
    one_line_error(code, err, "1000000 cells", "at most 1024")
    code, _, err = cli(capsys, "train", *LOGIC, "--board", "B" * 2000, "--start", "0,0")
    one_line_error(code, err, "at most 1024")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--agent", "sarsa", "--param", "alpha=0"], "alpha must lie in (0, 1]"),
        (["--agent", "sarsa", "--param", "alpha=1.5"], "alpha must lie in (0, 1]"),
        (["--agent", "q_learning", "--param", "gamma=0"], "gamma must lie in (0, 1]"),
        (["--agent", "predictive", "--param", "gamma=2"], "gamma must lie in (0, 1]"),
        (["--agent", "sarsa", "--param", "epsilon=1.5"], "epsilon must lie in [0, 1]"),
        (["--agent", ""], "unknown agent ''"),
        (["--rows", "3", "--cols", "3"], "--rows and --cols size a --random-starts board"),
        (["--board", "BW/WB", "--start", "0,0", "--rows", "2"], "--random-starts"),
        (["--random-starts", "--board", "BW/WB", "--cols", "5"], "not both"),
    ],
)
def test_values_that_cannot_work_are_refused(args, needle, tmp_path, capsys):
    code, _, err = cli(capsys, "train", *LOGIC, *args, "--out", str(tmp_path / "r"))
    one_line_error(code, err, needle)
    assert not (tmp_path / "r").exists()


def _trained(tmp_path: Path, capsys) -> Path:
    run = tmp_path / "run"
    args = ["train", *LOGIC, "--agent", "sarsa", "--actions", "40", "--out", str(run)]
    assert cli(capsys, *args)[0] == 0
    return run


def _huge_member(name: str) -> bytes:
    """A .npy member whose header claims 10**11 float64 (800 GB) over 16 bytes of data."""
    buf = io.BytesIO()
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**11,)}
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + b"\0" * 16


def _craft(npz: Path) -> None:
    with zipfile.ZipFile(npz) as z:
        members = {n: z.read(n) for n in z.namelist()}
    key = next(n for n in members if n.endswith("q.npy"))
    members[key] = _huge_member(key)
    with zipfile.ZipFile(npz, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)


def test_an_npz_header_claiming_a_huge_array_is_refused(tmp_path, capsys):
    run = _trained(tmp_path, capsys)
    _craft(run / "agent.npz")
    _craft(run / "checkpoint.npz")
    code, _, err = cli(capsys, "policy", str(run), "--board", "BW/WB/BW/WB", "--start", "3,0")
    one_line_error(code, err, "agent.npz: not a valid NPZ file", "claims a (100000000000,)")
    code, _, err = cli(capsys, "train", "--resume", str(run), "--actions", "80")
    one_line_error(code, err, "checkpoint.npz: not a valid NPZ file", "claims")


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("start", "a,b", "start must be null or [row, column]"),
        ("actions", "lots", "actions must be an integer >= 0"),
        ("seed", -3, "seed must be an integer >= 0"),
        ("agent_params", [1], "agent_params must be an object"),
        ("rows", 5, "rows 5 does not match the board"),
        ("start", [9, 9], "outside the 4x2 board"),
        ("slip", 2, "config.json: slip must be a number in [0, 1), got 2"),
        ("slip", "x", "config.json: slip must be a number in [0, 1)"),
        ("cost", "foo", "config.json: cost must be one of eq9, table, arm-time"),
        ("cost_table", "../../etc/passwd", "config.json: cost_table must be null or"),
    ],
)
def test_config_with_wrong_types_is_one_line_in_train_and_policy(
    field, value, needle, tmp_path, capsys
):
    run = _trained(tmp_path, capsys)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, field: value}))
    code, _, err = cli(capsys, "train", "--resume", str(run), "--actions", "80")
    one_line_error(code, err, needle)
    code, _, err = cli(capsys, "policy", str(run), "--board", "BW/WB/BW/WB", "--start", "3,0")
    one_line_error(code, err, needle)


def test_gymnasium_ids_make_config_a_with_no_arguments():
    """In a fresh interpreter, by the module-qualified ids (nothing imported first)."""
    code = (
        "import warnings, gymnasium as gym\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "warnings.simplefilter('error')\n"
        "for name in ('learning:minarm/Checkerboard-v0', 'minarm_mj:minarm/ArmCheckerboard-v0'):\n"
        "    env = gym.make(name)\n"
        "    check_env(env.unwrapped)\n"
        "    obs, info = env.reset(seed=0)\n"
        "    print(name, env.unwrapped.geometry.spec(), obs['position'])\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines == [
        "learning:minarm/Checkerboard-v0 BW/WB/BW/WB 6",
        "minarm_mj:minarm/ArmCheckerboard-v0 BW/WB/BW/WB 6",
    ]


def test_checkerboard_env_observes_boards_beyond_64_cells():
    from learning.gym_env import CheckerboardEnv

    env = CheckerboardEnv(rows=9, cols=9, random_starts=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs, info = env.reset(seed=4)
    state = env.geometry.state_from_index(info["state_index"])
    bits = [(state.black >> i) & 1 for i in range(81)]
    assert obs["board"].tolist() == bits and obs["position"] == state.position


def test_packaging_has_an_spdx_license_and_its_file():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
