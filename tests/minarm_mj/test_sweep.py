"""`minarm sweep`: a tiny grid end to end, Ray against the local pool, resume after a
SIGKILL, broken cells recorded, TOML mistakes reported in one line (exit 2)."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from minarm_mj.cli import main
from minarm_mj.results import TIMINGS

TINY = """
seeds = 2
actions = 120
[[agent]]
name = "factored"
[[agent]]
name = "q_learning"
grid = { alpha = [0.5, 1.0] }
[[board]]
spec = "BW/WB/BW/WB"
start = [3, 0]
[[board]]
rows = 4
cols = 4
black = 5
"""


BOARD = '[[board]]\nspec = "BW"\nstart = [0, 0]\n'


def sweep(tmp: Path, text: str, *extra: str) -> tuple[int, Path]:
    config = tmp / "sweep.toml"
    config.write_text(text)
    out = tmp / "out"
    return main(["sweep", str(config), "--out", str(out), *extra]), out


def deterministic(out: Path) -> tuple[list, list]:
    """The aggregate without wall-clock fields: cell metrics and the CSV minus timings."""
    summary = json.loads((out / "summary.json").read_text())
    cells = [(c["id"], c["runs"], c["ok"], c["metrics"]) for c in summary["cells"]]
    with open(out / "results.csv") as f:
        rows = [{k: v for k, v in r.items() if k not in TIMINGS} for r in csv.DictReader(f)]
    return cells, rows


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    code, out = sweep(tmp_path_factory.mktemp("local"), TINY, "--workers", "2")
    assert code == 0
    return out


def test_local_sweep_end_to_end(local_sweep: Path) -> None:
    summary = json.loads((local_sweep / "summary.json").read_text())
    assert summary["runs"] == summary["ok"] == 12 and summary["failed"] == 0
    assert len(summary["cells"]) == 6
    with open(local_sweep / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12 and {r["status"] for r in rows} == {"ok"}
    # the random 4x4 configuration is drawn from the seed: the same for every learner
    boards = {
        (r["seed"], r["board"], r["start"]) for r in rows if r["rows"] == "4" and r["cols"] == "4"
    }
    assert len(boards) == 2
    factored = next(
        c for c in summary["cells"] if c["agent"] == "factored" and "spec" in c["board"]
    )
    runs = [
        json.loads(p.read_text())
        for p in (local_sweep / "runs" / factored["id"]).glob("*/summary.json")
    ]
    firsts = sorted(r["first_optimal"] for r in runs)
    stats = factored["metrics"]["first_optimal"]
    assert stats["median"] == pytest.approx(sum(firsts) / 2) and stats["finite"] == 2
    assert stats["q1"] <= stats["median"] <= stats["q3"]
    assert factored["metrics"]["final_optimal"]["median"] == 1.0
    assert factored["timing"]["compute_ms_per_action"]["n"] == 2


def test_ray_gives_the_same_aggregate(local_sweep: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the ray extra is not installed")
    code, out = sweep(tmp_path, TINY, "--backend", "ray", "--workers", "2")
    assert code == 0
    assert deterministic(out) == deterministic(local_sweep)


def test_resume_after_sigkill(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "sweep.toml"
    config.write_text(
        'seeds = 4\nactions = 6000\n[[agent]]\nname = "q_learning"\n'
        '[[board]]\nspec = "BW/WB/BW/WB"\nstart = [3, 0]\n'
    )
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "minarm_mj.cli", "sweep", str(config), "--out", str(out)]
    proc = subprocess.Popen(
        [*argv, "--workers", "1"], stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 60
        while not list(out.glob("runs/*/*/summary.json")) and time.monotonic() < deadline:
            assert proc.poll() is None, "the sweep ended before it could be killed"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its pool worker
        proc.wait()
    finished = len(list(out.glob("runs/*/*/summary.json")))
    assert 1 <= finished < 4
    code = main(["sweep", str(config), "--out", str(out), "--resume", "--workers", "2", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    assert report["skipped"] == finished and report["completed"] == 4 - finished
    assert report["failed"] == 0
    assert json.loads((out / "summary.json").read_text())["ok"] == 4


def test_broken_cells_are_recorded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (
        'seeds = 1\nactions = 50\n[[agent]]\nname = "factored"\n[[agent]]\nname = "nope"\n'
        '[[board]]\nspec = "BW/WB"\nstart = [1, 0]\n'
        "[[board]]\nrows = 2\ncols = 2\nblack = 4\n"
    )
    code, out = sweep(tmp_path, text, "--workers", "1", "--json")
    report = json.loads(capsys.readouterr().out)
    assert code == 1 and report["completed"] == 1 and report["failed"] == 3
    summary = json.loads((out / "summary.json").read_text())
    errors = sorted(f["error"] for f in summary["failures"])
    assert errors[0] == errors[1] == "a 2x2 board holds 1 to 3 black cells besides the start, not 4"
    assert errors[2].startswith("unknown agent 'nope'")
    for failure in summary["failures"]:
        assert (out / "runs" / failure["cell"] / "seed-0" / "error.json").is_file()
    # a second run over the same folder needs --resume, which reruns only the failed ones
    assert sweep(tmp_path, text)[0] == 2
    code, _ = sweep(tmp_path, text, "--resume", "--workers", "1", "--json")
    assert json.loads(capsys.readouterr().out)["skipped"] == 1


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("seeds = 'x'\n", "seeds:"),
        ("colour = 1\n", "colour: unknown key"),
        ('[[agent]]\nname = "sarsa"\nfoo = 1\n[[board]]\nspec="BW"\nstart=[0,0]\n', "agent[0].foo"),
        ('[[agent]]\nname = "sarsa"\n[[board]]\nrows = 2\n', "board[0].cols"),
        (
            '[[agent]]\nname = "sarsa"\ngrid = { alpha = 0.1 }\n' + BOARD,
            "agent[0].grid.alpha",
        ),
        (
            'backend = "gazebo"\n[[agent]]\nname = "sarsa"\n[[board]]\nspec="BW"\nstart=[0,0]\n',
            "backend:",
        ),
        ("seeds = [\n", "not valid TOML"),
        ('seeds = 1\n[[board]]\nspec="BW"\nstart=[0,0]\n', "agent: missing"),
    ],
)
def test_config_errors_exit_2_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str
) -> None:
    code, out = sweep(tmp_path, text)
    err = capsys.readouterr().err
    assert code == 2 and key in err and err.count("\n") == 1
    assert err.startswith("minarm sweep: error: ") and not out.exists()
