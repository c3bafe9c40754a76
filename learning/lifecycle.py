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
- a SIGKILL loses at most the checkpoints' gap (by default on the arm, the episode in
  progress): a checkpoint hands the records' new rows to the OS, then swaps a complete new
  checkpoint.npz into place (`learning.runs.swap_in`) on the training thread, so once an
  episode's checkpoint call returns, a SIGKILL cannot lose it: what the OS holds outlives
  the process. It does not fsync: that guards against power loss, not SIGKILL, and costs
  more than the whole checkpoint (README, "Run folders", gives what a checkpoint costs,
  measured by scripts/bench_runs.py). Against power loss
  a copy, checkpoint.synced.npz, is made durable at the process's first checkpoint and
  then every SYNC_SECONDS, off the training thread (`CheckpointSyncer`: records fsync'd,
  then the copy written, fsync'd and renamed, then the folder fsync'd); the final
  checkpoint is fsync'd itself and the copy removed. A resume takes checkpoint.npz or,
  where it is unreadable, counts record rows that are not there or is older than the
  synced copy (a power loss can leave any of these), the synced copy (`last_checkpoint`).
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
from typing import Any, BinaryIO

from learning.agents import Agent
from learning.runs import (
    AGENT,
    CHECKPOINT,
    CONFIG,
    SPARE,
    SUMMARY,
    SYNCED_CHECKPOINT,
    Checkpoint,
    RunFolderError,
    checkpoint_arrays,
    config_digest,
    episode_row,
    iter_episodes,
    load_checkpoint,
    npz_parts,
    read_json,
    save_agent,
    swap_in,
    sync_folder,
    write_atomic,
    write_json,
)
from learning.training import EPISODE_FIELDS, EpisodeRecord, LearningCurve, LoopState, Trainer

LOCK = ".lock"
TEMPORARY = ".*.tmp"  # what `learning.runs.write_atomic` leaves behind when killed
SCAN_BYTES = 1 << 20
SYNC_SECONDS = 5.0  # how often the synced checkpoint copy is refreshed (power loss)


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


def _rows_end(f: BinaryIO, path: Path, header: str | None, keep: int) -> int:
    """The offset just past the header and `keep` rows of a record open at its start (a
    row not ended by a newline, half-written by a crash, is no row); `header` None: any."""
    line = f.readline()
    if header is not None and line != header.encode():
        raise RunFolderError(f"{path}: not the record this run writes (its header differs)")
    if not line.endswith(b"\n"):
        raise RunFolderError(f"{path}: has no header line")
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
    return offset


def truncate_record(path: Path, header: str, keep: int) -> None:
    """Cut a record file back to its header and `keep` rows, in place, reading it in chunks."""
    try:
        f = open(path, "r+b")  # noqa: SIM115  (closed below)
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    with f:
        f.truncate(_rows_end(f, path, header, keep))


def check_record_rows(path: Path, keep: int) -> None:
    """Raise RunFolderError unless the record holds a header and at least `keep` rows."""
    try:
        with open(path, "rb") as f:
            _rows_end(f, path, None, keep)
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None


def record_path(folder: Path, name: str) -> Path:
    """A record named `name` in checkpoints (episodes, moves) is the file name.csv."""
    return Path(folder) / f"{name}.csv"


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


# --- power-loss copies off the training thread -------------------------------------------


