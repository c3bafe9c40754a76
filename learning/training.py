"""The training loop: real actions counted, episodes recorded, greedy paths scored.

One real action is one `env.step`; the agent's model steps never count. The loop stops after
exactly K real actions: the episode then in progress is reported with `complete=False` and
stays in the loop state, so a resumed run carries it on. Everything the loop needs to
resume (counters, the start-drawing rng, the optimality record, the episode in progress)
is in `LoopState`, which converts to plain arrays for NPZ.

Protocol (a) (TASK.md): with `check_start`, the greedy path from that start is scored after
every real action; the agent's `version` tells when it can have changed, so a check costs
nothing while it has not. Protocol (b): `fraction_optimal` over all valid start states.

Task variants (`learning.task`, read from the back end's `task`): with a cost table the
greedy path is scored on those costs; with slipping moves a path is a matter of chance, so
the greedy *policy* is scored instead: its exact expected return from the start (every state
it can reach, `learning.value_iteration.evaluate_subsets`) against the task's optimum.
"""

from __future__ import annotations

import random
import statistics
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from typing import Any

import numpy as np

from learning.agents.base import (
    Agent,
    ints_array,
    require_array,
    require_ints,
    rng_from_array,
    rng_to_array,
)
from learning.board import Board, BoardSpecError, State, count_start_states, valid_start_states
from learning.environment import Environment, LogicBoard
from learning.exact import optimal_return as exact_optimal_return
from learning.metrics import episode_metrics
from learning.task import Task
from learning.value_iteration import (
    SubsetSolution,
    evaluate_subsets,
    solve_subsets,
    value_iteration,
)

RETURN_ATOL = 1e-9
MAX_FRACTION_STATES = 50_000  # fraction_optimal enumerates every valid start state


@dataclass(frozen=True)
class EpisodeRecord:
    episode: int
    real_actions: int  # counted at the episode's end (or where it was cut)
    steps: int
    ret: float
    n_s: float
    l_t: float
    start_position: int
    start_black: int
    complete: bool


EPISODE_FIELDS = tuple(EpisodeRecord.__dataclass_fields__)
CURVE_WINDOW = 20  # the paper's mu_20
CURVE_POINTS = 4096  # most points a learning curve keeps in memory


@dataclass(frozen=True)
class CurvePoint:
    real_actions: int
    n_s: float
    l_t: float
    mu_n_s: float  # mean over the last CURVE_WINDOW completed episodes, this one included
    mu_l_t: float


class LearningCurve:
    """n_s and l_t of completed episodes against real actions, in memory that does not grow
    with the run: every `stride`-th episode is kept with the exact mu_20 there, and the
    stride doubles whenever `capacity` points are held (so between capacity / 2 and
    capacity evenly spaced points remain, all of them for short runs). `recent` holds the
    last CURVE_WINDOW completed episodes (the progress bar's mu_20)."""

    def __init__(self, capacity: int = CURVE_POINTS) -> None:
        if capacity < 2:
            raise ValueError("a learning curve keeps at least 2 points")
        self.capacity = capacity
        self.stride = 1
        self.episodes = 0  # completed episodes seen
        self.points: list[CurvePoint] = []
        self.recent: deque[EpisodeRecord] = deque(maxlen=CURVE_WINDOW)

    def add(self, record: EpisodeRecord) -> None:
        if not record.complete:
            return
        self.recent.append(record)
        if self.episodes % self.stride == 0:
            self.points.append(
                CurvePoint(
                    record.real_actions,
                    record.n_s,
                    record.l_t,
                    statistics.fmean(r.n_s for r in self.recent),
                    statistics.fmean(r.l_t for r in self.recent),
                )
            )
            if len(self.points) >= self.capacity:
                self.points = self.points[::2]
                self.stride *= 2
        self.episodes += 1


