"""Running a sweep: every (cell, seed) is one `minarm train` run on a process pool or Ray.

A worker runs the train command in-process through the CLI entry point, so the sweep never
duplicates training and follows whatever `minarm train` does, its run-folder life cycle
(`learning.lifecycle`) included. A run folder is finished when it holds summary.json (train
writes it last) not marked interrupted, failed when it holds error.json (and train.log),
unfinished otherwise (a killed sweep); resume skips the finished ones and runs the rest
afresh, clearing a folder only under its lock. The sweep folder itself is locked for the
sweep's life, so two sweeps never share one. On a Ray cluster a worker may sit on another
machine: the driver hands it the files the run reads (a cost table), it trains into its
own temporary folder and ships the run's files back, and the driver writes them, so no
shared file system is needed. Without `--address` the sweep starts a
private local Ray instance, whatever cluster a past `ray start` or RAY_ADDRESS names.

Failures never stop the sweep: a run whose train fails, or whose worker process dies (tried
twice), is recorded with its one-line error and the rest go on.
"""

from __future__ import annotations

import io
import json
import multiprocessing as mp
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from learning.lifecycle import RunFolderBusy, RunLock, clear_run, run_state
from learning.runs import SUMMARY, write_atomic, write_json
from minarm_mj.commands.train import STOP_SIGNALS
from minarm_mj.experiments.results import ERROR, LOG, aggregate_sweep
from minarm_mj.experiments.sweep_config import RunJob, SweepPlan

PLAN = "sweep.json"
TMP_PREFIX = ".tmp-"
POOL_ATTEMPTS = 2  # a run whose worker process died is tried once more
STOPPING = threading.Event()  # set in a worker by Ctrl-C
STOPPED = {128 + s: signal.Signals(s).name for s in STOP_SIGNALS}  # train's exit codes
TABLE_OPTION = "--cost-table"


@dataclass(frozen=True)
class RunOutcome:
    run_dir: str
    ok: bool
    error: str | None
    wall_s: float
    files: dict[str, bytes] | None = None  # shipped back by a remote worker


@dataclass
class SweepResult:
    runs: int
    skipped: int = 0
    completed: int = 0
    failed: int = 0
    wall_s: float = 0.0
    failures: list[dict[str, str]] = field(default_factory=list)


# --- the worker side ---------------------------------------------------------------------


def _train(
    job: RunJob, folder: Path, argv: tuple[str, ...] | None = None
) -> tuple[bool, str | None]:
    """`minarm train ... --out folder` in this process (`argv`: the job's, its input files
    renamed); its output goes to train.log.

    Only a run that exits 0 counts as finished: one stopped by a signal (train writes its
    summary and exits 128 + the signal: 130, 143 or 129) loses its summary.json, so a
    resumed sweep runs it again.
    """
    from minarm_mj import cli  # the worker's first job pays for the import, not the driver

    log = io.StringIO()
    error = None
    with redirect_stdout(log), redirect_stderr(log):
        try:
            rc = cli.main(["train", *(job.argv if argv is None else argv), "--out", str(folder)])
        except SystemExit as exc:  # argparse rejected an argument
            rc = exc.code if isinstance(exc.code, int) else 2
        except Exception as exc:
            traceback.print_exc()
            rc = 1
            error = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    text = log.getvalue()
    ok = rc == 0 and (folder / SUMMARY).is_file()
    if not ok:  # first, before anything else can stop this process
        (folder / SUMMARY).unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / LOG, text.encode())
    if ok:
        return True, None
    if rc == 128 + signal.SIGINT:  # train caught the Ctrl-C that this worker's handler missed
        STOPPING.set()
    if error is None and rc in STOPPED:
        error = f"stopped by {STOPPED[rc]}; a resumed sweep runs it again"
    if error is None:
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        error = lines[-1].removeprefix("minarm train: error: ") if lines else f"exit code {rc}"
    record_failure(folder, error, job.argv)
    return False, error


def record_failure(folder: Path, error: str, argv: Iterable[str]) -> None:
    write_json(folder / ERROR, {"error": error, "argv": list(argv)})


def execute(job: RunJob) -> RunOutcome:
    """A worker on the driver's machine: train straight into the run folder.

    train writes summary.json last, so a folder without it is unfinished whatever else it
    holds; a stale one (failed or killed earlier) is cleared first, under its lock.
    """
    if STOPPING.is_set():  # left as it is: the sweep was interrupted
        return RunOutcome(job.run_dir, False, "not started: the sweep was interrupted", 0.0)
    folder = Path(job.run_dir)
    t0 = time.perf_counter()
    try:
        clear_run(folder)
    except RunFolderBusy as exc:  # some other process writes it: leave it alone
        return RunOutcome(job.run_dir, False, str(exc), 0.0)
    ok, error = _train(job, folder)
    return RunOutcome(job.run_dir, ok, error, time.perf_counter() - t0)


def input_files(argv: Iterable[str]) -> list[str]:
    """The files a run reads from where the sweep runs (its cost table), which a worker on
    another machine is handed by the driver."""
    argv = list(argv)
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == TABLE_OPTION]