class CheckpointSyncer:
    """Makes checkpoints survive a power loss, one at a time on a thread of its own: fsyncs
    the given record files, then writes the checkpoint's bytes as SYNCED_CHECKPOINT
    (fsync'd, renamed into place) and fsyncs the folder. `submit` never waits: it returns
    False (nothing done) while a copy is in flight. An error in the thread is raised by the
    next `submit` or `wait`."""

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def submit(self, folder: Path, data: bytes, sync: Sequence[int]) -> bool:
        if self._thread is not None and self._thread.is_alive():
            return False
        self.wait()
        self._thread = threading.Thread(
            target=self._write, args=(folder, data, tuple(sync)), name="sync", daemon=True
        )
        self._thread.start()
        return True

    def _write(self, folder: Path, data: bytes, sync: tuple[int, ...]) -> None:
        try:
            for fd in sync:
                os.fsync(fd)
            write_atomic(folder / SYNCED_CHECKPOINT, data)
            sync_folder(folder)
        except BaseException as exc:  # handed to the training thread
            self._error = exc

    def wait(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._error is not None:
            error, self._error = self._error, None
            raise error


def last_checkpoint(folder: Path) -> tuple[Checkpoint, dict[str, Any], str | None]:
    """The checkpoint to resume from, its config, and why the synced copy was taken (None
    when checkpoint.npz was). checkpoint.npz is never older than the synced copy, unless a
    power loss undid its last writes, which can also leave it unreadable or counting record
    rows that are not there: the synced copy is taken then, if it is none of these."""
    folder = Path(folder)

    def load(name: str) -> tuple[Checkpoint, dict[str, Any]]:
        checkpoint, config = load_checkpoint(folder, name)
        for key, rows in checkpoint.rows.items():
            check_record_rows(record_path(folder, key), rows)
        return checkpoint, config

    primary: tuple[Checkpoint, dict[str, Any]] | None = None
    try:
        primary = load(CHECKPOINT)
    except RunFolderError as exc:
        error = exc
    if (folder / SYNCED_CHECKPOINT).is_file():
        try:
            synced = load(SYNCED_CHECKPOINT)
        except RunFolderError:
            synced = None
        if synced is not None and primary is None:
            return (*synced, str(error))
        if synced is not None and primary is not None:
            done, kept = primary[0].loop.real_actions, synced[0].loop.real_actions
            if kept > done:
                why = f"{folder / CHECKPOINT}: older than the synced copy ({done} real actions)"
                return (*synced, why)
    if primary is None:
        raise error
    return (*primary, None)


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
        self.fallback: str | None = None  # why a resume took the synced copy, if it did
        self._syncer = CheckpointSyncer()
        self._synced_at = -float("inf")
        self.checkpoints = 0
        self.checkpoint_s = 0.0  # training-thread wall spent on checkpoints (waits included)
        self.checkpoint_cpu_s = 0.0  # and its CPU time (what load on the machine leaves out)
        self._made_folder = False
        self._config_written = False  # config.json follows this process's first checkpoint
        self._digest: str | None = None  # of the config as written then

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
            checkpoint, config, fallback = last_checkpoint(folder)
        except BaseException:
            lock.release()
            raise
        config.update(changes or {})
        run = cls(folder, config, checkpoint)
        run.lock = lock
        run.fallback = fallback
        return run

    def begin(self) -> None:
        """Start writing: clear what a killed writer left, open the episode record (cut
        back to the checkpoint on a resume, and the learning curve rebuilt from it). A
        resumed run's summary and agent.npz go first: they describe a moment the run is
        leaving, and would outlive a kill before the new ones are written."""
        clear_temporaries(self.folder)
        if self.resumed is None:
            self.episodes = RecordLog(record_path(self.folder, "episodes"), EPISODE_FIELDS)
            return
        for name in (SUMMARY, AGENT):
            (self.folder / name).unlink(missing_ok=True)
        kept = self.resumed.rows.get("episodes", -1)
        if kept != self.resumed.loop.episodes:
            raise RunFolderError(
                f"{self.folder / CHECKPOINT}: counts {kept} episode rows for "
                f"{self.resumed.loop.episodes} episodes"
            )
        self.episodes = RecordLog(record_path(self.folder, "episodes"), EPISODE_FIELDS, kept)
        for record in iter_episodes(self.episodes.path):
            self.curve.add(record)

    def action_log(self, name: str, header: Sequence[str]) -> RecordLog:
        """A record with one row per real action, name.csv (moves.csv), named `name` in
        checkpoints; a resumed one is cut back to the checkpoint's real actions."""
        keep = None
        if self.resumed is not None:
            keep = self.resumed.rows.get(name)
            if keep != self.resumed.loop.real_actions:
                raise RunFolderError(
                    f"{self.folder / CHECKPOINT}: {name} count does not match the loop"
                )
        log = RecordLog(record_path(self.folder, name), header, keep)
        self.action_logs[name] = log
        return log

    # training -----------------------------------------------------------------------------

    def record(self, record: EpisodeRecord) -> None:
        assert self.episodes is not None, "begin() first"
        self.episodes.append(episode_row(record))
        self.curve.add(record)

    def _logs(self) -> list[RecordLog]:
        return [log for log in (self.episodes, *self.action_logs.values()) if log is not None]

    def checkpoint(self, agent: Agent, loop: LoopState, final: bool = False) -> None:
        """Records to the OS, then the checkpoint that counts them (ended episodes only),
        in place when this returns; the synced copy at the process's first checkpoint (then
        config.json) and every SYNC_SECONDS; a `final` one fsync'd itself."""
        t0, c0 = time.perf_counter(), time.thread_time()
        logs = self._logs()
        for log in logs:
            log.flush()
        rows = {"episodes": loop.episodes}
        rows.update({name: log.rows for name, log in self.action_logs.items()})
        path, first = self.folder / CHECKPOINT, not self._config_written
        if first:
            self._digest = config_digest(self.config)
        assert self._digest is not None
        parts = npz_parts(checkpoint_arrays(agent, loop, self._digest, rows))
        if final:
            self._syncer.wait()
            for log in logs:
                os.fsync(log.fileno())
            write_atomic(path, b"".join(parts))
            sync_folder(self.folder)
        else:
            swap_in(path, parts)
            if first or t0 - self._synced_at >= SYNC_SECONDS:
                fds = [log.fileno() for log in logs]
                if self._syncer.submit(self.folder, b"".join(parts), fds):
                    self._synced_at = t0
        if first:
            self._syncer.wait()
            write_json(self.folder / CONFIG, self.config)
            self._config_written = True
        self.checkpoints += 1
        self.checkpoint_s += time.perf_counter() - t0
        self.checkpoint_cpu_s += time.thread_time() - c0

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
        """The final checkpoint (durable: the synced copy goes), then agent.npz (the
        hand-over to policy, render and replay) and the records closed; `write_summary`
        comes last."""
        self.checkpoint(agent, loop, final=True)
        (self.folder / SYNCED_CHECKPOINT).unlink(missing_ok=True)
        (self.folder / SPARE.format(name=CHECKPOINT)).unlink(missing_ok=True)
        save_agent(self.folder / AGENT, agent)
        for log in self._logs():
            log.close()

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        write_json(self.folder / SUMMARY, summary)

    def close(self) -> None:
        """Always: wait for a write in flight, close the records, release the lock (and
        remove the folder if this run made it and wrote nothing into it)."""
        try:
            self._syncer.wait()
        finally:
            for log in self._logs():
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
        actions = read_json(folder / CONFIG).get("actions") if summary is not None else None
    except RunFolderError:
        summary = actions = None
    done = None if summary is None else summary.get("real_actions")
    if (
        summary is not None
        and not summary.get("interrupted")
        and isinstance(done, int)
        and isinstance(actions, int)
        and done >= actions
    ):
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
