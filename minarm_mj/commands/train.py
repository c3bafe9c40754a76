"""`minarm train`: train a learner for K real actions and write a run folder.

Defaults are the paper's: the simulated arm executes every real action (`--backend
mujoco`), board and start are config A, the learner is `predictive`, K = 1000. The run
folder gets, besides config, episodes, agent and summary: `moves.csv` (what the arm did on
every real action, MuJoCo back end), `checkpoint.npz` (on the arm after every episode, on the
logic board after the first episode a second after the last checkpoint; and at exit) and the
plots (learning curves; Q maps where the agent has a Q table). SIGINT, SIGTERM or SIGHUP ends
the run after the real action in hand with a final checkpoint (exit 128 + the signal);
`--resume RUN_DIR` goes on from the last checkpoint, so a SIGKILL loses at most the actions
since then (on the arm: the episode in progress).

This module is the command line only: options to a config (`new_config`: every option is
checked here, before anything is written), the back end (`_make_env`), the progress bar
and plots. Task variants (`--cost-table`, `--cost arm-time`, `--slip`; `learning.task`)
go into config.json, and a cost table into the run folder as cost_table.csv, so a run can
be resumed or repeated from its folder alone. The folder's life cycle (lock, records,
checkpoints, resume, finish) is `learning.lifecycle.RunFolder`'s.
"""

from __future__ import annotations

import argparse
import csv
import json
import signal
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from learning.agents import AGENTS, Agent, make_agent
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, BoardSpecError, State, parse_start
from learning.environment import Environment, LogicBoard
from learning.lifecycle import RunFolder
from learning.runs import RunFolderError, provenance, write_atomic
from learning.task import TABLE_FILE, Task, format_cost_table, task_fields, task_from_config
from learning.training import EpisodeRecord, Trainer, run_summary
from minarm_mj.cli import UsageError
from minarm_mj.task_options import add_task_arguments, task_from_args

NAME = "train"
HELP = "Train a learner for K real actions (the simulated arm by default); write a run folder."

BACKENDS = ("mujoco", "logic")
DEFAULT_AGENT = "predictive"
DEFAULT_ACTIONS = 1000
# On the arm a checkpoint follows every episode, so a SIGKILL loses at most the episode in
# progress (what that costs: README, "Run folders", measured by scripts/bench_runs.py). A
# logic-board episode takes microseconds, so there a checkpoint waits for an episode that
# ends at least a second after the last one (a SIGKILL loses at most that second and the
# episode in hand).
DEFAULT_CHECKPOINT_EVERY = 1
DEFAULT_CHECKPOINT_SECONDS = {"mujoco": 0.0, "logic": 1.0}
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
RUNS_DIR = Path("runs")
CONFIG_A_TEXT = ",".join(map(str, CONFIG_A_START))
# Options that define a run; with --resume they come from the run folder instead.
RUN_OPTIONS = (
    "backend",
    "board",
    "start",
    "random_starts",
    "rows",
    "cols",
    "agent",
    "param",
    "seed",
    "out",
    "move_time",
    "control_hz",
    "cost_table",
    "cost",
    "slip",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        help="environment: mujoco (the simulated arm executes every action, default) or "
        "logic (the task's rules only)",
    )
    parser.add_argument(
        "--board", metavar="SPEC", help=f"board spec (default config A, {CONFIG_A_SPEC})"
    )
    parser.add_argument(
        "--start",
        metavar="R,C",
        help=f"start cell (row, column; default {CONFIG_A_TEXT} with config A)",
    )
    parser.add_argument(
        "--random-starts",
        action="store_true",
        default=None,
        help="start every episode from a uniformly drawn valid start state",
    )
    parser.add_argument("--rows", type=int, help="board rows (with --random-starts)")
    parser.add_argument("--cols", type=int, help="board columns (with --random-starts)")
    parser.add_argument("--agent", help=f"learner: {', '.join(AGENTS)} (default {DEFAULT_AGENT})")
    parser.add_argument(
        "--param",
        action="append",
        metavar="KEY=VALUE",
        help="agent hyper-parameter (VALUE read as JSON, else as text); repeatable",
    )
    parser.add_argument(
        "--actions",
        type=int,
        metavar="K",
        help=f"real actions in all (default {DEFAULT_ACTIONS}; with --resume: the run's own)",
    )
    parser.add_argument("--seed", type=int, help="random seed (an integer >= 0, default 0)")
    parser.add_argument(
        "--out",
        type=folder_argument,
        metavar="RUN_DIR",
        help="run folder to write (default runs/<date>-<time>); must not hold a run yet",
    )
    parser.add_argument(
        "--resume", type=folder_argument, metavar="RUN_DIR", help="go on with the run in RUN_DIR"
    )
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        metavar="N",
        help="checkpoint after every N-th episode (default 1; 0: at exit only)",
    )
    parser.add_argument(
        "--checkpoint-seconds",
        type=float,
        metavar="S",
        help="... that ends at least S s of wall after the last checkpoint (default "
        + ", ".join(f"{v:g} on {k}" for k, v in DEFAULT_CHECKPOINT_SECONDS.items())
        + "; 0: every N-th episode)",
    )
    parser.add_argument(
        "--move-time", type=float, help="seconds per arm move (mujoco; default 1.0)"
    )
    parser.add_argument(
        "--control-hz", type=float, help="servo setpoint rate in Hz (mujoco; default 100)"
    )
    parser.add_argument("--no-plots", action="store_true", help="do not draw the plots")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_task_arguments(parser)


