"""`minarm train` on the simulated arm: run folder, determinism, checkpoints and resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from learning.runs import (
    CHECKPOINT,
    RunFolderError,
    load_agent,
    load_checkpoint,
    read_episodes,
)
from minarm_mj.cli import main
from minarm_mj.moves import MOVES, read_moves

MINARM = [sys.executable, "-m", "minarm_mj.cli"]


def train(capsys, *args):
    code = main(["train", *args, "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out) if code in (0, 130) else out.err


def test_short_physics_run_end_to_end(tmp_path, capsys):
    run = tmp_path / "run"
    code, s = train(capsys, "--agent", "factored", "--actions", "30", "--out", str(run))
    assert code == 0
    assert {p.name for p in run.iterdir()} == {
        "config.json",
        "episodes.csv",
        "agent.npz",
        "checkpoint.npz",
        "summary.json",
        "moves.csv",
        "learning_curves.png",
    }  # factored has no Q table, so no Q maps
    config = json.loads((run / "config.json").read_text())
    assert config["backend"] == "mujoco" and config["board"] == "BW/WB/BW/WB"
    assert config["start"] == [3, 0] and config["move_time"] == 1.0
    assert config["control_hz"] == 100.0
    assert config["checkpoint_every"] == 1  # a SIGKILL loses at most the episode in hand
    assert s["real_actions"] == 30 and s["misses"] == 0 and s["wrong_cells"] == 0
    assert s["greedy_path"] == [[3, 0], [3, 1], [2, 0], [1, 1], [0, 0]] and s["greedy_optimal"]
    moves = read_moves(run / MOVES)
    assert moves.real_action.tolist() == list(range(1, 31))
    np.testing.assert_array_equal(moves.touched, moves.commanded)
    assert moves.q.shape == (30, 7) and np.all(moves.settled == 1)
    assert np.all((moves.move_time > 1.0) & (moves.move_time < 1.2))
    records = read_episodes(run / "episodes.csv")
    ended = [r for r in records if r.complete]
    assert sum(r.steps for r in records) == 30 and len(ended) == s["episodes"]
    for r in ended:  # episode boundaries in moves.csv match the episode records
        assert (moves.episode == r.episode).sum() == r.steps
    checkpoint, _ = load_checkpoint(run)
    assert checkpoint.loop.real_actions == 30 and checkpoint.rows["moves"] == 30
    agent, _ = load_agent(run)
    assert agent.name == "factored"
    assert not list(run.glob(".*tmp"))


def test_predictive_run_draws_q_maps_and_logic_backend_has_no_moves(tmp_path, capsys):
    run = tmp_path / "p"
    code, s = train(capsys, "--actions", "12", "--out", str(run), "--backend", "logic")
    assert code == 0 and s["agent"] == "predictive" and s["backend"] == "logic"
    names = {p.name for p in run.iterdir()}
    assert {"q_before.png", "q_after.png", "learning_curves.png"} <= names
    assert "moves.csv" not in names


def _spawn(args, cwd):
    return subprocess.Popen(
        [*MINARM, "train", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path.cwd())},
    )


def _wait_for(run: Path, proc, real_actions=1, timeout=60.0):
    """Until the run's checkpoint counts at least `real_actions`."""
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint appeared"
        try:
            if load_checkpoint(run)[0].loop.real_actions >= real_actions:
                return
        except RunFolderError:
            pass  # not written yet
        time.sleep(0.005)


ARGS = ["--actions", "300", "--checkpoint-every", "4", "--checkpoint-seconds", "0", "--no-plots"]
ARGS += ["--seed", "3"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run = tmp_path_factory.mktemp("full") / "run"
    assert main(["train", *ARGS, "--out", str(run)]) == 0
    return run


def test_resume_after_sigkill_matches_an_uninterrupted_run(tmp_path, uninterrupted, capsys):
    run = tmp_path / "killed"
    proc = _spawn([*ARGS, "--out", str(run)], tmp_path)
    _wait_for(run, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL  # really killed, not finished
    checkpoint, _ = load_checkpoint(run)  # the folder is consistent after the kill
    done = checkpoint.loop.real_actions
    assert 0 < done < 300 and checkpoint.loop.state is None  # an episode boundary
    assert len(read_moves(run / MOVES).commanded) >= done
    assert main(["train", "--resume", str(run), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["real_actions"] == 300 and s["misses"] == 0 and s["wrong_cells"] == 0
    # bit for bit the same record as the uninterrupted run (and across processes)
    assert (run / MOVES).read_bytes() == (uninterrupted / MOVES).read_bytes()
    assert (run / "episodes.csv").read_bytes() == (uninterrupted / "episodes.csv").read_bytes()
    a, b = load_agent(run)[0].state_arrays(), load_agent(uninterrupted)[0].state_arrays()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_killed_before_its_first_episode_the_run_still_resumes(tmp_path, uninterrupted, capsys):
    run = tmp_path / "early"
    proc = _spawn([*ARGS, "--out", str(run)], tmp_path)
    deadline = time.monotonic() + 60.0
    while not (run / "config.json").exists():  # the folder now holds a run: kill at once
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.001)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert main(["train", "--resume", str(run), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["real_actions"] == 300 and s["misses"] == 0 and s["wrong_cells"] == 0
    assert (run / MOVES).read_bytes() == (uninterrupted / MOVES).read_bytes()
    assert (run / "episodes.csv").read_bytes() == (uninterrupted / "episodes.csv").read_bytes()


def test_sigint_stops_with_a_final_checkpoint_and_resumes(tmp_path, capsys):
    run = tmp_path / "interrupted"
    proc = _spawn([*ARGS, "--out", str(run), "--json"], tmp_path)
    _wait_for(run, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "--resume" in err
    s = json.loads(out)
    assert s["interrupted"] and s["real_actions"] < 300
    checkpoint, _ = load_checkpoint(run)
    assert checkpoint.loop.real_actions == s["real_actions"] == checkpoint.rows["moves"]
    assert len(read_moves(run / MOVES).commanded) == s["real_actions"]
    code, s2 = train(capsys, "--resume", str(run), "--actions", "320")
    assert code == 0 and s2["real_actions"] == 320
    assert read_moves(run / MOVES).real_action.tolist() == list(range(1, 321))


def test_damaged_or_foreign_checkpoint_is_a_one_line_error(tmp_path, capsys):
    runs = [tmp_path / "a", tmp_path / "b"]
    for seed, run in enumerate(runs):
        args = ["--backend", "logic", "--actions", "10", "--no-plots", "--seed", str(seed)]
        assert train(capsys, *args, "--out", str(run))[0] == 0
    good = (runs[0] / CHECKPOINT).read_bytes()
    (runs[0] / CHECKPOINT).write_bytes((runs[1] / CHECKPOINT).read_bytes())
    code, err = train(capsys, "--resume", str(runs[0]))
    assert code == 2 and "belongs to another run" in err and err.count("\n") == 1
    (runs[0] / CHECKPOINT).write_bytes(good[: len(good) // 3])
    code, err = train(capsys, "--resume", str(runs[0]))
    assert code == 2 and "not a valid NPZ" in err and err.count("\n") == 1
    code, err = train(capsys, "--resume", str(runs[1]), "--agent", "sarsa")
    assert code == 2 and "--agent" in err and err.count("\n") == 1
    code, err = train(capsys, "--out", str(runs[1]))
    assert code == 2 and "already holds a run" in err