def random_start(board: Board, rng: random.Random) -> State:
    """A valid start state (non-empty mask, pointer not on it), uniform over all of them."""
    n = board.n_cells
    p = rng.randrange(n)
    m = rng.randrange(1, 1 << (n - 1))  # n - 1 bits, the pointer's bit left out
    low = m & ((1 << p) - 1)
    return State(p, low | (m >> p) << (p + 1))


# --- optimal returns and greedy paths -----------------------------------------------------


def optimal_return(board: Board, state: State, v_b: float, task: Task | None = None) -> float:
    """The task optimum; Held-Karp over black cells is exact when no white detour can pay.

    With a `task` (its v_b wins), its costs and slip; the stochastic optimum is an expected
    return.
    """
    if task is not None and not task.is_default:
        return _task_optimum(task, state)
    v_b = v_b if task is None else task.v_b
    d2_max = float(board.sq_dist.max())
    if v_b >= d2_max - 1:  # a white detour costs v_b + (>= 1) > any direct step
        return exact_optimal_return(board, state)
    return float(_value_table(board.rows, board.cols, v_b)[board.state_index(state)])


@cache
def _value_table(rows: int, cols: int, v_b: float) -> np.ndarray:
    return value_iteration(Board(rows, cols), v_b).values


def _task_optimum(task: Task, state: State) -> float:
    if task.deterministic and not task.white_detours_pay():
        return exact_optimal_return(task.board, state, task)
    if task.deterministic:
        values = task.memo("values", lambda: value_iteration(task.board, task=task).values)
        return float(values[task.board.state_index(state)])
    return _stochastic_solution(task, state.black).value(state)


def _stochastic_solution(task: Task, black: int) -> SubsetSolution:
    """The slipping task's optimum over the subsets of `black`, kept on the task."""
    targets = task.board.black_cells(black)
    return task.memo(
        ("subsets", black), lambda: solve_subsets(task.cost, task.v_b, task.landing, targets)
    )


def _all_optima_of(
    board: Board, v_b: float, task: Task | None
) -> tuple[tuple[State, ...], np.ndarray]:
    if task is None or task.is_default:
        return _all_optima(board.rows, board.cols, float(v_b if task is None else task.v_b))
    return task.memo("all_optima", lambda: _task_optima(task))


def _task_optima(task: Task) -> tuple[tuple[State, ...], np.ndarray]:
    """Every valid start state's optimum; with slip from one solve over the whole board
    (a solve per black mask did the same work 2**(n-1) times over)."""
    starts = tuple(valid_start_states(task.board))
    if task.deterministic:
        return starts, np.array([_task_optimum(task, s) for s in starts])
    full = _stochastic_solution(task, (1 << task.n_cells) - 1)
    return starts, np.array([full.value(s) for s in starts])


@cache
def _all_optima(rows: int, cols: int, v_b: float) -> tuple[tuple[State, ...], np.ndarray]:
    board = Board(rows, cols)
    starts = valid_start_states(board)
    return tuple(starts), np.array([optimal_return(board, s, v_b) for s in starts])


@dataclass(frozen=True)
class GreedyPath:
    cells: tuple[int, ...]  # cells sent to, start excluded
    ret: float
    done: bool  # False when it looped or hit the cap


def greedy_path(
    agent: Agent,
    board: Board,
    start: State,
    v_b: float,
    cap: int | None = None,
    task: Task | None = None,
) -> GreedyPath:
    """Follow the agent's greedy actions on the logic board from `start`.

    A path longer than `cap` (4 * n_cells) or one that revisits a state (the greedy policy
    is deterministic, so it would loop for ever) is not done and never optimal. With a
    `task`, moves cost what it says and land where they are sent (the intended path).
    """
    cap = 4 * board.n_cells if cap is None else cap
    env = LogicBoard(board, v_b) if task is None else LogicBoard(board, task=task.without_slip())
    s = env.reset(start)
    seen = {s}
    cells: list[int] = []
    total = 0.0
    while len(cells) < cap:
        a = agent.greedy_action(s)
        s, r, done = env.step(a)
        cells.append(a)
        total += r
        if done:
            return GreedyPath(tuple(cells), total, True)
        if s in seen:
            break
        seen.add(s)
    return GreedyPath(tuple(cells), total, False)


