"""Ours, beyond the paper: a learner that finds the task's structure in its real transitions
instead of being handed it (`factored` is handed the cost key and that moves land where sent).

Told: the board's geometry, that a state is (pointer cell, black cells), and that the cell
the pointer lands on turns white if it was black. Not told: the reward formula, any cost
table, whether or how often a move misses its target.

Hypotheses, coarse to fine. A cost hypothesis partitions the moves (from cell, landed cell)
into classes of equal cost, separately for each colour of the landed cell:
    constant, squared step dr^2 + dc^2, |dr| and |dc|, the landed cell, dr and dc, the move
    itself (one class per (from, landed) pair),
ordered by how many classes each has on the board (ties keep this order). The last one can
never be contradicted: it is the fallback. A transition hypothesis says where a move sent to
cell a lands:
    T1 on a;  T2 on a, or with one probability p on a uniformly drawn 4-neighbour of a;
    T3 the same with a slip probability per target cell;  T4 a landing distribution per
    target cell (landing counts, one pseudo-count on a itself).

Selection criterion (the learner's one real assumption):
- Costs, the exact-agreement rule: a class is contradicted when the costs seen in it spread
  by more than tol = cost_tol * max(1, largest |cost| seen) plus the largest spread seen
  between repeats of one and the same move (that is 0 when costs are deterministic; default
  cost_tol 1e-6). A hypothesis with a contradicted class is out for good; the learner plans
  on the coarsest one left for each colour, so it moves to a finer one on the very real
  action that contradicts the coarse one. Every observation is kept per move, so any
  hypothesis' class statistics are sums over moves and nothing is lost on the way down.
- Transitions: T1 while every move has landed where it was sent; after that the one of
  T2-T4 with the best BIC, ln L - k/2 ln N (maximum-likelihood fit, k free parameters: 1,
  one per target tried, n - 1 per target tried; N real actions; ties go to the coarser).
  A landing outside the target's 4-neighbourhood leaves only T4.

Prediction and optimism (R-max, KWIK): a move whose class has been seen costs the class mean;
a move of an unseen class costs `optimistic_cost` (0: free), so the plan goes wherever an
unknown could pay and each unknown class is either tried or shown not to matter.

Planning is exact on the selected model: dynamic programming over (pointer cell, subset of
the black cells), `learning.value_iteration.solve_subsets`. When moves land where sent it is
Held-Karp with white cells as transit nodes; when they slip, value iteration over the
stochastic model (policy iteration per mask layer). One solve gives the policy for every
state below a mask, so it is kept until the model changes (`version` then grows); boards of
up to `FULL_BOARD_CELLS` cells are solved over the full board at once.

Exploration: a real action goes to the plan's target when that move's class is unknown;
otherwise to the unknown-class move from here that the optimistic model values most, if
there is one. Each such step teaches a class, so this costs at most one real action per
class. With nothing unknown at hand it tests the generalisation: if some move from here
was never tried itself (only predicted from its class) and would beat the plan were it as
cheap as the cheapest cost seen for its colour, it tries the best such move. An exception
to a coarse hypothesis that the plan avoids (a move predicted dearer than it is) is found
that way instead of locking the learner out of the optimum, while moves that could not
change the plan are never spent on. The greedy policy (what is scored) is always the plan.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from learning.agents.base import Agent, AgentStateError, require_array
from learning.board import Board, BoardSpecError, State
from learning.task import four_neighbours, neighbour_matrix, slip_landing
from learning.value_iteration import SubsetSolution, solve_subsets

COST_HYPOTHESES = ("constant", "squared_step", "abs_step", "landed_cell", "step", "move")
TRANSITION_HYPOTHESES = ("lands_where_sent", "slips_to_neighbour", "slips_per_target", "per_target")
FULL_BOARD_CELLS = 10  # solve over every colouring at once up to this many cells
MAX_PLANS = 64  # plans kept for larger boards (one per root mask; the oldest goes first)
WHITE, BLACK = 0, 1


def cost_partitions(board: Board) -> list[tuple[str, np.ndarray, int]]:
    """(name, class of every move (from, to) as an n x n int array, number of classes),
    coarsest first."""
    n = board.n_cells
    r, c = np.divmod(np.arange(n), board.cols)
    dr = r[None, :] - r[:, None]
    dc = c[None, :] - c[:, None]
    raw = {
        "constant": np.zeros((n, n), dtype=np.int64),
        "squared_step": dr**2 + dc**2,
        "abs_step": np.abs(dr) * board.cols + np.abs(dc),
        "landed_cell": np.broadcast_to(np.arange(n)[None, :], (n, n)),
        "step": (dr + board.rows) * (2 * board.cols + 1) + dc + board.cols,
        "move": np.arange(n * n).reshape(n, n),
    }
    out = []
    for name in COST_HYPOTHESES:
        values, inverse = np.unique(raw[name], return_inverse=True)
        out.append((name, inverse.reshape(n, n).astype(np.int64), len(values)))
    return sorted(out, key=lambda item: item[2])  # stable: ties keep COST_HYPOTHESES' order


def _xlogp(count: np.ndarray, prob: np.ndarray) -> float:
    """sum(count * ln prob) with 0 * ln 0 = 0."""
    used = count > 0
    return float((count[used] * np.log(prob[used])).sum())


class StructureAgent(Agent):
    name = "structure"
    defaults: ClassVar[dict[str, Any]] = {"optimistic_cost": 0.0, "cost_tol": 1e-6}
    max_black_cells: ClassVar[int] = 14  # one plan solves n * 2**k states

    def __init__(self, board: Board, seed: int, **params: Any) -> None:
        super().__init__(board, seed, **params)
        self.optimistic_cost = float(self.params["optimistic_cost"])
        self.cost_tol = float(self.params["cost_tol"])
        n = board.n_cells
        self.partitions = cost_partitions(board)
        self._near = neighbour_matrix(four_neighbours(board))
        # What real transitions showed, per [colour landed on, from cell, landed cell].
        self.count = np.zeros((2, n, n), dtype=np.int64)
        self.total = np.zeros((2, n, n))
        self.low = np.zeros((2, n, n))
        self.high = np.zeros((2, n, n))
        self.landed = np.zeros((n, n), dtype=np.int64)  # [sent to, landed on]
        self._solutions: dict[int, SubsetSolution] = {}  # root mask -> its solved policy
        self._fit()

    # --- the model: which hypotheses the data leaves, and what they predict ---------------

    def _fit(self) -> None:
        """Select the coarsest consistent hypotheses and rebuild the planning model."""
        seen = self.count > 0
        repeats = self.count > 1
        noise = float((self.high - self.low)[repeats].max(initial=0.0))
        scale = max(1.0, float(np.abs(self.high[seen]).max(initial=0.0)))
        scale = max(scale, float(np.abs(self.low[seen]).max(initial=0.0)))
        tol = self.cost_tol * scale + noise
        self.cost_level: list[str] = []
        self.estimate = np.zeros((2, *self.count.shape[1:]))
        self.known = np.zeros(self.count.shape, dtype=bool)
        for colour in (WHITE, BLACK):
            s = seen[colour]
            for name, key, n_classes in self.partitions:
                low = np.full(n_classes, np.inf)
                high = np.full(n_classes, -np.inf)
                np.minimum.at(low, key[s], self.low[colour][s])
                np.maximum.at(high, key[s], self.high[colour][s])
                if np.any(high - low > tol):
                    continue  # contradicted
                count = np.bincount(key.ravel(), self.count[colour].ravel(), n_classes)
                total = np.bincount(key.ravel(), self.total[colour].ravel(), n_classes)
                # a class that saw one cost predicts exactly it (a mean would drift by
                # round-off with every repeat, and each drift would look like a new model)
                mean = np.where(high == low, low, total / np.maximum(count, 1))
                known = count[key] > 0
                self.known[colour] = known
                self.estimate[colour] = np.where(known, mean[key], self.optimistic_cost)
                self.cost_level.append(name)
                break
        self.transition_level, self.slip_estimate, self.landing_model = self._fit_landing()

    def _fit_landing(self) -> tuple[str, float, np.ndarray]:
        """The transition hypothesis with the best BIC among those the landings allow."""
        n = self.board.n_cells
        eye = np.eye(n, dtype=bool)
        landed = self.landed
        tries = landed.sum(axis=1)
        total = int(tries.sum())
        off = total - int(np.trace(landed))
        if off == 0:
            return TRANSITION_HYPOTHESES[0], 0.0, np.eye(n)
        pooled = off / total
        tried = tries > 0
        own = np.where(tried, (tries - np.diag(landed)) / np.maximum(tries, 1), pooled)
        # (name, model to plan on, its maximum-likelihood fit, free parameters)
        fits: list[tuple[str, np.ndarray, np.ndarray, int]] = []
        if not np.any(landed[~(eye | self._near)]):
            one = slip_landing(self._near, pooled)
            each = slip_landing(self._near, own)
            fits.append((TRANSITION_HYPOTHESES[1], one, one, 1))
            fits.append((TRANSITION_HYPOTHESES[2], each, each, int(tried.sum())))
        counts = (landed + eye) / (tries + 1)[:, None]  # one pseudo-count on the target
        empirical = np.where(tried[:, None], landed / np.maximum(tries, 1)[:, None], counts)
        fits.append((TRANSITION_HYPOTHESES[3], counts, empirical, int(tried.sum()) * (n - 1)))
        penalty = 0.5 * math.log(total)
        scores = [_xlogp(landed, fit) - k * penalty for _, _, fit, k in fits]
        name, model, _, _ = fits[int(np.argmax(scores))]  # ties: the coarser one
        return name, pooled, model

    def hypotheses(self) -> dict[str, Any]:
        """The hypotheses in use: cost level per colour, transitions, estimated slip."""
        return {
            "cost_white": self.cost_level[WHITE],
            "cost_black": self.cost_level[BLACK],
            "transitions": self.transition_level,
            "slip": self.slip_estimate,
        }

    def predict(self, state: State, action: int) -> list[tuple[int, float, float]]:
        """(cell landed on, probability, cost) of sending the pointer to `action`."""
        row = self.landing_model[action]
        return [
            (int(b), float(row[b]), float(self.estimate[state.black >> b & 1, state.position, b]))
            for b in np.flatnonzero(row)
        ]

    # --- learning ------------------------------------------------------------------------

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        cell = next_state.position
        if next_state.black != state.black & ~(1 << cell):
            raise ValueError(
                f"transition {state} -> {next_state}: only the cell landed on may change "
                "colour, and only from black to white (the one rule this learner assumes)"
            )
        self.real_steps += 1
        colour = state.black >> cell & 1
        where = (colour, state.position, cell)
        cost = -float(reward)
        if self.count[where] == 0:
            self.low[where] = self.high[where] = cost
        else:
            self.low[where] = min(self.low[where], cost)
            self.high[where] = max(self.high[where], cost)
        self.count[where] += 1
        self.total[where] += cost
        self.landed[action, cell] += 1
        before = (self.estimate, self.landing_model)
        self._fit()
        if not (
            np.array_equal(before[0], self.estimate)
            and np.array_equal(before[1], self.landing_model)
        ):
            self._drop_plans()
            # Plan now, in the agent's own time: the next act needs this plan, and so would a
            # scorer asking for the greedy policy first (planning there went uncounted).
            if next_state.black or self.board.n_cells <= FULL_BOARD_CELLS:
                self.solution(next_state.black or state.black)

    # --- planning ------------------------------------------------------------------------

    def _drop_plans(self) -> None:
        self._solutions = {}
        self._version += 1

    def solution(self, black: int) -> SubsetSolution:
        """The optimal policy of the model over every state whose black cells lie in a
        solved mask that holds `black`."""
        for root, solved in self._solutions.items():
            if black & ~root == 0:
                return solved
        n = self.board.n_cells
        root = (1 << n) - 1 if n <= FULL_BOARD_CELLS else black
        targets = self.board.black_cells(root)
        if len(targets) > self.max_black_cells:
            raise BoardSpecError(
                f"structure plans over subsets of the black cells: at most "
                f"{self.max_black_cells}, this state has {len(targets)}"
            )
        solved = solve_subsets(
            self.estimate[BLACK], self.estimate[WHITE], self.landing_model, targets
        )
        if len(self._solutions) >= MAX_PLANS:  # random starts on a large board: bounded
            del self._solutions[next(iter(self._solutions))]
        self._solutions[root] = solved
        return solved

    def greedy_action(self, state: State) -> int:
        if state.black == 0:
            raise ValueError("no black cell left: the episode is over")
        return self.solution(state.black).action(state)

    def q_values(self, state: State, cost: np.ndarray | None = None) -> np.ndarray:
        """Expected return of sending the pointer to each cell, then acting greedily, on the
        (optimistic) model; `cost` (white, black), if given, replaces the model's cost of
        the first move from here."""
        solved = self.solution(state.black)
        m = solved.submask(state.black)
        assert m is not None
        p = state.position
        first = self.estimate[:, p, :] if cost is None else cost
        gain = np.empty(self.board.n_cells)
        for b in range(self.board.n_cells):
            if state.black >> b & 1:
                after = m ^ (1 << solved.targets.index(b))
                gain[b] = -first[BLACK, b] + solved.values[b, after]
            else:
                gain[b] = -first[WHITE, b] + solved.values[b, m]
        return self.landing_model @ gain

    def act(self, state: State, greedy: bool = False) -> int:
        """The plan's target, unless it teaches nothing and a move that does is at hand:
        first a move of an unknown class, then a move only predicted from its class that
        could beat the plan at the cheapest cost seen for its colour."""
        action = self.greedy_action(state)
        if greedy:
            return action
        p = state.position
        cells = np.arange(self.board.n_cells)
        colours = (state.black >> cells) & 1
        unknown = ~self.known[colours, p, cells]
        if unknown.any():
            if unknown[action]:
                return action
            return int(np.where(unknown, self.q_values(state), -np.inf).argmax())
        untried = self.count[colours, p, cells] == 0
        if not untried.any() or untried[action]:
            return action
        seen = self.count > 0
        cheapest = [self.low[c][seen[c]].min(initial=self.optimistic_cost) for c in (0, 1)]
        cheap = np.tile(np.array(cheapest)[:, None], (1, len(cells)))
        plan = self.q_values(state)[action]
        hope = np.where(untried, self.q_values(state, cheap), -np.inf)
        best = int(hope.argmax())
        return best if hope[best] > plan + 1e-9 * (1.0 + abs(plan)) else action

    # --- storage -------------------------------------------------------------------------

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {
            "cost_count": self.count.copy(),
            "cost_total": self.total.copy(),
            "cost_low": self.low.copy(),
            "cost_high": self.high.copy(),
            "landed": self.landed.copy(),
            "real_steps": np.array(self.real_steps, dtype=np.int64),
        }

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        n = self.board.n_cells
        count = require_array(arrays, "cost_count", "i", (2, n, n))
        total = require_array(arrays, "cost_total", "f", (2, n, n))
        low = require_array(arrays, "cost_low", "f", (2, n, n))
        high = require_array(arrays, "cost_high", "f", (2, n, n))
        landed = require_array(arrays, "landed", "i", (n, n))
        if count.min() < 0 or landed.min() < 0 or count.sum() != landed.sum():
            raise AgentStateError("structure: counts must be >= 0 and agree with each other")
        if np.any((low > high) & (count > 0)):
            raise AgentStateError("structure: a move's lowest cost exceeds its highest")
        self.count = count.astype(np.int64).copy()
        self.total = total.astype(float).copy()
        self.low = low.astype(float).copy()
        self.high = high.astype(float).copy()
        self.landed = landed.astype(np.int64).copy()
        self.real_steps = int(require_array(arrays, "real_steps", "i", ()))
        self._fit()
        self._drop_plans()