def folder_argument(text: str) -> Path:
    """A folder named on the command line; an empty name would mean the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty name would mean the current folder; name one")
    return Path(text)


def parse_params(items: list[str]) -> dict[str, Any]:
    params: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--param {item!r}: expected KEY=VALUE")
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value
    return params


def _setup(args: argparse.Namespace) -> tuple[Board, State | None]:
    """The board and the fixed start (None for random starts), validated."""
    sized = args.rows is not None or args.cols is not None
    if args.random_starts:
        if args.board and sized:
            raise UsageError("give --board SPEC or --rows and --cols, not both (the spec sizes it)")
        if args.board:
            board = Board.from_spec(args.board)
        elif args.rows is not None and args.cols is not None:
            board = Board(args.rows, args.cols)
        else:
            raise UsageError("--random-starts needs --rows and --cols (or --board)")
        if board.n_cells < 2:
            raise UsageError("random starts need a board of at least 2 cells")
        check = None
        if args.start:
            if not args.board:
                raise UsageError(
                    "--start with --random-starts tracks the greedy path of one configuration: "
                    "give it as --board SPEC (--rows and --cols colour no cell)"
                )
            check = board.reset(parse_start(args.start, board))
            if not check.black:
                raise BoardSpecError(
                    f"board {args.board!r} has no black cell besides the start cell"
                )
        return board, check
    if sized:
        raise UsageError(
            "--rows and --cols size a --random-starts board; otherwise --board sets the size"
        )
    if args.board is None and args.start is None:
        args.board, args.start = CONFIG_A_SPEC, CONFIG_A_TEXT
    if not args.board or not args.start:
        raise UsageError("give --board SPEC and --start R,C, or --random-starts --rows R --cols C")
    board = Board.from_spec(args.board)
    if not board.black:
        raise BoardSpecError(f"board {args.board!r} has no black cell")
    start = board.reset(parse_start(args.start, board))
    if not start.black:
        raise BoardSpecError(f"board {args.board!r} has no black cell besides the start cell")
    return board, start


def _positive(name: str, value: float) -> float:
    if not value > 0 or value != value or value == float("inf"):
        raise UsageError(f"--{name} must be a positive number, got {value}")
    return float(value)


def new_config(args: argparse.Namespace) -> tuple[dict[str, Any], Task]:
    """The run's config.json from the command line (defaults filled in), and its task."""
    board, start = _setup(args)
    seed = 0 if args.seed is None else args.seed
    if seed < 0:
        raise UsageError(f"--seed must be >= 0, got {seed}")
    name = DEFAULT_AGENT if args.agent is None else args.agent  # "" is no learner's name
    agent = make_agent(name, board, seed, **parse_params(args.param or []))
    limit = getattr(agent, "max_black_cells", None)
    if (
        limit is not None
        and (board.n_cells - 1 if args.random_starts else board.black.bit_count()) > limit
    ):
        raise BoardSpecError(
            f"{agent.name} plans over at most {limit} black cells; this board can have more"
        )
    backend = args.backend or "mujoco"
    config: dict[str, Any] = {
        "backend": backend,
        "board": board.spec(),
        "rows": board.rows,
        "cols": board.cols,
        "start": None if start is None else list(board.rc(start.position)),
        "random_starts": bool(args.random_starts),
        "agent": agent.name,
        "agent_params": agent.params,
        "seed": seed,
        "actions": DEFAULT_ACTIONS if args.actions is None else args.actions,
        "v_b": LogicBoard(board).v_b,
    }
    if backend == "mujoco":
        config["move_time"] = _positive(
            "move-time", 1.0 if args.move_time is None else args.move_time
        )
        config["control_hz"] = _positive(
            "control-hz", 100.0 if args.control_hz is None else args.control_hz
        )
    elif args.move_time is not None or args.control_hz is not None:
        raise UsageError("--move-time and --control-hz apply to the mujoco back end only")
    timing = {k: config[k] for k in ("move_time", "control_hz") if k in config}
    task = task_from_args(args, board, config["v_b"], **timing)
    config.update(task_fields(task))
    return config, task


