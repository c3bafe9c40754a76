"""The life cycle of a run folder: create, lock, checkpoint, resume, finish.

`minarm train` runs one folder through it, and `minarm sweep` runs every one of its runs
through `minarm train` and asks it (`run_state`, `clear_run`) which are done. File formats
are `learning.runs`'; this module decides when what is written, so that:

- cost stays linear in the run's length: episodes.csv and per-action logs (moves.csv) are
  append-only, a checkpoint stores how many rows of each it covers, and resuming cuts them
  back to those counts in place (`RecordLog`); the learning curve for the plots is kept in
  bounded memory (`learning.training.LearningCurve`), so nothing else grows with the run;
- one process writes a folder: RUN_DIR/.lock is held with flock(2) for the life of the run
  (the kernel drops it when the process dies, SIGKILL included, so no stale lock is left),
  and a second writer gets a one-line error naming the holder (`RunLock`);
- a crash loses at most the checkpoints' gap: records are flushed to the OS before the
  checkpoint that counts them, and the checkpoint is written (fsync'd records, then the
  NPZ by temp file + rename) by a thread of its own while training goes on, one at a time
  and in order (`CheckpointWriter`). A SIGKILL during a write leaves the previous one.
- a run is resumable from its first moment: a process's first checkpoint comes before it
  writes config.json (which marks the folder as holding a run, and records what a resume
  changed), so a checkpoint and the config it belongs to never disagree.

A command builds everything that can fail on bad input first, then `RunFolder.create` or
`RunFolder.resume`, `begin`, `attach` (to a `Trainer`), the training itself and `finish`;
`close` (always, in a `finally`) releases the lock.
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
import shutil
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from learning.agents import Agent
from learning.runs import (
    AGENT,
    CHECKPOINT,
    CONFIG,
    EPISODES,
    SUMMARY,
    Checkpoint,
    RunFolderError,
    checkpoint_arrays,
    episode_row,
    iter_episodes,
    load_checkpoint,
    read_json,
    save_agent,
    write_atomic,
    write_json,
    write_npz,
)
from learning.training import EPISODE_FIELDS, EpisodeRecord, LearningCurve, LoopState, Trainer

LOCK = ".lock"
TEMPORARY = ".*.tmp"  # what `learning.runs.write_atomic` leaves behind when killed
SCAN_BYTES = 1 << 20


class RunFolderBusy(RunFolderError):
    """Another live process writes this folder."""


# --- one writer per folder -------------------------------------------------------------


class RunLock:
    """An exclusive flock on FOLDER/.lock; the file says who holds it."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self, what: str) -> None:
        """Take the lock or raise RunFolderBusy naming the holder (never waits)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder_text(fd)
                os.close(fd)
                raise RunFolderBusy(
                    f"{self.folder} is in use by {holder}; one process writes a folder at a time"
                ) from None
            # A holder that released meanwhile unlinked the file we locked: lock the new one.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        info = {"pid": os.getpid(), "host": socket.gethostname(), "what": what}
        info["since"] = time.strftime("%Y-%m-%d %H:%M:%S")
        os.ftruncate(fd, 0)
        os.write(fd, (json.dumps(info) + "\n").encode())
        self._fd = fd

    def release(self) -> None:
        """Unlink while still holding (so nobody can hold the unlinked file), then unlock."""
        if self._fd is None:
            return
        self.path.unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


def _holder_text(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode())
        return f"{info['what']} (pid {info['pid']} on {info['host']}, since {info['since']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"  # it has the lock but has not written its name yet


def lock_holder(folder: Path) -> str | None:
    """Who holds the folder's lock now, or None (nobody, or no folder)."""
    probe = RunLock(folder)
    if not probe.path.exists():
        return None
    try:
        probe.acquire("a probe")
    except RunFolderBusy as exc:
        return str(exc)
    except OSError:
        return None
    probe.release()
    return None


# --- append-only records ----------------------------------------------------------------


def truncate_record(path: Path, header: str, keep: int) -> None:
    """Cut a record file back to its header and `keep` rows, in place, reading it in chunks
    (a row not ended by a newline, half-written by a crash, is no row)."""
    try:
        f = open(path, "r+b")  # noqa: SIM115  (closed below)
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    with f:
        if f.readline() != header.encode():
            raise RunFolderError(f"{path}: not the record this run writes (its header differs)")
        offset, rows = f.tell(), 0
        while rows < keep:
            chunk = f.read(SCAN_BYTES)
            if not chunk:
                raise RunFolderError(f"{path}: has {rows} rows, the checkpoint counted {keep}")
            n = chunk.count(b"\n")
            if rows + n < keep:
                rows, offset = rows + n, offset + len(chunk)
                continue
            at = -1
            for _ in range(keep - rows):
                at = chunk.index(b"\n", at + 1)
            rows, offset = keep, offset + at + 1
        f.truncate(offset)