def is_optimal(path: GreedyPath, optimum: float) -> bool:
    return path.done and close_to(path.ret, optimum)


def close_to(value: float, optimum: float) -> bool:
    return abs(value - optimum) <= RETURN_ATOL * max(1.0, abs(optimum))


def greedy_policy_values(agent: Agent, task: Task, black: int) -> SubsetSolution:
    """The agent's greedy policy over every state whose black cells lie in `black`, and its
    exact expected return from each of them on `task` (-inf where it may never finish)."""
    board = task.board
    targets = board.black_cells(black)
    k, n = len(targets), board.n_cells
    policy = np.full((n, 1 << k), -1, dtype=np.int64)
    scored = SubsetSolution(tuple(targets), np.zeros(policy.shape), policy, 0)
    for m in range(1, 1 << k):
        mask = scored.board_mask(m)
        for p in range(n):
            policy[p, m] = agent.greedy_action(State(p, mask))
    values = evaluate_subsets(task.cost, task.v_b, task.landing, targets, policy)
    return replace(scored, values=values)


def fraction_optimal(agent: Agent, board: Board, v_b: float, task: Task | None = None) -> float:
    """Protocol (b): the share of all valid start states whose greedy path (greedy policy,
    with slipping moves) is optimal."""
    n_valid = count_start_states(board)
    if n_valid > MAX_FRACTION_STATES:
        raise BoardSpecError(
            f"a {board.rows}x{board.cols} board has {n_valid} start states; scoring all of "
            f"them is limited to {MAX_FRACTION_STATES}"
        )
    starts, optima = _all_optima_of(board, v_b, task)
    if task is not None and not task.deterministic:
        scored = greedy_policy_values(agent, task, (1 << board.n_cells) - 1)
        hits = sum(close_to(scored.value(s), opt) for s, opt in zip(starts, optima, strict=True))
        return hits / len(starts)
    hits = sum(
        is_optimal(greedy_path(agent, board, s, v_b, task=task), opt)
        for s, opt in zip(starts, optima, strict=True)
    )
    return hits / len(starts)


# --- the loop --------------------------------------------------------------------------


