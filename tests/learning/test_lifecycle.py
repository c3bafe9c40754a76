"""The run-folder life cycle: append-only records, one writer, resume that cuts back, and
costs that do not grow with the run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from learning.runs import RunFolderError, load_checkpoint, read_episodes
from learning.training import EpisodeRecord
from minarm_mj.cli import main
from tests.learning.cli_helpers import cli, one_line_error

LOGIC = ["--backend", "logic", "--agent", "sarsa", "--no-plots", "--json"]


def train(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    return cli(capsys, "train", *args)


def written_bytes() -> int:
    """Bytes this process has handed to write(2) so far (threads included)."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("wchar:"):
            return int(line.split()[1])
    raise AssertionError("no wchar in /proc/self/io")


def test_checkpoint_bytes_do_not_grow_with_the_run(tmp_path: Path, capsys) -> None:
    """A checkpoint writes the agent and the new record rows only: bytes per real action
    stay the same for a run four times longer (rewriting episodes.csv, they doubled)."""
    per_action = []
    for k in (10_000, 40_000):
        before = written_bytes()
        code, _, err = train(
            capsys,
            *LOGIC,
            "--actions",
            str(k),
            "--checkpoint-every",
            "50",
            "--checkpoint-seconds",
            "0",
            "--out",
            str(tmp_path / f"r{k}"),
        )
        assert code == 0, err
        per_action.append((written_bytes() - before) / k)
    assert per_action[1] < 1.15 * per_action[0]


def test_resume_cuts_the_records_back_and_clears_temporaries(tmp_path: Path, capsys) -> None:
    full, cut = tmp_path / "full", tmp_path / "cut"
    args = [*LOGIC, "--checkpoint-every", "100", "--checkpoint-seconds", "0", "--seed", "2"]
    assert train(capsys, *args, "--actions", "3000", "--out", str(full))[0] == 0
    assert train(capsys, *args, "--actions", "1000", "--out", str(cut))[0] == 0
    # A crash after the checkpoint: rows it does not count, half a row, a writer's temp file.
    with open(cut / "episodes.csv", "a") as f:
        f.write("999,1,1,-1.0,1.0,0.0,6,153,1\n12,34")
    stale = cut / ".checkpoint.npz.abc123.tmp"
    stale.write_bytes(b"half a checkpoint")
    code, out, err = train(capsys, "--resume", str(cut), "--actions", "3000", "--json")
    assert code == 0, err
    assert not stale.exists()
    assert (cut / "episodes.csv").read_bytes() == (full / "episodes.csv").read_bytes()
    assert json.loads(out)["real_actions"] == 3000
    # the new length is the run's own now: a plain resume goes no further
    assert json.loads((cut / "config.json").read_text())["actions"] == 3000
    code, out, err = train(capsys, "--resume", str(cut), "--json")
    assert code == 0 and json.loads(out)["real_actions"] == 3000, err


def test_resume_refuses_fewer_actions_than_done(tmp_path: Path, capsys) -> None:
    """--actions below the real actions already done would "finish" at once and record a
    length the run has passed: refused once the checkpoint says how far it got."""
    run = tmp_path / "run"
    assert train(capsys, *LOGIC, "--actions", "1000", "--out", str(run))[0] == 0
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    code, _, err = train(capsys, "--resume", str(run), "--actions", "999")
    one_line_error(code, err, "--actions 999", "1000 real actions")
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # lock released too
    code, out, err = train(capsys, "--resume", str(run), "--actions", "1000", "--json")
    assert code == 0 and json.loads(out)["real_actions"] == 1000, err


def test_truncate_record_keeps_whole_rows_only(tmp_path: Path) -> None:
    from learning.lifecycle import RecordLog, truncate_record

    path = tmp_path / "r.csv"
    path.write_text("a,b\n1,2\n3,4\n5,")
    truncate_record(path, "a,b\n", 1)
    assert path.read_text() == "a,b\n1,2\n"
    with pytest.raises(RunFolderError, match="has 1 rows, the checkpoint counted 2"):
        truncate_record(path, "a,b\n", 2)
    with pytest.raises(RunFolderError, match="header differs"):
        truncate_record(path, "x,y\n", 0)
    log = RecordLog(path, ["a", "b"], keep=1)
    log.append(["7", "8"])
    log.close()
    assert path.read_text() == "a,b\n1,2\n7,8\n" and log.rows == 2


