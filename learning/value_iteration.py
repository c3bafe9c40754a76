"""Exact value iteration over the full MDP: every (pointer, black mask) state.

It knows nothing of Held-Karp: it backs up eq. (9) rewards (white targets included, at
-v_b) with gamma = 1 until nothing changes, so agreeing with `learning.exact` at the
default v_b checks that no optimal path visits a white cell.

Values start at -inf (pessimistic): after t sweeps a state holds the best return of the
episodes that end within t steps, which reaches the optimum after at most 2 * n_cells
sweeps (no optimal path takes two white steps in a row). Optimistic zeros would not
converge when v_b = 0, where white steps are free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from learning.board import Board, State
from learning.reward import default_v_b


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
    board: Board, v_b: float | None = None, max_sweeps: int | None = None
) -> ValueIterationResult:
    """Solve the MDP exactly for boards of up to 16 cells (Board.require_dense refuses more)."""
    board.require_dense("value iteration")
    v_b = default_v_b(board) if v_b is None else float(v_b)
    if not np.isfinite(v_b) or v_b < 0:
        raise ValueError(f"v_b must be finite and >= 0, got {v_b}")
    n = board.n_cells
    limit = 2 * n + 2 if max_sweeps is None else max_sweeps
    neg_d2 = -board.sq_dist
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