def execute_shipped(job: RunJob, inputs: dict[str, bytes] | None = None) -> RunOutcome:
    """A worker on another machine: train in a private folder, on `inputs` (the driver's
    `input_files`, by name) written to private files, and return the run's files (not the
    hidden ones: a lock, a spare, what a killed writer left)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="minarm-run-") as tmp:
        run, given = Path(tmp) / "run", Path(tmp) / "inputs"
        given.mkdir()
        local = {}
        for i, (name, data) in enumerate((inputs or {}).items()):
            local[name] = str(given / f"{i}-{Path(name).name}")
            Path(local[name]).write_bytes(data)
        ok, error = _train(job, run, tuple(local.get(a, a) for a in job.argv))
        files = {p.name: p.read_bytes() for p in run.iterdir() if _shipped(p)}
    return RunOutcome(job.run_dir, ok, error, time.perf_counter() - t0, files)


def _shipped(path: Path) -> bool:
    return path.is_file() and not path.name.startswith(".")


def _write_shipped(outcome: RunOutcome) -> None:
    """Files from a remote worker: written to a temporary folder that then takes the run
    folder's place; an old folder is moved aside first and removed last, so the folder is
    always the old one, the new one or (a kill between the two renames) missing, never a
    half-removed one; a failed rename puts the old one back (a kill leaves TMP_PREFIX
    folders, which `_clear_stale` removes)."""
    final = Path(outcome.run_dir)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f"{TMP_PREFIX}{final.name}-"))
    for name, data in (outcome.files or {}).items():
        if "/" in name or name.startswith("."):
            shutil.rmtree(tmp)
            raise ValueError(f"a worker shipped a file with a bad name: {name!r}")
        write_atomic(tmp / name, data)
    aside = tmp.with_name(f"{tmp.name}-old")
    if final.exists():
        final.rename(aside)
    try:
        tmp.rename(final)
    except OSError:
        if aside.exists():
            aside.rename(final)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(aside, ignore_errors=True)


# --- the driver side ---------------------------------------------------------------------


def _failed_outcome(job: RunJob, error: str) -> RunOutcome:
    """A run that never finished a folder of its own (setup error, dead worker)."""
    folder = Path(job.run_dir)
    (folder / SUMMARY).unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    record_failure(folder, error, job.argv)
    return RunOutcome(job.run_dir, False, error, 0.0)


def _worker_init() -> None:
    """Ctrl-C reaches the whole process group: a run in hand stops (train's own handler; the
    sweep reruns it), and no later job starts in this worker, the one the pool had already
    queued included, while the driver shuts the pool down."""
    signal.signal(signal.SIGINT, lambda _signum, _frame: STOPPING.set())


def run_local(
    jobs: list[RunJob], workers: int, worker: Callable[[RunJob], RunOutcome] = execute
) -> Iterator[RunOutcome]:
    """A spawn process pool (never fork: a worker may hold an EGL context or MuJoCo).

    A worker that dies breaks the whole pool and fails every run still in it, most of them
    blameless; those are run again, each in a process of its own, where a death is its own.
    """
    context = mp.get_context("spawn")
    suspects: list[RunJob] = []
    pool = _pool(min(workers, len(jobs)), context)
    try:
        futures = {pool.submit(worker, job): job for job in jobs}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                try:
                    yield future.result()
                except BrokenProcessPool:
                    suspects.append(futures[future])
    finally:  # an interrupted sweep must not run the queued jobs first
        pool.shutdown(wait=True, cancel_futures=True)
    yield from _run_alone(suspects, workers, context, worker)


def _pool(workers: int, context: Any) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_init)


def _run_alone(
    jobs: list[RunJob], workers: int, context: Any, worker: Callable[[RunJob], RunOutcome]
) -> Iterator[RunOutcome]:
    """Each job in a one-process pool of its own, `workers` at a time; a death there is the
    job's second (it was in the broken pool), and it is recorded as failed."""
    queue = list(jobs)
    running: dict[Future[RunOutcome], tuple[ProcessPoolExecutor, RunJob]] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                job = queue.pop(0)
                pool = _pool(1, context)
                running[pool.submit(worker, job)] = (pool, job)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                pool, job = running.pop(future)
                pool.shutdown(wait=True)
                try:
                    yield future.result()
                except BrokenProcessPool:
                    yield _failed_outcome(job, "the worker process died (tried twice)")
    finally:
        for pool, _ in running.values():
            pool.shutdown(wait=True, cancel_futures=True)