def _make_env(config: dict[str, Any], board: Board, folder: Path, step: int) -> Environment:
    """The one place a back end is built, on the run's task (slips drawn from the seed and
    the `step` real actions already taken); a clamped control rate is recorded as used."""
    task = task_from_config(config, board, folder)
    seed = config["seed"]
    if config["backend"] == "logic":
        return LogicBoard(board, task=task, seed=seed, step=step)
    from minarm_mj.arm_env import ArmEnv

    arm = ArmEnv(
        board,
        move_time=float(config["move_time"]),
        control_hz=float(config["control_hz"]),
        task=task,
        seed=seed,
        step=step,
    )
    used = 1.0 / arm.sim.control_period  # whole physics steps per setpoint
    if abs(used - config["control_hz"]) > 1e-9 * used:
        print(
            f"minarm train: --control-hz {config['control_hz']:g} runs as {used:g} Hz "
            f"(whole physics steps of {arm.sim.model.opt.timestep:g} s per setpoint)",
            file=sys.stderr,
        )
        config["control_hz"] = used
    return arm


def _fresh_folder() -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder, n = RUNS_DIR / stamp, 1
    while folder.exists():
        n += 1
        folder = RUNS_DIR / f"{stamp}-{n}"
    return folder


def _open(args: argparse.Namespace) -> RunFolder:
    """The run folder, locked: a new one from the command line, or the one to resume."""
    changes: dict[str, Any] = {}
    if args.actions is not None:
        if args.actions < 0:
            raise UsageError("--actions must be >= 0")
        changes["actions"] = args.actions
    if args.checkpoint_every is not None:
        if args.checkpoint_every < 0:
            raise UsageError("--checkpoint-every must be >= 0")
        changes["checkpoint_every"] = args.checkpoint_every
    if args.checkpoint_seconds is not None:
        if not 0 <= args.checkpoint_seconds < float("inf"):
            raise UsageError("--checkpoint-seconds must be a finite number >= 0")
        changes["checkpoint_seconds"] = args.checkpoint_seconds
    if args.resume is None:
        config, task = new_config(args)
        config = {**config, **_cadence(config["backend"]), **changes}
        folder = args.out if args.out is not None else _fresh_folder()
        run = RunFolder.create(folder, config)
        if config["cost_table"] is not None:  # before config.json marks the folder a run
            write_atomic(run.folder / TABLE_FILE, format_cost_table(task.cost).encode())
        return run
    given = [f"--{o.replace('_', '-')}" for o in RUN_OPTIONS if getattr(args, o) is not None]
    if given:
        raise UsageError(f"--resume takes the run's own settings; drop {', '.join(given)}")
    run = RunFolder.resume(args.resume, changes)
    done = run.resumed.loop.real_actions
    if args.actions is not None and args.actions < done:
        run.close()
        raise UsageError(
            f"--actions {args.actions}: {run.folder} has done {done} real actions already; "
            f"give at least {done}"
        )
    for key, value in _cadence(run.config["backend"]).items():  # runs from before the field
        run.config.setdefault(key, value)
    if run.fallback is not None:
        print(
            f"minarm train: {run.fallback}; resuming from the last synced checkpoint "
            f"({run.resumed.loop.real_actions} real actions)",
            file=sys.stderr,
        )
    return run


