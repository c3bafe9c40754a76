"""Tabular SARSA (the paper's eq. 4) with epsilon-greedy behaviour.

On-policy: the next action a* is drawn when the transition is observed, used in the target
and then taken, so `act` in the next state returns that same a*.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from learning.agents.base import ints_array, require_ints
from learning.agents.tabular import TABULAR_DEFAULTS, TabularAgent
from learning.board import State


class SarsaAgent(TabularAgent):
    name = "sarsa"
    defaults = TABULAR_DEFAULTS

    def __init__(self, *args: Any, **params: Any) -> None:
        super().__init__(*args, **params)
        self._next: tuple[int, int] | None = None  # (state index, a*) chosen by the update

    def begin_episode(self, state: State) -> None:
        self._next = None

    def act(self, state: State, greedy: bool = False) -> int:
        s = self.index(state)
        if greedy:
            return self.q.best(s)
        if self._next is not None and self._next[0] == s:
            return self._next[1]
        return self.choose(s)

    def next_action(self, s_next: int, done: bool) -> tuple[int, float]:
        """a* drawn in s* and Q(s*, a*) (0 in a terminal state, whose value is 0)."""
        if done:
            self._next = None
            return -1, 0.0
        a_next = self.choose(s_next)
        self._next = (s_next, a_next)
        return a_next, float(self.q.row(s_next)[a_next])

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        self.real_steps += 1
        s, s_next = self.index(state), self.index(next_state)
        _, q_next = self.next_action(s_next, done)
        delta = reward + self.gamma * q_next - self.q.row(s)[action]
        self.q.update(s, action, self.alpha * delta)

    def state_arrays(self) -> dict[str, np.ndarray]:
        pending = self._next if self._next is not None else (-1, -1)
        return {**super().state_arrays(), "pending": ints_array(pending)}

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        super().load_arrays(arrays)
        s, a = (int(x) for x in require_ints(arrays, "pending", (2,)).tolist())
        self._next = (s, a) if s >= 0 and 0 <= a < self.q.n_actions else None