def run_ray(jobs: list[RunJob], workers: int, address: str | None) -> Iterator[RunOutcome]:
    """Ray tasks, one CPU each; a local instance sized to `workers` unless `address`.

    On a local instance the workers share this file system and write the run folders
    themselves; on a cluster (`address`) they ship the files back.
    """
    try:
        import ray
    except ImportError:
        raise ValueError("the ray back end needs ray: pip install 'minarm[ray]'") from None
    import logging

    started = not ray.is_initialized()
    if started:
        quiet = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR}
        if address:
            ray.init(address=address, **quiet)
        else:  # "local": a new instance of our own, never a cluster the machine remembers
            ray.init(address="local", num_cpus=workers, **quiet)
    try:
        worker = execute_shipped if address else execute
        task = ray.remote(num_cpus=1, max_retries=POOL_ATTEMPTS - 1)(worker)
        refs = {}
        for job in jobs:
            try:
                given = [_read_input(name) for name in input_files(job.argv)] if address else []
            except OSError as exc:
                yield _failed_outcome(job, f"cannot read a file the run needs: {exc}")
                continue
            refs[task.remote(job, dict(given)) if address else task.remote(job)] = job
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                job = refs.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                    yield _failed_outcome(job, f"ray task failed: {type(exc).__name__} {first}")
                    continue
                yield _received(job, outcome)
    finally:
        if started:
            ray.shutdown()


def _read_input(name: str) -> tuple[str, bytes]:
    return name, Path(name).read_bytes()


def _received(job: RunJob, outcome: RunOutcome) -> RunOutcome:
    """A worker's outcome, its shipped files written; a failure to write them fails this
    run only."""
    if outcome.files is not None:
        try:
            _write_shipped(outcome)
        except (OSError, ValueError) as exc:
            return _failed_outcome(job, f"writing the files the worker shipped failed: {exc}")
    return RunOutcome(outcome.run_dir, outcome.ok, outcome.error, outcome.wall_s)


def _clear_stale(out: Path) -> None:
    runs = out / "runs"
    if runs.is_dir():
        for tmp in runs.glob(f"*/{TMP_PREFIX}*"):
            shutil.rmtree(tmp, ignore_errors=True)


def prepare(plan: SweepPlan, out: Path, resume: bool) -> tuple[list[RunJob], int]:
    """Write the plan, clear what a killed sweep left; the jobs to run and how many are done."""
    plan_path = out / PLAN
    if not resume and (plan_path.exists() or (out / "runs").exists()):
        raise ValueError(f"{out} already holds a sweep; pass --resume to go on, or another --out")
    write_json(plan_path, plan.to_json())
    _clear_stale(out)
    todo, skipped = [], 0
    for job in plan.jobs(out):
        if run_state(Path(job.run_dir)) == "finished":
            skipped += 1
        else:
            todo.append(job)
    return todo, skipped


def run_sweep(
    plan: SweepPlan,
    out: Path,
    *,
    backend: str = "local",
    workers: int = 1,
    resume: bool = False,
    address: str | None = None,
    progress: bool | None = None,
) -> SweepResult:
    """Run every job not finished yet, then aggregate results.csv and summary.json."""
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be local or ray, got {backend!r}")
    if address and backend != "ray":
        raise ValueError("--address needs --backend ray")
    t0 = time.perf_counter()
    out = Path(out)
    with RunLock(out) as lock:
        lock.acquire("minarm sweep")
        result = _sweep(plan, out, backend, workers, resume, address, progress)
    result.wall_s = time.perf_counter() - t0
    return result


def _sweep(
    plan: SweepPlan,
    out: Path,
    backend: str,
    workers: int,
    resume: bool,
    address: str | None,
    progress: bool | None,
) -> SweepResult:
    todo, skipped = prepare(plan, out, resume)
    result = SweepResult(runs=skipped + len(todo), skipped=skipped)
    runnable = [j for j in todo if j.error is None]
    outcomes: list[Iterable[RunOutcome]] = [
        (_failed_outcome(j, j.error) for j in todo if j.error is not None)
    ]
    if runnable:
        if backend == "local":
            outcomes.append(run_local(runnable, workers))
        else:
            outcomes.append(run_ray(runnable, workers, address))
    bar = _progress_bar(result, progress)
    try:
        _consume(outcomes, result, bar)
    finally:
        bar.close()
    aggregate_sweep(plan, out)
    return result


def _progress_bar(result: SweepResult, show: bool | None) -> Any:
    """tqdm on a terminal, nothing otherwise."""
    from tqdm import tqdm

    return tqdm(
        total=result.runs,
        initial=result.skipped,
        unit="run",
        file=sys.stderr,
        disable=not (sys.stderr.isatty() if show is None else show),
        desc="sweep",
    )


def _consume(streams: list[Iterable[RunOutcome]], result: SweepResult, bar: Any) -> None:
    for stream in streams:
        for outcome in stream:
            if outcome.ok:
                result.completed += 1
            else:
                result.failed += 1
                result.failures.append({"run": outcome.run_dir, "error": outcome.error or ""})
            bar.update(1)
            bar.set_postfix(failed=result.failed, refresh=False)


def result_json(result: SweepResult, out: Path) -> str:
    return json.dumps(
        {
            "out": str(out),
            "runs": result.runs,
            "skipped": result.skipped,
            "completed": result.completed,
            "failed": result.failed,
            "failures": result.failures,
            "wall_s": result.wall_s,
        }
    )