class RecordLog:
    """An append-only CSV record: a header line, then one line per `append`.

    New, it is created with its header alone; with `keep`, an existing file is cut back to
    that many rows (`truncate_record`) and appended to. `flush` hands the rows to the OS
    (what a later process sees, even after a SIGKILL); `fileno` lets the checkpoint writer
    fsync them before the checkpoint that counts them.
    """

    def __init__(self, path: Path, header: Sequence[str], keep: int | None = None) -> None:
        self.path = Path(path)
        line = ",".join(header) + "\n"
        if keep is None:
            write_atomic(self.path, line.encode())
            self.rows = 0
        else:
            truncate_record(self.path, line, keep)
            self.rows = keep
        self._file = open(self.path, "a", newline="")  # noqa: SIM115  (closed in close)
        self._writer = csv.writer(self._file, lineterminator="\n")

    def append(self, row: Sequence[str]) -> None:
        self._writer.writerow(row)
        self.rows += 1

    def flush(self) -> None:
        self._file.flush()

    def fileno(self) -> int:
        return self._file.fileno()

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


# --- checkpoints off the training thread --------------------------------------------------


class CheckpointWriter:
    """Writes checkpoints on a thread of its own, one at a time and in order.

    `submit` waits for the previous write (so at most one is in flight and files land in
    order), then fsyncs the given record files and writes the NPZ atomically. An error in
    the thread is raised by the next `submit` or `wait`.
    """

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def submit(self, path: Path, arrays: Mapping[str, np.ndarray], sync: Sequence[int]) -> None:
        self.wait()
        self._thread = threading.Thread(
            target=self._write, args=(path, arrays, tuple(sync)), name="checkpoint", daemon=True
        )
        self._thread.start()

    def _write(self, path: Path, arrays: Mapping[str, np.ndarray], sync: tuple[int, ...]) -> None:
        try:
            for fd in sync:
                os.fsync(fd)
            write_npz(path, arrays)
        except BaseException as exc:  # handed to the training thread
            self._error = exc

    def wait(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error


# --- the run folder ---------------------------------------------------------------------


def clear_temporaries(folder: Path) -> None:
    """Temporary files a killed writer left (only call while holding the lock)."""
    for tmp in folder.glob(TEMPORARY):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)


