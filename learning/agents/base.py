"""The shared agent interface and the pieces the tabular learners have in common.

Every learner sees only states, actions and rewards of real transitions (`observe`); it never
sees the reward formula or the environment. `version` grows whenever the greedy policy may
have changed, so the training loop re-checks the greedy path only then. `state_arrays` /
`load_arrays` carry the whole learner state as plain numpy arrays (NPZ without pickle), which
is what checkpoints and run folders store. State indices (`p * 2**n + mask`) outgrow int64
from 63 cells on: they are stored with `ints_array` / read with `require_ints`, which keep
int64 where every value fits (so files of smaller boards are unchanged) and use uint64 words
otherwise.
"""

from __future__ import annotations

import math
import random
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from learning.board import Board, BoardSpecError, State

# A dense table holds n_cells * 2**n_cells * n_cells floats; past this many cells use a
# sparse table (10 cells: 0.8 MB dense, 12 cells: 14 MB).
DENSE_AUTO_CELLS = 10
# Refuse a dense table above this many entries (16 cells would need 8.6 GB).
DENSE_MAX_ENTRIES = 1 << 26


class AgentStateError(ValueError):
    """Stored learner arrays that do not belong to this learner or are damaged."""


@dataclass(frozen=True)
class Interval:
    """The values a numeric hyper-parameter may take, e.g. alpha in (0, 1]."""

    low: float
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        high = "inf)" if math.isinf(self.high) else f"{self.high:g}{')' if self.high_open else ']'}"
        return f"{'(' if self.low_open else '['}{self.low:g}, {high}"


UNIT = Interval(0.0, 1.0)  # a probability: [0, 1]
STEP = Interval(0.0, 1.0, low_open=True)  # a step size or discount: (0, 1]


class Agent(ABC):
    """A learner for the checkerboard task; `params` are its (JSON-able) hyper-parameters.

    `ranges` names the interval of each numeric parameter that has one; the others must be
    finite and >= 0. `state_arrays` returns arrays the agent never changes afterwards
    (copies of its live tables), so a caller may keep them while it goes on learning.
    """

    name: ClassVar[str]
    defaults: ClassVar[dict[str, Any]] = {}
    ranges: ClassVar[dict[str, Interval]] = {}

    def __init__(self, board: Board, seed: int, **params: Any) -> None:
        unknown = set(params) - set(self.defaults)
        if unknown:
            raise ValueError(
                f"{self.name}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                f"known: {', '.join(sorted(self.defaults)) or 'none'}"
            )
        for key, value in params.items():
            check_param(self.name, key, value, self.defaults[key], self.ranges.get(key))
        self.board = board
        self.seed = int(seed)
        self.params: dict[str, Any] = {**self.defaults, **params}
        self._version = 0
        self.real_steps = 0  # real transitions observed

    @property
    def version(self) -> int:
        """Grows whenever the greedy policy may have changed."""
        return self._version

    def can_represent(self, board: Board) -> bool:
        """Tables over the full state space of one geometry hold any colouring of it."""
        return board.rows == self.board.rows and board.cols == self.board.cols

    def begin_episode(self, state: State) -> None:  # noqa: B027  (optional hook)
        """Called with the start state before the first real action of an episode."""

    @abstractmethod
    def act(self, state: State, greedy: bool = False) -> int:
        """The action to take in `state` (exploring unless `greedy`)."""

    @abstractmethod
    def greedy_action(self, state: State) -> int: ...

    @abstractmethod
    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        """Learn from one real transition."""

    @abstractmethod
    def state_arrays(self) -> dict[str, np.ndarray]: ...

    @abstractmethod
    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None: ...

    def q_matrix(self) -> np.ndarray | None:
        """(n_actions, n_states) action values for the paper's Figs. 13-14, if tabular."""
        return None


def check_param(
    agent: str, key: str, value: Any, default: Any, interval: Interval | None = None
) -> None:
    """A hyper-parameter (from the command line or a run folder's config) of its default's
    type, within `interval` (default: finite and >= 0)."""
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"{agent}: parameter {key} must be text, got {value!r}")
        return
    integer = isinstance(default, int)
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds):
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{agent}: parameter {key} must be {kind}, got {value!r}")
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{agent}: parameter {key} must be finite and >= 0, got {value!r}")
    if interval is not None and value not in interval:
        raise ValueError(f"{agent}: parameter {key} must lie in {interval}, got {value!r}")


def rng_to_array(rng: random.Random) -> np.ndarray:
    """Mersenne Twister state as uint64 (625 words + version): no pickle needed."""
    version, internal, gauss = rng.getstate()
    if gauss is not None:
        raise ValueError("rng holds a cached gauss value; it cannot be stored")
    return np.array([version, *internal], dtype=np.uint64)


def rng_from_array(array: np.ndarray) -> random.Random:
    a = np.asarray(array)
    if a.shape != (626,) or a.dtype != np.uint64:
        raise AgentStateError("rng state must be 626 uint64 words")
    rng = random.Random()
    try:
        rng.setstate((int(a[0]), tuple(int(x) for x in a[1:]), None))
    except (ValueError, TypeError) as exc:
        raise AgentStateError(f"bad rng state: {exc}") from None
    return rng


