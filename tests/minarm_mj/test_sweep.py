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
from typing import Any

import pytest

from minarm_mj.cli import main
from minarm_mj.experiments.results import TIMINGS, read_run
from minarm_mj.experiments.sweep import RunOutcome, run_local
from minarm_mj.experiments.sweep_config import RunJob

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
GOOD_BOARD = '[[board]]\nspec = "BW/WB"\nstart = [1, 0]\n'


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


def test_ray_gives_the_same_aggregate(
    local_sweep: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On a private local instance, whatever cluster the machine names (here a dead head in
    RAY_ADDRESS, as a past `ray start` leaves one recorded)."""
    pytest.importorskip("ray", reason="the ray extra is not installed")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:9")
    code, out = sweep(tmp_path, TINY, "--backend", "ray", "--workers", "2")
    assert code == 0
    assert deterministic(out) == deterministic(local_sweep)


# ~0.3 s a run: long enough that a poll at 20 ms on a loaded machine stops the sweep in time
SLOW = (
    'seeds = 4\nactions = 60000\n[[agent]]\nname = "q_learning"\n'
    '[[board]]\nspec = "BW/WB/BW/WB"\nstart = [3, 0]\n'
)


def stop_after_first_run(config: Path, out: Path, signum: int, stderr: Path) -> int:
    """A one-worker sweep in its own process group, sent `signum` once a run is done."""
    argv = [sys.executable, "-m", "minarm_mj.cli", "sweep", str(config), "--out", str(out)]
    with open(stderr, "w") as err:
        proc = subprocess.Popen([*argv, "--workers", "1"], stderr=err, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not list(out.glob("runs/*/*/summary.json")) and time.monotonic() < deadline:
            assert proc.poll() is None, "the sweep ended before it could be stopped"
            time.sleep(0.02)
        os.killpg(proc.pid, signum)  # the sweep and its pool worker, as a terminal would
        return proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def finished_runs(out: Path) -> int:
    return len(list(out.glob("runs/*/*/summary.json")))


def test_resume_after_sigkill(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "sweep.toml"
    config.write_text(SLOW)
    out = tmp_path / "out"
    assert stop_after_first_run(config, out, signal.SIGKILL, tmp_path / "err") == -signal.SIGKILL
    finished = finished_runs(out)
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
        # train takes the last --seed, so this one would run every seed as seed 3
        ('train_args = ["--seed=3"]\n[[agent]]\nname = "sarsa"\n' + BOARD, "--seed is set by"),
        ('train_args = ["--backe", "mujoco"]\n[[agent]]\nname = "sarsa"\n' + BOARD, "--backend"),
        ('seeds = 1\n[[board]]\nspec="BW"\nstart=[0,0]\n', "agent: missing"),
        # train refuses --start with --random-starts but no --board: every run would fail
        (
            '[[agent]]\nname = "sarsa"\n'
            "[[board]]\nrows = 4\ncols = 2\nrandom_starts = true\nstart = [3, 0]\n",
            "board[0].start: random starts on rows and cols",
        ),
    ],
)
def test_config_errors_exit_2_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str
) -> None:
    code, out = sweep(tmp_path, text)
    err = capsys.readouterr().err
    assert code == 2 and key in err and err.count("\n") == 1
    assert err.startswith("minarm sweep: error: ") and not out.exists()


def test_ctrl_c_stops_at_once_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGINT to the process group: the run in hand stops, the queued ones never start."""
    config = tmp_path / "sweep.toml"
    config.write_text(SLOW)
    out = tmp_path / "out"
    assert stop_after_first_run(config, out, signal.SIGINT, tmp_path / "err") == 130
    err = (tmp_path / "err").read_text()
    assert "interrupted; go on with: minarm sweep" in err and "--resume" in err
    assert "Traceback" not in err
    finished = finished_runs(out)
    assert 1 <= finished <= 2  # the queued runs were cancelled, not run first
    for error in out.glob("runs/*/*/error.json"):
        assert json.loads(error.read_text())["error"].startswith("stopped by SIGINT")
    code = main(["sweep", str(config), "--out", str(out), "--resume", "--workers", "2", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["skipped"] == finished and report["completed"] == 4 - finished


def test_an_interrupted_summary_is_not_finished(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """train's summary of a run stopped by a signal, left if the worker died before the
    sweep deleted it, is never a result and is run again on resume."""
    text = 'seeds = 2\nactions = 50\n[[agent]]\nname = "factored"\n' + GOOD_BOARD
    code, out = sweep(tmp_path, text, "--workers", "1")
    assert code == 0
    path = next(out.glob("runs/*/seed-1/summary.json"))
    path.write_text(json.dumps({**json.loads(path.read_text()), "interrupted": True}))
    assert read_run(path.parent, "cell", 1).status == "missing"
    code, _ = sweep(tmp_path, text, "--resume", "--workers", "1", "--json")
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["skipped"] == 1 and report["completed"] == 1
    assert json.loads(path.read_text())["interrupted"] is False


def die_on_seed_2(job: RunJob) -> RunOutcome:
    """A pool worker (in a spawn child) that dies on one job, as a crashing run would."""
    if job.seed == 2:
        os._exit(3)
    time.sleep(0.05)
    return RunOutcome(job.run_dir, True, None, 0.0)


def test_a_dying_worker_fails_only_its_own_run(tmp_path: Path) -> None:
    """The broken pool's other runs are rerun alone, not charged with the death."""
    jobs = [RunJob("cell", seed, str(tmp_path / f"seed-{seed}"), ()) for seed in range(6)]
    outcomes = {o.run_dir: o for o in run_local(jobs, 2, worker=die_on_seed_2)}
    assert sorted(outcomes) == sorted(j.run_dir for j in jobs)
    assert [s for s in range(6) if not outcomes[str(tmp_path / f"seed-{s}")].ok] == [2]
    assert outcomes[str(tmp_path / "seed-2")].error == "the worker process died (tried twice)"
    assert json.loads((tmp_path / "seed-2" / "error.json").read_text())["error"].startswith(
        "the worker process died"
    )


# --- a Ray cluster: what a worker on another machine ships back ---------------------------


def test_a_remote_worker_is_handed_the_cost_table(tmp_path: Path) -> None:
    """The table is read on the driver: the worker's machine does not have the file."""
    import numpy as np

    from learning.board import Board
    from learning.task import format_cost_table, random_cost_table
    from minarm_mj.experiments.sweep import execute_shipped, input_files
    from minarm_mj.experiments.sweep_config import make_job, parse_plan

    board = Board.from_spec("BW/WB")
    text = format_cost_table(random_cost_table(board, np.random.default_rng(1))).encode()
    table = tmp_path / "table.csv"
    table.write_bytes(text)
    plan = parse_plan(
        {
            "actions": 30,
            "cost": str(table),
            "agent": [{"name": "sarsa"}],
            "board": [{"spec": "BW/WB", "start": [1, 0]}],
        }
    )
    job = make_job(plan.cells[0], 0, tmp_path / "out")
    assert input_files(job.argv) == [str(table)]
    table.unlink()  # not on the worker's machine
    outcome = execute_shipped(job, {str(table): text})
    assert outcome.ok, outcome.error
    assert outcome.files is not None and outcome.files["cost_table.csv"] == text


def test_hidden_files_are_not_shipped_and_a_bad_file_fails_its_run_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run that fails after two checkpoints leaves checkpoint.npz's spare (a dot name):
    it stays on the worker; a bad name from a worker fails that run, never the sweep, and
    the old folder keeps its files (with the run's error.json)."""
    import minarm_mj.experiments.sweep as sweep_module

    def failing_train(job: RunJob, folder: Path, argv: object = None) -> tuple[bool, str]:
        folder.mkdir(parents=True)
        (folder / "episodes.csv").write_text("header\n")
        (folder / ".checkpoint.npz.spare.tmp").write_bytes(b"spare")
        return False, "boom"

    monkeypatch.setattr(sweep_module, "_train", failing_train)
    job = RunJob("cell", 0, str(tmp_path / "runs" / "cell" / "seed-0"), ())
    outcome = sweep_module.execute_shipped(job)
    assert outcome.files == {"episodes.csv": b"header\n"}
    received = sweep_module._received(job, outcome)
    assert (received.ok, received.error) == (False, "boom")
    final = Path(job.run_dir)
    assert (final / "episodes.csv").read_bytes() == b"header\n"
    bad = RunOutcome(job.run_dir, True, None, 0.0, {".lock": b"", "summary.json": b"{}"})
    received = sweep_module._received(job, bad)
    assert not received.ok and "bad name: '.lock'" in (received.error or "")
    assert sorted(p.name for p in final.parent.iterdir()) == ["seed-0"]  # no temporary left
    assert not (final / "summary.json").exists()
    new = RunOutcome(job.run_dir, True, None, 0.0, {"summary.json": b"{}"})
    assert sweep_module._received(job, new).ok
    assert sorted(p.name for p in final.iterdir()) == ["summary.json"]
    assert sorted(p.name for p in final.parent.iterdir()) == ["seed-0"]


def test_a_failed_move_into_place_keeps_the_old_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import minarm_mj.experiments.sweep as sweep_module

    final = tmp_path / "runs" / "cell" / "seed-0"
    final.mkdir(parents=True)
    (final / "error.json").write_text("{}")
    rename, replace = Path.rename, Path.replace

    def refuse(move: Any) -> Any:
        def moved(self: Path, target: Path) -> Path:
            new = self.name.startswith(sweep_module.TMP_PREFIX) and "old" not in self.name
            if Path(target) == final and new:  # the new folder, not the old one put back
                raise OSError("the disk said no")
            return move(self, target)

        return moved

    monkeypatch.setattr(Path, "rename", refuse(rename))
    monkeypatch.setattr(Path, "replace", refuse(replace))
    job = RunJob("cell", 0, str(final), ())
    outcome = sweep_module._received(job, RunOutcome(str(final), True, None, 0.0, {"a.csv": b""}))
    assert not outcome.ok and "the disk said no" in (outcome.error or "")
    assert sorted(p.name for p in final.parent.iterdir()) == ["seed-0"]
    assert sorted(p.name for p in final.iterdir()) == ["error.json"]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_run_stopped_by_a_signal_is_recorded_as_stopped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, signum: int
) -> None:
    """train's exit code 128 + the signal, for each signal train stops on."""
    import minarm_mj.experiments.sweep as sweep_module
    from minarm_mj import cli

    monkeypatch.setattr(cli, "main", lambda _argv: 128 + signum)
    monkeypatch.setattr(sweep_module, "STOPPING", sweep_module.threading.Event())
    ok, error = sweep_module._train(RunJob("cell", 0, str(tmp_path), ()), tmp_path / "run")
    name = signal.Signals(signum).name
    assert not ok and error == f"stopped by {name}; a resumed sweep runs it again"
