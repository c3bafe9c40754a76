"""What the tabular learners share: a Q table, epsilon-greedy choice, the rng and storage.

Defaults (tuned on config A, 30 seeds; the paper gives none): alpha 0.5, gamma 1 (the
paper's shortest-path setting), Q initialised uniform in [0, 0.01] (optimistic: every
return is negative, so each untried action looks best until tried, which drives systematic
exploration), epsilon 0.05 decaying as 0.05 / (1 + t / 200) with t the real steps: a
constant 0.1 keeps on-policy SARSA paying for exploratory white moves and never settles
(TASK.md's prototype notes); with epsilon 0 the optimistic start alone explores, but plain
SARSA(lambda) then settles on config A in only ~60 % of seeds by 1000 real actions.
SARSA(lambda) and the predictive learner share every setting, so their comparison isolates
the transition model and virtual agent.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from learning.agents.base import (
    STEP,
    UNIT,
    Agent,
    EpsilonGreedy,
    Interval,
    QTable,
    require_array,
    rng_from_array,
    rng_to_array,
)
from learning.board import Board, State

TABULAR_DEFAULTS: dict[str, Any] = {
    "alpha": 0.5,
    "gamma": 1.0,
    "epsilon": 0.05,
    "eps_decay": 200.0,
    "eps_min": 0.0,
    "init_scale": 0.01,
    "table": "auto",
}
# A step size or discount of 0 learns nothing, one above 1 diverges; epsilon is a probability.
TABULAR_RANGES: dict[str, Interval] = {
    "alpha": STEP,
    "gamma": STEP,
    "epsilon": UNIT,
    "eps_min": UNIT,
}


class TabularAgent(Agent):
    """Q(s, a) over the state index `p * 2**n + mask`, epsilon-greedy behaviour."""

    ranges: ClassVar[dict[str, Interval]] = TABULAR_RANGES

    def __init__(self, board: Board, seed: int, **params: Any) -> None:
        super().__init__(board, seed, **params)
        p = self.params
        self.alpha = float(p["alpha"])
        self.gamma = float(p["gamma"])
        self.explore = EpsilonGreedy(
            float(p["epsilon"]), float(p["eps_decay"]), float(p["eps_min"])
        )
        self.q = QTable(board, self.seed, float(p["init_scale"]), str(p["table"]))
        self.rng = random.Random(self.seed)
        self._shift = board.n_cells

    def index(self, state: State) -> int:
        return (state.position << self._shift) | state.black

    @property
    def version(self) -> int:
        return self.q.version

    def greedy_action(self, state: State) -> int:
        return self.q.best(self.index(state))

    def choose(self, s: int) -> int:
        """Epsilon-greedy on Q(s, .) with the decayed epsilon."""
        rng = self.rng
        if rng.random() < self.explore(self.real_steps):
            return rng.randrange(self.q.n_actions)
        return self.q.best(s)

    def act(self, state: State, greedy: bool = False) -> int:
        s = self.index(state)
        return self.q.best(s) if greedy else self.choose(s)

    def q_matrix(self) -> np.ndarray | None:
        return self.q.matrix()

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {
            **self.q.arrays(),
            "rng": rng_to_array(self.rng),
            "real_steps": np.array(self.real_steps, dtype=np.int64),
        }

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        self.q.load(arrays, self.board.n_states)
        self.rng = rng_from_array(require_array(arrays, "rng", "u", (626,)))
        self.real_steps = int(require_array(arrays, "real_steps", "i", ()))