def require_array(
    arrays: Mapping[str, np.ndarray], key: str, kind: str, shape: tuple[int | None, ...]
) -> np.ndarray:
    """One stored array, checked for its numpy kind letter ('f', 'i', 'u', 'b'), shape
    (None = any length) and finiteness."""
    if key not in arrays:
        raise AgentStateError(f"agent state lacks array {key!r}")
    a = np.asarray(arrays[key])
    if a.dtype.kind != kind or a.ndim != len(shape):
        raise AgentStateError(f"agent array {key!r} has dtype {a.dtype} and {a.ndim} dims")
    if any(want is not None and got != want for got, want in zip(a.shape, shape, strict=True)):
        raise AgentStateError(f"agent array {key!r} has shape {a.shape}, expected {shape}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise AgentStateError(f"agent array {key!r} holds non-finite values")
    return a


def ints_array(values: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Non-negative integers of any size (state indices, seeds) as an array without pickle:
    int64 where all fit, else uint64 words along an extra last axis, least significant
    first. `shape` reshapes first (so an empty list keeps its dimensions)."""
    try:
        flat = np.array(values, dtype=np.int64)
        return flat if shape is None else flat.reshape(shape)
    except OverflowError:
        pass
    obj = np.array(values, dtype=object)
    if shape is not None:
        obj = obj.reshape(shape)
    if any(v < 0 for v in obj.flat):
        raise ValueError("ints_array stores large integers only when none is negative")
    words = max(1, -(-max(int(v).bit_length() for v in obj.flat) // 64))
    mask = (1 << 64) - 1
    parts = [np.asarray((obj >> (64 * i)) & mask, dtype=object) for i in range(words)]
    return np.stack([part.astype(np.uint64) for part in parts], axis=-1)


def require_ints(
    arrays: Mapping[str, np.ndarray], key: str, shape: tuple[int | None, ...]
) -> np.ndarray:
    """An array written by `ints_array`, checked for `shape`: int64 as it is, uint64 words
    as an object array of Python ints (either way `.tolist()` gives ints)."""
    if key not in arrays:
        raise AgentStateError(f"agent state lacks array {key!r}")
    a = np.asarray(arrays[key])
    if a.dtype.kind == "i" and a.ndim == len(shape):
        return require_array(arrays, key, "i", shape)
    if a.dtype != np.uint64 or a.ndim != len(shape) + 1 or a.shape[-1] < 1:
        raise AgentStateError(f"agent array {key!r} has dtype {a.dtype} and {a.ndim} dims")
    if any(want is not None and got != want for got, want in zip(a.shape, shape, strict=False)):
        raise AgentStateError(f"agent array {key!r} has shape {a.shape[:-1]}, expected {shape}")
    out = np.zeros(a.shape[:-1], dtype=object)
    for i in range(a.shape[-1]):
        out[...] = out + (a[..., i].astype(object) << (64 * i))
    return out


def require_transitions(
    arrays: Mapping[str, np.ndarray], pair_key: str, n_states: int, n_actions: int
) -> list[tuple[int, int, float, int, bool]]:
    """A stored model of real transitions as (s, a, r, s*, done) rows: `pair_key` holds
    (s, a), `model_reward`, `model_next` and `model_done` the rest; indexes checked."""
    pairs = require_ints(arrays, pair_key, (None, 2))
    n = len(pairs)
    reward = require_array(arrays, "model_reward", "f", (n,))
    nxt = require_ints(arrays, "model_next", (n,))
    done = require_array(arrays, "model_done", "b", (n,))
    if n and not (
        0 <= pairs[:, 0].min() <= pairs[:, 0].max() < n_states
        and 0 <= pairs[:, 1].min() <= pairs[:, 1].max() < n_actions
        and 0 <= nxt.min() <= nxt.max() < n_states
    ):
        raise AgentStateError("the stored transition model holds states or actions off the board")
    return list(
        zip(
            pairs[:, 0].tolist(),
            pairs[:, 1].tolist(),
            reward.tolist(),
            nxt.tolist(),
            done.tolist(),
            strict=True,
        )
    )


SPARSE_START_ROWS = 64  # a sparse table's first room for rows; it doubles when full


class QTable:
    """Action values Q(s, a): dense numpy rows where they fit, a dict of rows otherwise.

    Initial values are uniform in [0, init_scale] (optimistic: every return is <= 0, as the
    paper's Fig. 13). A sparse row is drawn from (seed, state) when first touched, so the
    table does not depend on the order states were met. The table keeps the greedy action of
    every row and bumps `version` only when an update changes one.
    """

    def __init__(self, board: Board, seed: int, init_scale: float, table: str = "auto") -> None:
        n = board.n_cells
        if table == "auto":
            table = "dense" if n <= DENSE_AUTO_CELLS else "sparse"
        if table == "dense" and board.n_states * n > DENSE_MAX_ENTRIES:
            raise BoardSpecError(
                f"a dense Q table for a {board.rows}x{board.cols} board needs "
                f"{board.n_states * n:.3g} entries (limit {DENSE_MAX_ENTRIES}); use a sparse table"
            )
        if table not in ("dense", "sparse"):
            raise ValueError(f"table must be auto, dense or sparse, got {table!r}")
        self.n_actions = n
        self.dense = table == "dense"
        self.seed = seed
        self.init_scale = float(init_scale)
        self.version = 0
        if self.dense:
            rng = np.random.default_rng(seed)
            self.q = rng.uniform(0.0, self.init_scale, (board.n_states, n))
            self.greedy: list[int] | dict[int, int] = self.q.argmax(axis=1).tolist()
        else:
            # Rows in the order first met, in one growing array (a checkpoint copies it in
            # one piece, where sorting and stacking the rows grew with the states met);
            # `rows` maps a state to its row, a view into it.
            self.rows: dict[int, np.ndarray] = {}
            self._keys: list[int] = []
            self._values = np.empty((SPARSE_START_ROWS, n))
            self.greedy = {}

    def row(self, s: int) -> np.ndarray:
        if self.dense:
            return self.q[s]
        r = self.rows.get(s)
        if r is None:
            fresh = np.random.default_rng((self.seed, s)).uniform(
                0.0, self.init_scale, self.n_actions
            )
            r = self._append(s, fresh)
            self.greedy[s] = int(r.argmax())
        return r

    def _append(self, s: int, values: np.ndarray) -> np.ndarray:
        i = len(self._keys)
        if i == len(self._values):  # twice the room, and every row's view moved there
            grown = np.empty((2 * i, self.n_actions))
            grown[:i] = self._values
            self._values = grown
            for j, key in enumerate(self._keys):
                self.rows[key] = grown[j]
        self._values[i] = values
        self._keys.append(s)
        self.rows[s] = r = self._values[i]
        return r

    def best(self, s: int) -> int:
        if self.dense:
            return self.greedy[s]
        if s not in self.rows:
            self.row(s)
        return self.greedy[s]

    def value(self, s: int) -> float:
        return float(self.row(s)[self.best(s)])

    def update(self, s: int, a: int, delta: float) -> None:
        """Q(s, a) += delta, keeping the greedy action (lowest index among ties)."""
        row = self.row(s)
        g = self.greedy[s]
        row[a] += delta
        if a == g:
            if delta < 0:
                new = int(row.argmax())
                if new != g:
                    self.greedy[s] = new
                    self.version += 1
        elif row[a] > row[g] or (row[a] == row[g] and a < g):
            self.greedy[s] = a
            self.version += 1

    def arrays(self) -> dict[str, np.ndarray]:
        if self.dense:
            return {"q": self.q.copy()}
        n = len(self._keys)
        return {"q_keys": ints_array(self._keys, (-1,)), "q_values": self._values[:n].copy()}

    def load(self, arrays: Mapping[str, np.ndarray], n_states: int) -> None:
        if self.dense:
            q = require_array(arrays, "q", "f", (n_states, self.n_actions))
            self.q = q.astype(float).copy()
            self.greedy = self.q.argmax(axis=1).tolist()
        else:
            keys = require_ints(arrays, "q_keys", (None,))
            values = require_array(arrays, "q_values", "f", (len(keys), self.n_actions))
            if len(keys) and (keys.min() < 0 or keys.max() >= n_states):
                raise AgentStateError("agent array 'q_keys' holds states outside the board")
            order = [int(k) for k in keys.tolist()]
            if len(set(order)) != len(order):
                raise AgentStateError("agent array 'q_keys' holds a state twice")
            self.rows, self._keys = {}, []
            self._values = np.empty((max(SPARSE_START_ROWS, len(order)), self.n_actions))
            for k, v in zip(order, values.astype(float), strict=True):
                self._append(k, v)
            self.greedy = {k: int(v.argmax()) for k, v in self.rows.items()}
        self.version += 1

    def matrix(self) -> np.ndarray | None:
        return self.q.T.copy() if self.dense else None


class EpsilonGreedy:
    """epsilon(t) = max(eps_min, epsilon / (1 + t / eps_decay)), t = real steps so far.

    A constant epsilon keeps on-policy learners paying for exploratory white moves (TASK.md's
    prototype notes); a harmonic decay keeps early exploration and lets the greedy path settle.
    eps_decay = 0 means constant epsilon.
    """

    def __init__(self, epsilon: float, eps_decay: float, eps_min: float) -> None:
        if epsilon not in UNIT or eps_min not in UNIT or eps_decay < 0:
            raise ValueError("epsilon and eps_min must lie in [0, 1] and eps_decay >= 0")
        self.epsilon, self.eps_decay, self.eps_min = epsilon, eps_decay, eps_min

    def __call__(self, t: int) -> float:
        if self.eps_decay == 0:
            return self.epsilon
        return max(self.eps_min, self.epsilon / (1.0 + t / self.eps_decay))


def trace_bound(lam: float, eps_trace: float) -> float:
    """Most entries a pruned trace keeps: log(eps_trace) / log(lambda) (TASK.md)."""
    return math.log(eps_trace) / math.log(lam) if 0 < lam < 1 else math.inf