def _cadence(backend: str) -> dict[str, Any]:
    return {
        "checkpoint_every": DEFAULT_CHECKPOINT_EVERY,
        "checkpoint_seconds": DEFAULT_CHECKPOINT_SECONDS[backend],
    }


@contextmanager
def _stop_on_signals(trainer: Trainer) -> Iterator[list[int]]:
    """SIGINT, SIGTERM and SIGHUP end the loop after the real action in hand (with a final
    checkpoint); a second one aborts."""
    caught: list[int] = []

    def handler(signum: int, _frame: Any) -> None:
        caught.append(signum)
        trainer.stop_requested = True
        signal.signal(
            signum, signal.SIG_DFL if signum != signal.SIGINT else signal.default_int_handler
        )

    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield caught
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _arm_summary(folder: Path) -> dict[str, Any]:
    """The arm's figures over all of moves.csv, read a row at a time, so memory does not grow
    with the run: the median move time is taken over the times counted to the nanosecond
    (they are whole physics steps: a few hundred distinct values, whatever K)."""
    from minarm_mj.moves import FIXED, MOVES

    path = folder / MOVES
    col = [FIXED.index(k) for k in ("commanded", "touched", "settled", "move_time")]
    moves = misses = wrong_cells = unsettled = 0
    sim_s, times = 0.0, Counter[int]()
    try:
        with open(path, newline="") as f:
            rows = csv.reader(f)
            if tuple(next(rows, [])[: len(FIXED)]) != FIXED:
                raise RunFolderError(f"{path}: not a moves record")
            for row in rows:
                commanded, touched, settled, move_time = (row[i] for i in col)
                moves += 1
                misses += touched == "-1"
                wrong_cells += touched not in ("-1", commanded)
                unsettled += settled == "0"
                t = float(move_time)
                sim_s += t
                times[round(t * 1e9)] += 1
    except (OSError, ValueError, IndexError) as exc:
        raise RunFolderError(f"{path}: not a readable moves record ({exc})") from None
    return {
        "moves": moves,
        "misses": misses,
        "wrong_cells": wrong_cells,
        "unsettled": unsettled,
        "sim_s": sim_s,
        "move_time_median_s": _median(times, moves) if moves else None,
    }


def _median(counts: Counter[int], n: int) -> float:
    """The median (in s) of `n` times counted in nanoseconds."""
    middle, seen, low = (n - 1) // 2, 0, -1
    for ns in sorted(counts):
        seen += counts[ns]
        if low < 0 and seen > middle:
            low = ns
        if seen > n // 2:
            return (low + ns) / 2e9 if n % 2 == 0 else ns / 1e9
    raise AssertionError("counts fewer than n")


def _progress(run: RunFolder, trainer: Trainer, until: int) -> Callable[[], None]:
    """A tqdm bar on a terminal (real actions; episodes and mu_20 of n_s, l_t), else nothing.

    Returns the function that closes it."""
    if not sys.stderr.isatty():
        return lambda: None
    from tqdm import tqdm

    bar = tqdm(
        total=until,
        initial=trainer.loop.real_actions,
        unit="action",
        file=sys.stderr,
        mininterval=0.25,
        dynamic_ncols=True,
    )

    def on_episode(_record: EpisodeRecord) -> None:
        recent = run.curve.recent
        if recent:
            bar.set_postfix_str(
                f"episodes {trainer.loop.episodes}, mu_20 n_s "
                f"{statistics.fmean(r.n_s for r in recent):.2f}, l_t "
                f"{statistics.fmean(r.l_t for r in recent):.2f}",
                refresh=False,
            )

    trainer.on_episode.append(on_episode)
    trainer.on_action.append(lambda _t: bar.update(1))
    return bar.close


