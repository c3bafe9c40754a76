"""Ours, beyond the paper: a factored model of the task, learned from real transitions, and
exact planning on it.

The model has three small parts, each learned only from what real transitions show:
- landing: for each target cell, the cells the pointer was seen to land on (unknown: the
  target itself);
- recolouring: what a touch did to the touched cell's colour (unknown: black turns white);
- cost: the mean observed -reward keyed by the displacement (|dx|, |dy|) of the step and the
  colour of the cell landed on (unknown: `optimistic_cost`, 0, so untried kinds of step look
  free and get tried: optimism in the face of uncertainty, no epsilon needed).
The key generalises across states: one step of a kind teaches the cost of every step of
that kind anywhere on the board, which is why tens of real actions suffice where a table
over 2**n_cells colourings needs hundreds.

Planning is exact on the learned model over the subsets of the current board: the step
cost to each black cell is the shortest-path closure (Floyd-Warshall) over hops through
cells that are white now, since an optimistic white cost can make a white cell a cheap
transit node; Held-Karp (`learning.exact.held_karp`) then orders the black cells. A plan is
cached only for the state it was made from, with the cost keys it uses: its later states
have more white cells (more transit candidates), so a plan made there can differ, and
caching it under them would make the greedy action depend on which state was planned
first. Planned per state, the greedy action is a function of the model and the state
alone: scoring greedy paths never changes what the learner does next, and the model's
arrays restore it exactly. Learned costs only rise from the optimistic start, and a rise
cannot make a plan that does not use the risen key worse than the others, so only plans
using it are dropped; anything else that changes the model drops them all. `version`
grows whenever cached plans are dropped.

Exploration: optimism alone tries an untried kind of step only where the current
episode's plan can use it, so a kind that pays only from other start states stays unknown
(random starts: protocol b). When the plan from the current state tries nothing new, the
learner spends the real action on a step of an untried kind available there instead. Each
such step teaches one key, so this costs at most one real action per key over the whole
run; the greedy policy (what is scored) is never affected.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from learning.agents.base import Agent, AgentStateError, require_array
from learning.board import Board, BoardSpecError, State
from learning.exact import held_karp

UNREACHABLE = 1e9  # held_karp wants finite costs; no plan can afford this one


class FactoredAgent(Agent):
    name = "factored"
    defaults: ClassVar[dict[str, Any]] = {"optimistic_cost": 0.0}
    max_black_cells: ClassVar[int] = 16  # Held-Karp's 2**k table beyond this takes seconds

    def __init__(self, board: Board, seed: int, **params: Any) -> None:
        super().__init__(board, seed, **params)
        self.optimistic_cost = float(self.params["optimistic_cost"])
        rows, cols, n = board.rows, board.cols, board.n_cells
        self.n_keys = 2 * rows * cols
        r, c = np.divmod(np.arange(n), cols)
        disp = np.abs(r[:, None] - r[None, :]) * cols + np.abs(c[:, None] - c[None, :])
        self.key_white = disp  # cost key of the step i -> j landing on a white cell
        self.key_black = disp + rows * cols  # ... on a black cell
        self.cost_sum = np.zeros(self.n_keys)
        self.cost_count = np.zeros(self.n_keys, dtype=np.int64)
        self.landed = np.zeros((n, n), dtype=np.int64)  # [target, cell landed on]
        self.recolour = np.zeros((2, 2), dtype=np.int64)  # [colour before, after]; 1 = black
        # Per pointer cell: the cost key of a step to each cell, landing white / black.
        self._keys_from = list(zip(disp.tolist(), self.key_black.tolist(), strict=True))
        self._refresh()

    # --- the learned model -------------------------------------------------------------

    def cost_estimate(self) -> np.ndarray:
        seen = self.cost_count > 0
        est = np.full(self.n_keys, self.optimistic_cost)
        est[seen] = self.cost_sum[seen] / self.cost_count[seen]
        return est

    def landing(self, action: int) -> int:
        row = self.landed[action]
        return int(row.argmax()) if row.any() else action

    def clears_black(self) -> bool:
        before_black = self.recolour[1]
        return bool(before_black[0] >= before_black[1])  # unknown (0, 0): it clears

    def predict(self, state: State, action: int) -> tuple[State, float]:
        """The model's next state and reward for sending the pointer to `action`."""
        cell = self.landing(action)
        black = state.black >> cell & 1
        key = (self.key_black if black else self.key_white)[state.position, cell]
        after = state.black & ~(1 << cell) if black and self.clears_black() else state.black
        return State(cell, after), -float(self.cost_estimate()[key])

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        self.real_steps += 1
        cell = next_state.position
        before = state.black >> cell & 1
        after = next_state.black >> cell & 1
        key = int((self.key_black if before else self.key_white)[state.position, cell])
        old_landing, old_clears = self.landing(action), self.clears_black()
        old_cost = self._est[key]
        self.landed[action, cell] += 1
        self.recolour[before, after] += 1
        self.cost_sum[key] += -reward
        self.cost_count[key] += 1
        self._unknown &= ~(1 << key)
        self._est = self.cost_estimate()
        changed = self.landing(action) != old_landing or self.clears_black() != old_clears
        if changed or self._est[key] < old_cost:  # anything but a rise: replan everything
            self._refresh()
        elif self._est[key] > old_cost:
            self._drop_plans_using(key)

    # --- planning ------------------------------------------------------------------------

    def _refresh(self) -> None:
        """Drop every cached plan and rebuild the planning matrices from the model."""
        self._est = self.cost_estimate()
        self._unknown = sum(1 << k for k in np.flatnonzero(self.cost_count == 0).tolist())
        n = self.board.n_cells
        reach = np.full(n, -1)
        for a in range(n):  # the action that lands on each cell (lowest index first)
            landing = self.landing(a)
            if reach[landing] < 0:
                reach[landing] = a
        self._action_for = reach
        self._plans: dict[State, tuple[int, int]] = {}  # state -> (action, key bitmask)
        self._version += 1

    def _drop_plans_using(self, key: int) -> None:
        bit = 1 << key
        kept = {s: v for s, v in self._plans.items() if not v[1] & bit}
        if len(kept) != len(self._plans):
            self._version += 1
        self._plans = kept

    def _step_costs(self) -> tuple[np.ndarray, np.ndarray]:
        est = self._est
        unreachable = self._action_for < 0
        white, black = est[self.key_white], est[self.key_black]
        white[:, unreachable] = np.inf
        black[:, unreachable] = np.inf
        return white, black

    def plan(self, state: State) -> list[int]:
        """Cells to send the pointer to, optimal on the learned model; caches the first."""
        blacks = self.board.black_cells(state.black)
        if len(blacks) > self.max_black_cells:
            raise BoardSpecError(
                f"factored plans over subsets of the black cells: at most "
                f"{self.max_black_cells}, this state has {len(blacks)}"
            )
        if not blacks:
            raise ValueError("no black cell left: the episode is over")
        if not self.clears_black():
            raise RuntimeError("the learned model says touched black cells stay black")
        n = self.board.n_cells
        white_cost, black_cost = self._step_costs()
        whites = [i for i in range(n) if not state.black >> i & 1]
        # Floyd-Warshall over hops onto cells that are white now.
        hop = np.full((n, n), np.inf)
        hop[:, whites] = white_cost[:, whites]
        np.fill_diagonal(hop, 0.0)
        nxt = np.tile(np.arange(n), (n, 1))
        for k in whites:
            via = hop[:, k : k + 1] + hop[k : k + 1, :]
            better = via < hop
            hop = np.where(better, via, hop)
            nxt = np.where(better, nxt[:, k : k + 1], nxt)
        # To each black cell directly, or through its best white entry cell.
        w = np.array(whites)
        b = np.array(blacks)
        through = hop[:, w][:, :, None] + black_cost[np.ix_(w, b)][None, :, :]  # (n, |w|, |b|)
        entry = through.argmin(axis=1)
        best_through = np.take_along_axis(through, entry[:, None, :], axis=1)[:, 0, :]
        direct = black_cost[:, b]
        use_through = best_through < direct
        leg = np.minimum(direct, best_through)
        cost = np.zeros((n, n))
        cost[:, b] = np.minimum(leg, UNREACHABLE)
        order, _ = held_karp(cost, state.position, blacks)
        column = {cell: j for j, cell in enumerate(blacks)}
        cells: list[int] = []
        at = state.position
        for target in order:
            j = column[target]
            if use_through[at, j]:
                gate = int(w[entry[at, j]])
                while at != gate:  # the white hops, read off Floyd-Warshall's next matrix
                    at = int(nxt[at, gate])
                    cells.append(at)
            cells.append(target)
            at = target
        self._cache(state, cells)
        return cells

    def _cache(self, state: State, cells: list[int]) -> None:
        """Store the plan's first action under `state` with every cost key the plan uses."""
        used = 0
        s = state
        for cell in cells:
            black = s.black >> cell & 1
            used |= 1 << int((self.key_black if black else self.key_white)[s.position, cell])
            s = State(cell, s.black & ~(1 << cell) if black else s.black)
        self._plans[state] = (int(self._action_for[cells[0]]), used)

    def greedy_action(self, state: State) -> int:
        hit = self._plans.get(state)
        if hit is None:
            self.plan(state)
            hit = self._plans[state]
        return hit[0]

    def act(self, state: State, greedy: bool = False) -> int:
        """The plan's action, unless it tries nothing new and an untried step is at hand."""
        action = self.greedy_action(state)
        if greedy or self._plans[state][1] & self._unknown:
            return action
        keys = self._keys_from[state.position]
        for cell, landing_action in enumerate(self._action_for.tolist()):
            if landing_action < 0 or cell == state.position:  # a stay teaches no plan
                continue
            if self._unknown >> keys[state.black >> cell & 1][cell] & 1:
                return landing_action
        return action

    # --- storage -------------------------------------------------------------------------

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {
            "cost_sum": self.cost_sum.copy(),
            "cost_count": self.cost_count.copy(),
            "landed": self.landed.copy(),
            "recolour": self.recolour.copy(),
            "real_steps": np.array(self.real_steps, dtype=np.int64),
        }

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        n = self.board.n_cells
        cost_sum = require_array(arrays, "cost_sum", "f", (self.n_keys,))
        cost_count = require_array(arrays, "cost_count", "i", (self.n_keys,))
        landed = require_array(arrays, "landed", "i", (n, n))
        recolour = require_array(arrays, "recolour", "i", (2, 2))
        if cost_count.min(initial=0) < 0 or landed.min() < 0 or recolour.min() < 0:
            raise AgentStateError("factored model counts must be >= 0")
        self.cost_sum = cost_sum.astype(float).copy()
        self.cost_count = cost_count.astype(np.int64).copy()
        self.landed = landed.astype(np.int64).copy()
        self.recolour = recolour.astype(np.int64).copy()
        self.real_steps = int(require_array(arrays, "real_steps", "i", ()))
        self._refresh()
