"""Exact dynamic programming over the full MDP: every (pointer, black mask) state.

It knows nothing of Held-Karp: it backs up eq. (9) rewards (white targets included, at
-v_b) with gamma = 1 until nothing changes, so agreeing with `learning.exact` at the
default v_b checks that no optimal path visits a white cell.

Values start at -inf (pessimistic): after t sweeps a state holds the best return of the
episodes that end within t steps, which reaches the optimum after at most 2 * n_cells
sweeps (no optimal path takes two white steps in a row). Optimistic zeros would not
converge when v_b = 0, where white steps are free.

Task variants (`learning.task`): a cost table only changes the black step costs of the
sweeps above. Slipping moves make a white landing possible from any action, so values within
one black mask depend on each other in cycles and sweeps no longer end; `solve_subsets` then
solves the MDP exactly mask layer by mask layer (fewest black cells first): a mask's values
need only its own layer and the layers below, and within the layer policy iteration solves
the n-position Bellman equations as linear systems, all masks of a layer at once. The same
routine evaluates a given policy (`evaluate_subsets`), which is how a learner's greedy policy
is scored on the stochastic task, and plans for learners on their learned models.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from learning.board import Board, State
from learning.reward import default_v_b

if TYPE_CHECKING:
    from learning.task import Task


@dataclass(frozen=True)
class ValueIterationResult:
    """V and the greedy action (lowest index among ties) per tabular state index."""

    values: np.ndarray  # (n_states,), 0 where no black cell is left
    policy: np.ndarray  # (n_states,), -1 where no black cell is left
    sweeps: int

    def value(self, board: Board, state: State) -> float:
        return float(self.values[board.state_index(state)])


def _masks_with_bit(a: np.ndarray, bit: int) -> np.ndarray:
    """View of the last axis (length 2**n) restricted to masks whose bit `bit` is 0 or 1.

    Splitting mask = hi * 2**(bit+1) + b * 2**bit + lo lets each action's backup use
    strided views instead of gathers: [..., 1, :] has the bit set, [..., 0, :] cleared.
    """
    return a.reshape(*a.shape[:-1], -1, 2, 1 << bit)


def value_iteration(
    board: Board,
    v_b: float | None = None,
    max_sweeps: int | None = None,
    *,
    task: Task | None = None,
) -> ValueIterationResult:
    """Solve the MDP exactly for boards of up to 16 cells (Board.require_dense refuses more).

    With `task` its costs, `v_b` and slip are used (`v_b` must then be left out).
    """
    board.require_dense("value iteration")
    if task is not None:
        if v_b is not None:
            raise ValueError("give v_b or a task, not both")
        if (task.board.rows, task.board.cols) != (board.rows, board.cols):
            raise ValueError("the task is for another board geometry")
        v_b = task.v_b
    v_b = default_v_b(board) if v_b is None else float(v_b)
    if not np.isfinite(v_b) or v_b < 0:
        raise ValueError(f"v_b must be finite and >= 0, got {v_b}")
    n = board.n_cells
    if task is not None and not task.deterministic:
        solution = solve_subsets(task.cost, v_b, task.landing, range(n))
        return ValueIterationResult(
            solution.values.reshape(-1), solution.policy.reshape(-1), solution.iterations
        )
    limit = 2 * n + 2 if max_sweeps is None else max_sweeps
    neg_d2 = -(board.sq_dist if task is None else task.cost)
    v = np.full((n, 1 << n), -np.inf)
    v[:, 0] = 0.0
    cand = np.empty((n, 1 << n))
    for sweep in range(1, limit + 1):
        best = np.full((n, 1 << n), -np.inf)
        policy = np.full((n, 1 << n), -1)
        for a in range(n):
            c_a = _masks_with_bit(cand, a)
            v_a = _masks_with_bit(v[a], a)[None, :, 0, :]
            c_a[:, :, 1, :] = neg_d2[:, a, None, None] + v_a  # black a: -d2(p, a) + V(a, mask - a)
            c_a[:, :, 0, :] = -v_b + v_a  # white a: -v_b + V(a, mask), whatever p is
            better = cand > best  # strict: ties keep the lowest action index
            np.copyto(best, cand, where=better)
            policy[better] = a
        best[:, 0] = 0.0
        policy[:, 0] = -1
        if np.array_equal(best, v):
            return ValueIterationResult(v.reshape(-1), policy.reshape(-1), sweep)
        v = best
    raise RuntimeError(f"value iteration did not converge in {limit} sweeps")


# --- layered dynamic programming over the subsets of some target cells ------------------


@dataclass(frozen=True, eq=False)
class SubsetSolution:
    """Values and policy over (pointer cell, sub-mask of `targets`): bit j of a sub-mask says
    that cell targets[j] is black; every other cell is white. `iterations` counts policy
    iteration rounds over all layers."""

    targets: tuple[int, ...]
    values: np.ndarray  # (n_cells, 2**k); 0 where nothing is black
    policy: np.ndarray  # (n_cells, 2**k) target cell; -1 where nothing is black
    iterations: int

    def submask(self, black: int) -> int | None:
        """The sub-mask of a board mask, or None when it has black cells off the targets."""
        out = 0
        for j, cell in enumerate(self.targets):
            if black >> cell & 1:
                out |= 1 << j
                black &= ~(1 << cell)
        return None if black else out

    def board_mask(self, submask: int) -> int:
        return sum(1 << c for j, c in enumerate(self.targets) if submask >> j & 1)

    def value(self, state: State) -> float:
        m = self.submask(state.black)
        if m is None:
            raise ValueError(f"state {state} has black cells outside {self.targets}")
        return float(self.values[state.position, m])

    def action(self, state: State) -> int:
        m = self.submask(state.black)
        if m is None:
            raise ValueError(f"state {state} has black cells outside {self.targets}")
        return int(self.policy[state.position, m])


@cache
def _popcount_layers(k: int) -> tuple[np.ndarray, ...]:
    """Sub-masks of k bits grouped by popcount 1..k."""
    masks = np.arange(1 << k)
    counts = np.array([bin(m).count("1") for m in range(1 << k)])
    return tuple(masks[counts == j] for j in range(1, k + 1))


def _check_model(
    black_cost: np.ndarray, white_cost: np.ndarray | float, landing: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    black = np.asarray(black_cost, dtype=float)
    n = black.shape[0]
    white = np.broadcast_to(np.asarray(white_cost, dtype=float), (n, n))
    w = np.asarray(landing, dtype=float)
    if black.shape != (n, n) or w.shape != (n, n):
        raise ValueError("costs and landing must be n x n matrices")
    if not (np.all(np.isfinite(black)) and np.all(np.isfinite(white))):
        raise ValueError("costs must be finite")
    if np.any(w < 0) or not np.allclose(w.sum(axis=1), 1.0):
        raise ValueError("each landing row must be a probability distribution")
    return black, white, w


def _layer_model(
    black: np.ndarray,
    white: np.ndarray,
    landing: np.ndarray,
    targets: Sequence[int],
    values: np.ndarray,
    masks: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """For the masks of one layer: K[m, p, a], the expected reward of sending the pointer from
    p to a plus the values of landings that leave the layer, and U[m, a, b], the probability
    that a lands on b and stays in the layer (b white). A landing on a state of value -inf
    (a policy being evaluated may never finish there) makes K -inf only where its chance is
    not 0: a plain product would give 0 * -inf = nan, and nan reads as "never finishes"."""
    gain = np.broadcast_to(-white, (len(masks), *white.shape)).copy()  # (M, p, b)
    stays = np.ones((len(masks), white.shape[0]))  # b white in mask m
    for j, cell in enumerate(targets):
        has = (masks >> j) & 1 == 1
        after = values[cell, masks[has] ^ (1 << j)]
        gain[has, :, cell] = -black[None, :, cell] + after[:, None]
        stays[has, cell] = 0.0
    doomed = np.isneginf(gain)
    k_term = np.where(doomed, 0.0, gain) @ landing.T
    if doomed.any():
        k_term[doomed.astype(float) @ (landing.T > 0) > 0] = -np.inf
    return k_term, landing[None, :, :] * stays[:, None, :]


def _evaluate_layer(k_term: np.ndarray, u_term: np.ndarray, policy: np.ndarray) -> np.ndarray:
    """Values of `policy` (M, n) in one layer; -inf where it may never leave the layer or may
    reach a state that has -inf value."""
    m_idx = np.arange(len(policy))[:, None]
    p_idx = np.arange(policy.shape[1])[None, :]
    trans = u_term[m_idx, policy]  # (M, p, b): stay in the layer and land on b
    reward = k_term[m_idx, p_idx, policy]  # (M, p)
    reach = trans > 0
    exits = trans.sum(axis=2) < 1.0 - 1e-12
    for _ in range(policy.shape[1]):  # can reach a state that leaves the layer
        more = exits | (np.einsum("mpb,mb->mp", reach, exits) > 0)
        if np.array_equal(more, exits):
            break
        exits = more
    bad = ~exits | ~np.isfinite(reward)
    for _ in range(policy.shape[1]):  # can reach a bad state
        more = bad | (np.einsum("mpb,mb->mp", reach, bad) > 0)
        if np.array_equal(more, bad):
            break
        bad = more
    eye = np.eye(policy.shape[1])
    system = np.where(bad[:, :, None], eye, eye - trans)
    rhs = np.where(bad, 0.0, reward)
    v = np.linalg.solve(system, rhs[..., None])[..., 0]
    return np.where(bad, -np.inf, v)


def _subset_dp(
    black_cost: np.ndarray,
    white_cost: np.ndarray | float,
    landing: np.ndarray,
    targets: Sequence[int],
    policy: np.ndarray | None,
) -> SubsetSolution:
    black, white, w = _check_model(black_cost, white_cost, landing)
    cells = tuple(int(t) for t in targets)
    n, k = black.shape[0], len(cells)
    if len(set(cells)) != k or any(not 0 <= c < n for c in cells):
        raise ValueError(f"targets must be distinct cells below {n}, got {cells}")
    values = np.zeros((n, 1 << k))
    chosen = np.full((n, 1 << k), -1, dtype=np.int64)
    rounds = 0
    for masks in _popcount_layers(k):
        k_term, u_term = _layer_model(black, white, w, cells, values, masks)
        if policy is not None:
            pi = np.asarray(policy)[:, masks].T
            v = _evaluate_layer(k_term, u_term, pi)
        else:
            v, pi, used = _improve_layer(k_term, u_term)
            rounds += used
        values[:, masks] = v.T
        chosen[:, masks] = pi.T
    return SubsetSolution(cells, values, chosen, rounds)


def _improve_layer(
    k_term: np.ndarray, u_term: np.ndarray, max_rounds: int = 100
) -> tuple[np.ndarray, np.ndarray, int]:
    """Policy iteration within one layer, from the best action that can leave it; a state
    changes its action only for a strict gain, so ties keep the lowest index."""
    leaves = u_term.sum(axis=2) < 1.0 - 1e-12  # (M, a): some chance to leave the layer
    first = np.where(leaves[:, None, :], k_term, -np.inf)
    pi = first.argmax(axis=2)
    for rounds in range(1, max_rounds + 1):
        v = _evaluate_layer(k_term, u_term, pi)
        finite_v = np.where(np.isfinite(v), v, -1e300)
        q = k_term + np.einsum("mab,mb->ma", u_term, finite_v)[:, None, :]
        current = np.take_along_axis(q, pi[..., None], axis=2)[..., 0]
        best = q.max(axis=2)
        gain = best > current + 1e-10 * (1.0 + np.abs(current))
        if not gain.any():
            return v, pi, rounds
        pi = np.where(gain, q.argmax(axis=2), pi)
    raise RuntimeError(f"policy iteration did not settle in {max_rounds} rounds")


def solve_subsets(
    black_cost: np.ndarray,
    white_cost: np.ndarray | float,
    landing: np.ndarray,
    targets: Sequence[int],
) -> SubsetSolution:
    """The optimal values and policy of the task whose black cells lie among `targets`.

    `black_cost[p, b]` / `white_cost[p, b]` (or one number): the cost of landing on b from p
    when b is black / white; `landing[a, b]`: the chance that sending the pointer to a lands
    it on b. Exact; O(2**k) layers' work over n positions and n actions.
    """
    return _subset_dp(black_cost, white_cost, landing, targets, None)


def evaluate_subsets(
    black_cost: np.ndarray,
    white_cost: np.ndarray | float,
    landing: np.ndarray,
    targets: Sequence[int],
    policy: np.ndarray,
) -> np.ndarray:
    """Exact expected return of `policy` ((n, 2**k) target cells) from every state; -inf
    where it may never finish."""
    n, k = np.asarray(black_cost).shape[0], len(targets)
    policy = np.asarray(policy)
    if policy.shape != (n, 1 << k) or policy[:, 1:].min(initial=0) < 0 or policy.max() >= n:
        raise ValueError(f"policy must be an ({n}, {1 << k}) array of cells")
    return _subset_dp(black_cost, white_cost, landing, targets, policy).values