def _plots(run: RunFolder, agent: Agent, board: Board) -> list[str]:
    from learning.plots import indexes_figure, q_figure, save_figure

    written = []
    points = run.curve.points
    if points:
        title = f"{run.config['agent']} on the {run.config['backend']} back end: n_s and l_t"
        fig = indexes_figure(
            [p.real_actions for p in points],
            [p.n_s for p in points],
            [p.l_t for p in points],
            title,
            mu=([p.mu_n_s for p in points], [p.mu_l_t for p in points]),
        )
        written.append(save_figure(fig, run.folder / "learning_curves.png").name)
    config = run.config  # the Q table before learning: a fresh agent's, from the same seed
    fresh = make_agent(config["agent"], board, config["seed"], **config["agent_params"])
    before, after = fresh.q_matrix(), agent.q_matrix()
    if before is not None and after is not None:
        for name, q in (("q_before.png", before), ("q_after.png", after)):
            when = name[2:-4]
            fig = q_figure(q, f"Q function {when} learning ({agent.name})", board.n_cells)
            written.append(save_figure(fig, run.folder / name).name)
    return written


def _trainer(run: RunFolder, env: Environment) -> Trainer:
    config = run.config
    board = env.board
    start = None if config["start"] is None else board.reset(board.index(*config["start"]))
    if run.resumed is None:
        agent = make_agent(config["agent"], board, config["seed"], **config["agent_params"])
    else:
        agent = run.resumed.agent
    return Trainer(
        env,
        agent,
        start=None if config["random_starts"] else start,
        seed=config["seed"],
        check_start=start,
        loop=None if run.resumed is None else run.resumed.loop,
    )


def _log_moves(run: RunFolder, trainer: Trainer) -> None:
    """moves.csv: one row per real action of the arm."""
    from minarm_mj.moves import header, move_row

    arm: Any = trainer.env
    log = run.action_log("moves", header(arm.scene.kin.joint_names))  # moves.csv

    def append(t: Trainer) -> None:
        loop = t.loop
        log.append(move_row(loop.real_actions, loop.episodes, loop.ep_steps, arm.last_move))

    trainer.on_action.append(append)


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    folder = _open(args)
    try:
        return _train(args, folder, started)
    finally:
        folder.close()


def _train(args: argparse.Namespace, run: RunFolder, started: float) -> int:
    config = run.config
    board = Board.from_spec(config["board"])
    step = 0 if run.resumed is None else run.resumed.loop.real_actions
    trainer = _trainer(run, _make_env(config, board, run.folder, step))
    run.begin()
    run.attach(trainer, config["checkpoint_every"], config["checkpoint_seconds"])
    if config["backend"] == "mujoco":
        _log_moves(run, trainer)
    until, done_before = config["actions"], trainer.loop.real_actions
    close_bar = _progress(run, trainer, until)
    with _stop_on_signals(trainer) as caught:
        try:
            run.checkpoint(trainer.agent, trainer.loop)  # then config.json: see RunFolder
            t0, c0 = time.perf_counter(), time.thread_time()
            trainer.run(until)
        finally:
            close_bar()
    train_s, train_cpu_s = time.perf_counter() - t0, time.thread_time() - c0
    run.finish(trainer.agent, trainer.loop)
    result = run_summary(trainer, train_s)
    result.update(agent=trainer.agent.name, seed=config["seed"], backend=config["backend"])
    result["wall_ms_per_action"] = 1e3 * train_s / max(trainer.loop.real_actions - done_before, 1)
    result["checkpoints"] = run.checkpoints  # this process's, the final one included
    result["checkpoint_s"] = run.checkpoint_s  # what they cost the training thread
    result["checkpoint_cpu_s"] = run.checkpoint_cpu_s  # ... in CPU time
    result["train_cpu_s"] = train_cpu_s  # the training thread's CPU time in the loop
    if config["backend"] == "mujoco":
        result.update(_arm_summary(run.folder))
    result["plots"] = [] if args.no_plots else _plots(run, trainer.agent, board)
    result["run_dir"] = str(run.folder)
    result["total_wall_s"] = time.perf_counter() - started
    result["interrupted"] = bool(caught)
    result["provenance"] = provenance()
    run.write_summary(result)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:22s} {value}", file=sys.stderr)
    if caught:
        print(
            f"minarm train: stopped after {trainer.loop.real_actions} real actions; "
            f"go on with: minarm train --resume {run.folder}",
            file=sys.stderr,
        )
        return 128 + caught[0]
    return 0
