"""Dyna-Q (Sutton & Barto, ch. 8.2): Q-learning plus `planning_steps` replayed model steps.

The model remembers the last (reward, next state, done) of every real (s, a) pair; each real
step is followed by updates on pairs drawn uniformly from those seen. Model steps are not
real actions.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from learning.agents.base import ints_array, require_transitions
from learning.agents.q_learning import QLearningAgent
from learning.agents.tabular import TABULAR_DEFAULTS
from learning.board import State


class DynaQAgent(QLearningAgent):
    name = "dyna_q"
    defaults: ClassVar[dict[str, Any]] = {**TABULAR_DEFAULTS, "planning_steps": 20}

    def __init__(self, *args: Any, **params: Any) -> None:
        super().__init__(*args, **params)
        self.planning_steps = int(self.params["planning_steps"])
        self.model: dict[tuple[int, int], tuple[float, int, bool]] = {}
        self.pairs: list[tuple[int, int]] = []  # the model's keys, for uniform draws

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        super().observe(state, action, reward, next_state, done)
        key = (self.index(state), action)
        if key not in self.model:
            self.pairs.append(key)
        self.model[key] = (reward, self.index(next_state), done)
        q, rng = self.q, self.rng
        for _ in range(self.planning_steps):
            s, a = self.pairs[rng.randrange(len(self.pairs))]
            r, s_next, d = self.model[(s, a)]
            target = r if d else r + self.gamma * q.value(s_next)
            q.update(s, a, self.alpha * (target - q.row(s)[a]))

    def state_arrays(self) -> dict[str, np.ndarray]:
        keys = ints_array(self.pairs, (-1, 2))
        entries = [self.model[k] for k in self.pairs]
        return {
            **super().state_arrays(),
            "model_pairs": keys,
            "model_reward": np.array([e[0] for e in entries], dtype=float),
            "model_next": ints_array([e[1] for e in entries], (-1,)),
            "model_done": np.array([e[2] for e in entries], dtype=bool),
        }

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        super().load_arrays(arrays)
        rows = require_transitions(arrays, "model_pairs", self.board.n_states, self.q.n_actions)
        self.pairs = [(s, a) for s, a, *_ in rows]
        self.model = {(s, a): (r, y, d) for s, a, r, y, d in rows}