@dataclass
class LoopState:
    """All the loop needs to go on where it stopped."""

    seed: int
    real_actions: int = 0
    episodes: int = 0  # episodes completed
    compute_s: float = 0.0  # agent time: begin_episode, act and observe
    flips: list[int] = field(default_factory=list)  # real actions where optimality toggled
    rng: random.Random = field(init=False)
    # The episode in progress (None between episodes).
    state: State | None = None
    ep_start: State | None = None
    ep_steps: int = 0
    ep_return: float = 0.0
    ep_cells: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)

    def to_arrays(self) -> dict[str, np.ndarray]:
        active = self.state is not None and self.ep_start is not None
        return {
            "seed": ints_array(self.seed),
            "real_actions": np.array(self.real_actions, dtype=np.int64),
            "episodes": np.array(self.episodes, dtype=np.int64),
            "compute_s": np.array(self.compute_s),
            "flips": np.array(self.flips, dtype=np.int64),
            "rng": rng_to_array(self.rng),
            "ep_active": np.array(active),
            "ep_state": ints_array(self.state if active else (0, 0)),
            "ep_start": ints_array(self.ep_start if active else (0, 0)),
            "ep_steps": np.array(self.ep_steps if active else 0, dtype=np.int64),
            "ep_return": np.array(self.ep_return if active else 0.0),
            "ep_cells": np.array(self.ep_cells if active else [], dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> LoopState:
        def scalar(key: str, kind: str) -> np.ndarray:
            return require_array(arrays, key, kind, ())

        loop = cls(int(require_ints(arrays, "seed", ()).item()))
        loop.real_actions = int(scalar("real_actions", "i"))
        loop.episodes = int(scalar("episodes", "i"))
        loop.compute_s = float(scalar("compute_s", "f"))
        loop.flips = [int(x) for x in require_array(arrays, "flips", "i", (None,))]
        loop.rng = rng_from_array(require_array(arrays, "rng", "u", (626,)))
        if bool(scalar("ep_active", "b")):
            loop.state = State(*require_ints(arrays, "ep_state", (2,)).tolist())
            loop.ep_start = State(*require_ints(arrays, "ep_start", (2,)).tolist())
            loop.ep_steps = int(scalar("ep_steps", "i"))
            loop.ep_return = float(scalar("ep_return", "f"))
            loop.ep_cells = [int(x) for x in require_array(arrays, "ep_cells", "i", (None,))]
        return loop


EpisodeCallback = Callable[[EpisodeRecord], None]
ActionCallback = Callable[["Trainer"], None]


class Trainer:
    """Drives an agent on an environment for a number of real actions.

    `start`: a fixed start state, or None for uniformly drawn valid start states.
    `check_start`: score the greedy path from this state after every real action (protocol
    a); the record is `loop.flips` and `first_optimal`.
    """

    def __init__(
        self,
        env: Environment,
        agent: Agent,
        *,
        start: State | None,
        seed: int = 0,
        check_start: State | None = None,
        on_episode: Sequence[EpisodeCallback] = (),
        on_action: Sequence[ActionCallback] = (),
        max_episode_steps: int | None = None,
        loop: LoopState | None = None,
    ) -> None:
        if start is not None and start.black == 0:
            raise BoardSpecError("the start state has no black cell to touch")
        self.env, self.agent, self.start = env, agent, start
        self.board = env.board
        self.v_b = float(env.v_b)
        self.task: Task | None = getattr(env, "task", None)
        self.loop = loop if loop is not None else LoopState(seed)
        self.on_episode, self.on_action = list(on_episode), list(on_action)
        self.max_episode_steps = max_episode_steps
        self.check_start = check_start
        self._checked_version: int | None = None
        self.optimal_now = False
        # Set from outside (a signal handler): the loop ends after the real action in hand.
        self.stop_requested = False
        if check_start is not None:
            self.optimum = optimal_return(self.board, check_start, self.v_b, self.task)
            self.optimal_now = len(self.loop.flips) % 2 == 1
            if self.loop.real_actions == 0 and not self.loop.flips:
                self._check()

    @property
    def first_optimal(self) -> int | None:
        return self.loop.flips[0] if self.loop.flips else None

    def _check(self) -> None:
        """Re-score the greedy path if the agent's greedy policy may have changed."""
        version = self.agent.version
        if version == self._checked_version or self.check_start is None:
            return
        self._checked_version = version
        start = self.check_start
        if self.task is not None and not self.task.deterministic:
            value = greedy_policy_values(self.agent, self.task, start.black).value(start)
            now = close_to(value, self.optimum)
        else:
            path = greedy_path(self.agent, self.board, start, self.v_b, task=self.task)
            now = is_optimal(path, self.optimum)
        if now != self.optimal_now:
            self.loop.flips.append(self.loop.real_actions)
            self.optimal_now = now

    def _record(self, complete: bool) -> EpisodeRecord:
        loop = self.loop
        assert loop.ep_start is not None
        n_s, l_t = episode_metrics(self.board, loop.ep_start, loop.ep_cells)
        return EpisodeRecord(
            episode=loop.episodes,
            real_actions=loop.real_actions,
            steps=loop.ep_steps,
            ret=loop.ep_return,
            n_s=n_s,
            l_t=l_t,
            start_position=loop.ep_start.position,
            start_black=loop.ep_start.black,
            complete=complete,
        )

    def run(self, until: int) -> LoopState:
        """Train until `loop.real_actions == until` (or `stop_requested`, between actions)."""
        loop, env, agent = self.loop, self.env, self.agent
        clock = time.perf_counter
        tracking = self.check_start is not None
        max_steps = self.max_episode_steps
        if loop.state is not None:
            env.reset(loop.state)  # a resumed episode: putting the pointer back is free
        while loop.real_actions < until and not self.stop_requested:
            if loop.state is None:
                s = self.start if self.start is not None else random_start(self.board, loop.rng)
                env.reset(s)
                t0 = clock()
                agent.begin_episode(s)
                loop.compute_s += clock() - t0
                loop.state, loop.ep_start = s, s
                loop.ep_steps, loop.ep_return, loop.ep_cells = 0, 0.0, []
            s = loop.state
            t0 = clock()
            a = agent.act(s)
            t1 = clock()
            s_next, r, done = env.step(a)
            t2 = clock()
            agent.observe(s, a, r, s_next, done)
            loop.compute_s += (t1 - t0) + (clock() - t2)
            loop.real_actions += 1
            loop.ep_steps += 1
            loop.ep_return += r
            loop.ep_cells.append(s_next.position)  # where the pointer is, not where it was sent
            loop.state = s_next
            if tracking:
                self._check()
            for callback in self.on_action:
                callback(self)
            truncated = max_steps is not None and loop.ep_steps >= max_steps
            if done or truncated:
                record = self._record(complete=done)
                loop.episodes += 1
                loop.state = None
                for callback in self.on_episode:
                    callback(record)
        if loop.state is not None:
            record = self._record(complete=False)
            for callback in self.on_episode:
                callback(record)
        return loop


def optimal_at(flips: Sequence[int], k: int) -> bool:
    """Whether the greedy path was optimal after k real actions, from the flip record."""
    return sum(1 for f in flips if f <= k) % 2 == 1


def first_stable(flips: Sequence[int], hold: int, total: int) -> int | None:
    """First real action from which the greedy path stayed optimal for `hold` more."""
    for i in range(0, len(flips), 2):
        on = flips[i]
        off = flips[i + 1] if i + 1 < len(flips) else None
        if (off is None and total >= on + hold) or (off is not None and off > on + hold):
            return on
    return None


def run_summary(trainer: Trainer, wall_s: float) -> dict[str, Any]:
    """What a run's summary.json says about its learning: counts, protocol (a) from the
    check start (first optimal, greedy path and return against the optimum), protocol (b)
    on random starts where the board is small enough, and compute per real action.

    On the run's task: with slipping moves the greedy path is the one intended (no move
    slipping) and greedy_return the greedy policy's exact expected return (None if it may
    never finish), to compare with the expected optimum, as the run's checks did."""
    loop, board, agent, check = trainer.loop, trainer.board, trainer.agent, trainer.check_start
    task = trainer.task
    out: dict[str, Any] = {
        "real_actions": loop.real_actions,
        "episodes": loop.episodes,
        "first_optimal": trainer.first_optimal if check is not None else None,
        "greedy_path": None,
        "greedy_return": None,
        "optimal_return": None,
        "greedy_optimal": None,
        "fraction_optimal": None,
        "compute_ms_per_action": 1e3 * loop.compute_s / max(loop.real_actions, 1),
        "wall_s": wall_s,
    }
    if check is not None:
        path = greedy_path(agent, board, check, trainer.v_b, task=task)
        out["greedy_path"] = _cells(board, [check.position, *path.cells])
        out["greedy_return"] = path.ret if path.done else None
        if task is not None and not task.deterministic:
            expected = greedy_policy_values(agent, task, check.black).value(check)
            out["greedy_return"] = expected if np.isfinite(expected) else None
        out["optimal_return"] = optimal_return(board, check, trainer.v_b, task)
        out["greedy_optimal"] = trainer.optimal_now
    if trainer.start is None:
        n_valid = count_start_states(board)
        if n_valid <= MAX_FRACTION_STATES:
            out["fraction_optimal"] = fraction_optimal(agent, board, trainer.v_b, task)
    if task is not None and not task.is_default:
        out["task"] = task.describe()
    return out


def _cells(board: Board, cells: Iterable[int]) -> list[list[int]]:
    return [list(board.rc(int(c))) for c in cells]
