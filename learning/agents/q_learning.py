"""Tabular Q-learning (Sutton & Barto, ch. 6.5): the off-policy anchor."""

from __future__ import annotations

from learning.agents.tabular import TABULAR_DEFAULTS, TabularAgent
from learning.board import State


class QLearningAgent(TabularAgent):
    name = "q_learning"
    defaults = TABULAR_DEFAULTS

    def target(self, reward: float, next_state: State, done: bool) -> float:
        return reward if done else reward + self.gamma * self.q.value(self.index(next_state))

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        self.real_steps += 1
        s = self.index(state)
        delta = self.target(reward, next_state, done) - self.q.row(s)[action]
        self.q.update(s, action, self.alpha * delta)