class RunFolder:
    """One run folder from creation (or resumption) to its summary; see the module doc."""

    def __init__(self, folder: Path, config: dict[str, Any], checkpoint: Checkpoint | None):
        self.folder = Path(folder)
        self.config = config
        self.resumed = checkpoint
        self.lock = RunLock(self.folder)
        self.curve = LearningCurve()
        self.episodes: RecordLog | None = None
        self.action_logs: dict[str, RecordLog] = {}
        self._writer = CheckpointWriter()
        self.checkpoints = 0
        self.checkpoint_s = 0.0  # training-thread time spent on checkpoints (waits included)
        self._made_folder = False
        self._config_written = False  # config.json follows this process's first checkpoint

    # opening ------------------------------------------------------------------------------

    @classmethod
    def create(cls, folder: Path, config: dict[str, Any], what: str = "minarm train") -> RunFolder:
        """Lock a new run's folder (made if missing); refused if it holds a run already."""
        run = cls(folder, config, None)
        run._made_folder = not run.folder.exists()
        run.lock.acquire(what)
        if (run.folder / CONFIG).exists():
            run.close()
            raise RunFolderError(
                f"{run.folder} already holds a run; resume it or choose another --out"
            )
        return run

    @classmethod
    def resume(
        cls, folder: Path, changes: Mapping[str, Any] | None = None, what: str = "minarm train"
    ) -> RunFolder:
        """Lock a run's folder and read its last checkpoint (nothing is changed until
        `begin`); `changes` are new values of resumable config fields."""
        folder = Path(folder)
        if not (folder / CONFIG).is_file():
            raise RunFolderError(f"{folder}: not a run folder (no {CONFIG})")
        lock = RunLock(folder)
        lock.acquire(what)
        try:
            checkpoint, config = load_checkpoint(folder)
        except BaseException:
            lock.release()
            raise
        config.update(changes or {})
        run = cls(folder, config, checkpoint)
        run.lock = lock
        return run

    def begin(self) -> None:
        """Start writing: clear what a killed writer left, open the episode record (cut
        back to the checkpoint on a resume, and the learning curve rebuilt from it)."""
        clear_temporaries(self.folder)
        if self.resumed is None:
            self.episodes = RecordLog(self.folder / EPISODES, EPISODE_FIELDS)
            return
        kept = self.resumed.rows.get("episodes", -1)
        if kept != self.resumed.loop.episodes:
            raise RunFolderError(
                f"{self.folder / CHECKPOINT}: counts {kept} episode rows for "
                f"{self.resumed.loop.episodes} episodes"
            )
        self.episodes = RecordLog(self.folder / EPISODES, EPISODE_FIELDS, kept)
        for record in iter_episodes(self.folder / EPISODES):
            self.curve.add(record)

    def action_log(self, name: str, file: str, header: Sequence[str]) -> RecordLog:
        """A record with one row per real action (moves.csv), named `name` in checkpoints;
        a resumed one is cut back to the checkpoint's real actions."""
        keep = None
        if self.resumed is not None:
            keep = self.resumed.rows.get(name)
            if keep != self.resumed.loop.real_actions:
                raise RunFolderError(
                    f"{self.folder / CHECKPOINT}: {name} count does not match the loop"
                )
        log = RecordLog(self.folder / file, header, keep)
        self.action_logs[name] = log
        return log

    # training -----------------------------------------------------------------------------

    def record(self, record: EpisodeRecord) -> None:
        assert self.episodes is not None, "begin() first"
        self.episodes.append(episode_row(record))
        self.curve.add(record)

    def checkpoint(self, agent: Agent, loop: LoopState) -> None:
        """Records to the OS, then the checkpoint that counts them (ended episodes only),
        written by the writer thread; config.json follows this process's first one."""
        t0 = time.perf_counter()
        logs = [log for log in (self.episodes, *self.action_logs.values()) if log is not None]
        for log in logs:
            log.flush()
        rows = {"episodes": loop.episodes}
        rows.update({name: log.rows for name, log in self.action_logs.items()})
        arrays = checkpoint_arrays(agent, loop, self.config, rows)
        self._writer.submit(self.folder / CHECKPOINT, arrays, [log.fileno() for log in logs])
        if not self._config_written:
            self._writer.wait()
            write_json(self.folder / CONFIG, self.config)
            self._config_written = True
        self.checkpoints += 1
        self.checkpoint_s += time.perf_counter() - t0

    def attach(self, trainer: Trainer, every: int, seconds: float = 0.0) -> None:
        """Record every episode the trainer ends; checkpoint after every `every`-th ended
        one (0: never) that ends at least `seconds` of wall after the last checkpoint."""
        trainer.on_episode.append(self.record)
        if every:
            clock = time.perf_counter
            last = [clock()]

            def periodic(_record: EpisodeRecord) -> None:
                loop = trainer.loop
                if loop.state is None and loop.episodes % every == 0:
                    now = clock()
                    if now - last[0] >= seconds:
                        self.checkpoint(trainer.agent, loop)
                        last[0] = now

            trainer.on_episode.append(periodic)

    # ending -------------------------------------------------------------------------------

    def finish(self, agent: Agent, loop: LoopState) -> None:
        """The final checkpoint, waited for, then agent.npz (the hand-over to policy, render
        and replay) and the records closed; `write_summary` comes last."""
        self.checkpoint(agent, loop)
        t0 = time.perf_counter()
        self._writer.wait()
        self.checkpoint_s += time.perf_counter() - t0
        save_agent(self.folder / AGENT, agent)
        for log in (self.episodes, *self.action_logs.values()):
            if log is not None:
                log.close()

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        write_json(self.folder / SUMMARY, summary)

    def close(self) -> None:
        """Always: wait for a write in flight, close the records, release the lock (and
        remove the folder if this run made it and wrote nothing into it)."""
        try:
            self._writer.wait()
        finally:
            for log in (self.episodes, *self.action_logs.values()):
                if log is not None:
                    log.close()
            self.lock.release()
            if self._made_folder and self.folder.is_dir() and not any(self.folder.iterdir()):
                self.folder.rmdir()


# --- what a sweep asks of a folder ------------------------------------------------------


def run_state(folder: Path) -> str:
    """'finished' (summary.json of a run that ended its K real actions), 'running' (a live
    process holds it), 'empty' (nothing there) or 'unfinished' (anything else)."""
    folder = Path(folder)
    if not folder.is_dir() or not any(folder.iterdir()):
        return "empty"
    if lock_holder(folder) is not None:
        return "running"
    try:
        summary = read_json(folder / SUMMARY) if (folder / SUMMARY).is_file() else None
    except RunFolderError:
        summary = None
    if summary is not None and not summary.get("interrupted"):
        return "finished"
    return "unfinished"


def clear_run(folder: Path) -> None:
    """Empty a folder for a fresh run, under its lock: refused while a live process holds
    it, so a sweep never deletes a run that is being written."""
    folder = Path(folder)
    if not folder.exists():
        return
    with RunLock(folder) as lock:
        lock.acquire("minarm sweep (clearing the folder)")
        for entry in folder.iterdir():
            if entry.name == LOCK:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
