"""Exact optimum of the checkerboard task: Held-Karp over the black cells.

The learner's return is minus the sum of squared steps, so its optimum is a shortest
Hamiltonian path from the start cell through all black cells under squared step costs;
l_t measures Euclidean length, whose optimum is the same problem under `board.dist`. With
`v_b` at or above its default no optimal path visits a white cell (TASK.md), so black
cells alone decide both. Value iteration over the full MDP (`learning.value_iteration`)
checks this reading.

A cost table (`learning.task.Task`) replaces the squared steps of the "return" objective;
the same caveat holds with `Task.white_detours_pay`. Slipping moves have no path optimum
(`learning.value_iteration` solves that task).

Ties: among equally short paths (to a relative 1e-9) the lexicographically smallest
visiting order of cell indices wins, so results are deterministic and independent of the
order in which `targets` is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Literal

import numpy as np

from learning.board import Board, State
from learning.metrics import episode_metrics, path_length
from learning.reward import default_v_b, step

if TYPE_CHECKING:
    from learning.task import Task

Objective = Literal["return", "length"]

# Relative tolerance under which two path costs count as a tie (see the module docstring).
TIE_RTOL = 1e-9

# The table holds 2**k * k floats and the largest layer's temporaries C(k, k/2) * k**2 / 2:
# ~20 MB at 16 targets, ~100 MB at 18, ~450 MB at 20.
MAX_TARGETS = 18


@cache
def _layers(k: int) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]:
    """Per popcount s = 1..k: the subsets R, their members j (n, s) and R without j."""
    masks = np.arange(1 << k)
    bits = (masks[:, None] >> np.arange(k)) & 1
    popcount = bits.sum(axis=1)
    layers = []
    for s in range(1, k + 1):
        subsets = masks[popcount == s]
        members = np.nonzero(bits[subsets])[1].reshape(len(subsets), s)
        layers.append((subsets, members, subsets[:, None] ^ (1 << members)))
    return tuple(layers)


def _suffix_table(between: np.ndarray) -> np.ndarray:
    """h[R, i]: cheapest path from target i through every target in subset R (i not in R).

    Computed layer by layer over |R|, each layer in one vectorised step over all its
    subsets and their members; h[0, i] = 0.
    """
    k = len(between)
    h = np.zeros((1 << k, k))
    to_member = between.T  # to_member[j, i] = cost of the step i -> j
    for subsets, members, rest in _layers(k):
        # cand[n, s, i] = cost(i -> members[n, s]) + h[rest[n, s], members[n, s]]
        cand = to_member[members] + h[rest, members][..., None]
        h[subsets] = cand.min(axis=1)
    return h


def held_karp(cost: np.ndarray, start: int, targets: Sequence[int]) -> tuple[list[int], float]:
    """Shortest path from `start` through every cell in `targets` under step costs `cost`.

    `cost` is any non-negative n x n matrix (cost[i, j] = step i -> j, asymmetric allowed).
    Returns the visiting order (start excluded) and its total cost; ties as in the module
    docstring. O(2**k * k**2) time, O(2**k * k) memory for k targets.
    """
    cost = np.asarray(cost, dtype=float)
    if cost.ndim != 2 or cost.shape[0] != cost.shape[1]:
        raise ValueError(f"cost must be a square matrix, got shape {cost.shape}")
    n = cost.shape[0]
    if not np.all(np.isfinite(cost)) or np.any(cost < 0):
        raise ValueError("cost must be finite and non-negative")
    cells = sorted(set(int(t) for t in targets))
    if len(cells) != len(targets):
        raise ValueError(f"targets contain duplicates: {list(targets)}")
    if not 0 <= start < n or any(not 0 <= t < n for t in cells):
        raise ValueError(f"start {start} and targets must be cell indices below {n}")
    if start in cells:
        raise ValueError(f"start {start} must not be one of the targets")
    k = len(cells)
    if k > MAX_TARGETS:
        raise ValueError(f"Held-Karp handles at most {MAX_TARGETS} targets (black cells), got {k}")
    if k == 0:
        return [], 0.0
    idx = np.array(cells)
    between = cost[np.ix_(idx, idx)]
    h = _suffix_table(between)
    # Walk forward from the start, taking the lowest target that stays on an optimal path.
    order: list[int] = []
    remaining = (1 << k) - 1
    step = cost[start, idx]
    total = 0.0
    while remaining:
        left = np.nonzero((remaining >> np.arange(k)) & 1)[0]
        values = step[left] + h[remaining ^ (1 << left), left]
        best = values.min()
        j = int(left[np.argmax(values <= best + TIE_RTOL * max(best, 1.0))])
        total += float(step[j])
        order.append(cells[j])
        remaining ^= 1 << j
        step = between[j]
    return order, total


def as_state(board: Board, start: int | State) -> State:
    """A start cell is reset (it turns white); a State is taken as it is."""
    return State(*start) if isinstance(start, tuple) else board.reset(int(start))


def objective_cost(board: Board, objective: Objective, task: Task | None = None) -> np.ndarray:
    """Step costs whose path sum the objective minimises: squared steps (or the task's cost
    table) or Euclidean."""
    if objective == "return":
        return board.sq_dist if task is None else task.cost
    if objective == "length":
        return board.dist
    raise ValueError(f"objective must be 'return' or 'length', got {objective!r}")


def optimal_order(
    board: Board, start: int | State, objective: Objective = "return", task: Task | None = None
) -> tuple[list[int], float]:
    """Held-Karp on the board: visiting order of the black cells and the objective's cost.

    For "return" the cost is minus the optimal return; for "length" the Euclidean length.
    """
    state = as_state(board, start)
    return held_karp(
        objective_cost(board, objective, task), state.position, board.black_cells(state.black)
    )


def optimal_return(board: Board, start: int | State, task: Task | None = None) -> float:
    """The best achievable return from the start (0 when nothing is black)."""
    return -optimal_order(board, start, "return", task)[1]


@dataclass(frozen=True)
class EpisodeSummary:
    """One episode (an optimal one, for `optimum`): the cells sent to, and its scores."""

    start: int
    order: tuple[int, ...]
    episode_return: float
    length: float
    n_s: float
    l_t: float

    @property
    def path(self) -> tuple[int, ...]:
        return (self.start, *self.order)


def optimum(
    board: Board,
    start: int | State,
    objective: Objective = "return",
    task: Task | None = None,
) -> EpisodeSummary:
    """The objective's optimal path from the start with its return, length, n_s and l_t."""
    state = as_state(board, start)
    if state.black == 0:
        raise ValueError("no black cell left to touch from this start")
    order, _ = optimal_order(board, state, objective, task)
    return describe(board, state, order, task=task)


def describe(
    board: Board,
    start: int | State,
    order: Sequence[int],
    v_b: float | None = None,
    task: Task | None = None,
) -> EpisodeSummary:
    """Return (eq. 9 or the task's costs, white targets at -v_b), length, n_s and l_t of
    sending the pointer along `order` (every move landing where sent); `v_b` defaults to the
    task's or `default_v_b(board)`."""
    state = as_state(board, start)
    if v_b is None:
        v_b = default_v_b(board) if task is None else task.v_b
    cost = None if task is None else task.cost
    total = 0.0
    s = state
    for cell in order:
        s, r, _ = step(board, s, int(cell), v_b, cost)
        total += r
    n_s, l_t = episode_metrics(board, state, order)
    return EpisodeSummary(
        start=state.position,
        order=tuple(int(c) for c in order),
        episode_return=total,
        length=path_length(board, [state.position, *order]),
        n_s=n_s,
        l_t=l_t,
    )