def test_learning_curve_memory_is_bounded_and_its_means_exact() -> None:
    from learning.training import LearningCurve

    curve = LearningCurve(capacity=8)
    values = [float(i % 7) for i in range(1000)]
    for i, v in enumerate(values):
        curve.add(EpisodeRecord(i, 5 * (i + 1), 5, -v, v, v / 2, 6, 153, True))
    curve.add(EpisodeRecord(1000, 5001, 1, -1.0, 1.0, 0.0, 6, 153, False))  # cut: not plotted
    assert 4 <= len(curve.points) <= 8 and len(curve.recent) == 20
    stride = curve.stride
    for point in curve.points:
        i = point.real_actions // 5 - 1
        assert i % stride == 0
        window = values[max(0, i - 19) : i + 1]
        assert point.mu_n_s == pytest.approx(sum(window) / len(window))


def _spawn(args: list[str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "minarm_mj.cli", "train", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path.cwd())},
    )


def _wait_for_checkpoint(run: Path, proc: subprocess.Popen[str], beyond: int = 0) -> None:
    """Until `proc` has checkpointed more than `beyond` real actions."""
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint appeared"
        try:
            if load_checkpoint(run)[0].loop.real_actions > beyond:
                return
        except RunFolderError:
            pass
        time.sleep(0.01)


def _kill_past(run: Path, proc: subprocess.Popen[str], beyond: int) -> int:
    """SIGKILL `proc` once episodes.csv records more than `beyond` + 2000 real actions; the
    checkpoint's real actions then. With a checkpoint after every episode (microseconds
    apart on the logic board) a reader cannot load checkpoint.npz while the run goes on
    (`swap_in` overwrites the file it holds two swaps later), so the append-only record is
    watched instead; records reach the file before the checkpoint that counts them, which
    follows within one episode."""
    deadline = time.monotonic() + 60
    try:
        while True:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the run recorded no episodes"
            try:
                lines = (run / "episodes.csv").read_bytes()[-200:].splitlines()
                recorded = int(lines[-2].split(b",")[1]) if len(lines) > 2 else 0
            except (FileNotFoundError, ValueError, IndexError):
                recorded = 0
            if recorded > beyond + 2000:
                break
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
    done = load_checkpoint(run)[0].loop.real_actions
    assert done > beyond
    return done


def test_a_second_writer_is_refused_naming_the_holder(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    args = [*LOGIC, "--actions", "1000000000", "--checkpoint-seconds", "0"]
    proc = _spawn([*args, "--checkpoint-every", "200", "--out", str(run)], tmp_path)
    try:
        _wait_for_checkpoint(run, proc)
        code, _, err = train(capsys, "--resume", str(run), "--actions", "50")
        assert code == 2 and f"pid {proc.pid}" in err and err.count("\n") == 1
        code, _, err = train(capsys, *LOGIC, "--seed", "7", "--out", str(run))
        assert code == 2 and "in use by minarm train" in err
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    config = json.loads((run / "config.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    assert config["seed"] == summary["seed"] == 0 and json.loads(out)["interrupted"]
    assert not (run / ".lock").exists()  # released on the way out
    assert main(["train", "--resume", str(run), "--actions", str(summary["real_actions"])]) == 0


def test_a_killed_resume_of_a_finished_run_is_not_finished(tmp_path: Path, capsys) -> None:
    """Resumed for more actions and killed, a finished run keeps no summary or agent.npz of
    its old length, and a sweep sees it unfinished."""
    from learning.lifecycle import run_state

    run = tmp_path / "run"
    assert train(capsys, *LOGIC, "--actions", "1000", "--out", str(run))[0] == 0
    assert run_state(run) == "finished"
    args = ["--resume", str(run), "--actions", "1000000000", "--checkpoint-seconds", "0"]
    _kill_past(run, _spawn(args, tmp_path), beyond=1000)
    assert not (run / "summary.json").exists() and not (run / "agent.npz").exists()
    assert run_state(run) == "unfinished"


def test_a_summary_short_of_the_config_actions_is_unfinished(tmp_path: Path, capsys) -> None:
    from learning.lifecycle import run_state

    run = tmp_path / "run"
    assert train(capsys, *LOGIC, "--actions", "1000", "--out", str(run))[0] == 0
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "actions": 1001}))
    assert run_state(run) == "unfinished"
    (run / "config.json").write_text(json.dumps(config))
    assert run_state(run) == "finished"


def test_lock_is_exclusive_and_released(tmp_path: Path) -> None:
    from learning.lifecycle import RunFolderBusy, RunLock

    first = RunLock(tmp_path / "f")
    first.acquire("test one")
    with pytest.raises(RunFolderBusy, match=r"test one \(pid \d+"):
        RunLock(tmp_path / "f").acquire("test two")
    first.release()
    again = RunLock(tmp_path / "f")
    again.acquire("test three")
    again.release()
    assert not (tmp_path / "f" / ".lock").exists()


def test_empty_out_is_refused_and_writes_nothing(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, _, err = train(capsys, *LOGIC, "--actions", "5", "--out", "")
    assert code == 2 and "current folder" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_sighup_checkpoints_and_resume_reports_its_own_wall(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    proc = _spawn([*LOGIC, "--actions", "1000000000", "--out", str(run)], tmp_path)
    _wait_for_checkpoint(run, proc)
    proc.send_signal(signal.SIGHUP)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGHUP, err
    assert "--resume" in err
    stopped = json.loads(out)["real_actions"]
    assert load_checkpoint(run)[0].loop.real_actions == stopped
    more = str(stopped + 20_000)
    code, out, err = train(capsys, "--resume", str(run), "--actions", more, "--json")
    assert code == 0, err
    resumed = json.loads(out)
    assert resumed["real_actions"] == stopped + 20_000
    # ms per real action of this process's 20k actions, not of all the run's
    assert stopped > 0
    assert resumed["wall_ms_per_action"] == pytest.approx(1e3 * resumed["wall_s"] / 20_000)
    assert len(read_episodes(run / "episodes.csv")) >= resumed["episodes"]


# --- checkpoints: in place after every episode, cheap, and a durable copy -------------------


def test_an_episode_is_checkpointed_before_the_next_one_starts(tmp_path: Path) -> None:
    """The guarantee on the arm: once an episode's checkpoint call returns (before the next
    episode's first action), checkpoint.npz counts it and the records hold its rows."""
    from learning.agents import make_agent
    from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board
    from learning.environment import LogicBoard
    from learning.lifecycle import RunFolder, check_record_rows
    from learning.training import Trainer

    board = Board.from_spec(CONFIG_A_SPEC)
    start = board.reset(board.index(*CONFIG_A_START))
    agent = make_agent("sarsa", board, 0)
    env = LogicBoard(board)
    config = {
        "backend": "logic",
        "board": board.spec(),
        "rows": board.rows,
        "cols": board.cols,
        "start": list(CONFIG_A_START),
        "random_starts": False,
        "agent": agent.name,
        "agent_params": agent.params,
        "seed": 0,
        "actions": 400,
        "v_b": env.v_b,
    }
    run = RunFolder.create(tmp_path / "run", config)
    trainer = Trainer(env, agent, start=start, check_start=start)
    seen: list[tuple[int, int]] = []

    def on_disk(record: EpisodeRecord) -> None:  # after the run folder's own callbacks
        if record.complete:
            checkpoint, _ = load_checkpoint(run.folder)
            check_record_rows(run.folder / "episodes.csv", checkpoint.rows["episodes"])
            seen.append((checkpoint.loop.episodes, record.episode + 1))

    try:
        run.begin()
        run.attach(trainer, every=1, seconds=0.0)
        trainer.on_episode.append(on_disk)
        run.checkpoint(agent, trainer.loop)
        trainer.run(400)
        run.finish(agent, trainer.loop)
    finally:
        run.close()
    assert len(seen) > 20 and all(on == ended for on, ended in seen)


def test_npz_parts_is_an_npz_file_with_right_crcs(tmp_path: Path) -> None:
    import zipfile

    import numpy as np

    from learning.runs import npz_bytes, read_npz

    arrays = {
        "q": np.arange(4096.0).reshape(512, 8),  # large: written from its own memory
        "text": np.array("café"),
        "flag": np.array(True),
        "empty": np.zeros((0, 2), dtype=np.int64),
        "words": np.arange(5, dtype=np.uint64) << np.uint64(60),
        "fortran": np.asfortranarray(np.arange(6).reshape(2, 3)),
        "strided": np.arange(20)[::3],
        "big_strided": np.arange(8192.0).reshape(64, 128)[:, ::2],
    }
    path = tmp_path / "a.npz"
    path.write_bytes(npz_bytes(arrays))
    with zipfile.ZipFile(path) as archive:
        assert archive.testzip() is None  # every member's CRC-32 is right
    back = read_npz(path)
    assert back.keys() == arrays.keys()
    for key, a in arrays.items():
        assert back[key].dtype == a.dtype and back[key].shape == a.shape
        assert np.array_equal(back[key], a), key
    with np.load(path, allow_pickle=False) as npz:
        assert np.array_equal(npz["q"], arrays["q"])


def test_swap_in_trades_files_and_falls_back_to_a_rename(tmp_path: Path, monkeypatch) -> None:
    import learning.runs as runs

    path = tmp_path / "c.bin"
    spare = tmp_path / ".c.bin.spare.tmp"
    runs.swap_in(path, [b"one"])  # no old file: a plain rename
    before = b"one"
    for data in (b"two!", b"3", b"four"):
        runs.swap_in(path, [data[:1], memoryview(data[1:])])
        assert path.read_bytes() == data
        if runs._renameat2() is not None:  # the old file is the next spare
            assert spare.read_bytes() == before
        before = data
    monkeypatch.setattr(runs, "_renameat2", lambda: None)
    runs.swap_in(path, [b"five"])
    assert path.read_bytes() == b"five"
    assert [p.name for p in tmp_path.iterdir()] == ["c.bin"]


def _kill_after_a_checkpoint(run: Path, cwd: Path) -> int:
    args = [*LOGIC, "--actions", "1000000000", "--checkpoint-seconds", "0", "--seed", "2"]
    return _kill_past(run, _spawn([*args, "--out", str(run)], cwd), beyond=0)


def test_after_a_power_loss_resume_takes_the_synced_copy(tmp_path: Path, capsys) -> None:
    """A power loss can leave checkpoint.npz damaged, or counting record rows that never
    reached the disk; the resume then goes on from checkpoint.synced.npz, bit for bit."""
    import shutil

    from learning.lifecycle import truncate_record
    from learning.runs import SYNCED_CHECKPOINT
    from learning.training import EPISODE_FIELDS

    killed = tmp_path / "killed"
    done = _kill_after_a_checkpoint(killed, tmp_path)
    synced = load_checkpoint(killed, SYNCED_CHECKPOINT)[0]
    assert done > synced.loop.real_actions
    # Where the kill landed depends on the machine's load: the reference run, uninterrupted,
    # goes as far as every resume must (past the newest checkpoint, whichever is taken).
    until = str(done + 2000)
    args = [*LOGIC, "--checkpoint-seconds", "0", "--seed", "2"]
    assert train(capsys, *args, "--actions", until, "--out", str(tmp_path / "full"))[0] == 0
    damaged, cut, older = tmp_path / "damaged", tmp_path / "cut", tmp_path / "older"
    for run in (damaged, cut, older):
        shutil.copytree(killed, run)
    (damaged / "checkpoint.npz").write_bytes(b"")
    header = ",".join(EPISODE_FIELDS) + "\n"
    truncate_record(cut / "episodes.csv", header, synced.rows["episodes"])
    # the two files traded: checkpoint.npz older than the synced copy (its last writes undone)
    (older / "checkpoint.npz").rename(older / "newer")
    (older / SYNCED_CHECKPOINT).rename(older / "checkpoint.npz")
    (older / "newer").rename(older / SYNCED_CHECKPOINT)
    cases = ((damaged, "not a valid NPZ"), (cut, "the checkpoint counted"), (older, "older than"))
    for run, why in cases:
        code, out, err = train(capsys, "--resume", str(run), "--actions", until, "--json")
        assert code == 0, err
        assert why in err and "resuming from the last synced checkpoint" in err
        assert json.loads(out)["real_actions"] == int(until)
        full = (tmp_path / "full" / "episodes.csv").read_bytes()
        assert (run / "episodes.csv").read_bytes() == full
        assert not (run / SYNCED_CHECKPOINT).exists()  # a finished run has no use for it


def test_a_finished_run_leaves_no_copy_or_spare(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    args = [*LOGIC, "--actions", "3000", "--checkpoint-seconds", "0", "--out", str(run)]
    assert train(capsys, *args)[0] == 0
    names = {p.name for p in run.iterdir()}
    assert names == {"config.json", "episodes.csv", "checkpoint.npz", "agent.npz", "summary.json"}


def test_the_arm_checkpoints_every_episode_by_default(tmp_path: Path, capsys) -> None:
    """The arm: one checkpoint at the start, one per ended episode, the final one. The logic
    board: at most one a second, so far fewer than its hundreds of episodes."""
    for backend, actions, seconds in (("mujoco", "20", 0.0), ("logic", "2000", 1.0)):
        run = tmp_path / backend
        args = ["--backend", backend, "--actions", actions, "--no-plots", "--json"]
        code, out, err = train(capsys, *args, "--out", str(run))
        assert code == 0, err
        config = json.loads((run / "config.json").read_text())
        assert config["checkpoint_every"] == 1 and config["checkpoint_seconds"] == seconds
        summary = json.loads(out)
        assert summary["episodes"] >= 2
        if backend == "mujoco":
            assert summary["checkpoints"] == summary["episodes"] + 2
        else:  # 2000 logic actions take well under a second, on any machine this runs on
            assert summary["checkpoints"] < summary["episodes"] // 10


def _moves_file(path: Path, n: int) -> None:
    """A moves.csv of n rows: whole physics steps of 2 ms plus float noise, some misses, a
    wrong cell, an unsettled move."""
    from minarm_mj.moves import header

    lines = [",".join(header(["j1", "j2"]))]
    for i in range(n):
        touched = -1 if i % 97 == 0 else 6 if i % 89 == 0 else i % 8
        move_time = repr((500 + i % 41) * 0.002 + (i % 3) * 1e-13)
        fields = [i + 1, 0, i + 1, i % 8, touched, int(i % 83 != 0), move_time, 0.5, 0.1, 0.2]
        lines.append(",".join(map(str, fields)))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("n", [1, 2, 1000, 1001])
def test_the_arm_summary_is_the_record_s(tmp_path: Path, n: int) -> None:
    import numpy as np

    from minarm_mj.commands.train import _arm_summary
    from minarm_mj.moves import read_moves

    _moves_file(tmp_path / "moves.csv", n)
    table = read_moves(tmp_path / "moves.csv")
    got = _arm_summary(tmp_path)
    assert got["moves"] == n and got["misses"] == table.misses
    assert got["wrong_cells"] == table.wrong_cells
    assert got["unsettled"] == int((table.settled == 0).sum())
    assert got["sim_s"] == pytest.approx(table.move_time.sum(), rel=1e-12)
    assert got["move_time_median_s"] == pytest.approx(np.median(table.move_time), abs=1e-9)


def test_the_arm_summary_reads_moves_in_bounded_memory(tmp_path: Path) -> None:
    import tracemalloc

    from minarm_mj.commands.train import _arm_summary

    peaks = []
    for n in (2_000, 40_000):
        folder = tmp_path / str(n)
        folder.mkdir()
        _moves_file(folder / "moves.csv", n)
        tracemalloc.start()
        _arm_summary(folder)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.5 * peaks[0] + 50_000, peaks  # 20 times the rows
