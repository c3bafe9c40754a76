"""SARSA(lambda) with a pruned eligibility trace (the paper's eqs. 5-8).

The trace is a dict of the live (s, a) pairs only: after each update every e is multiplied
by gamma * lambda and pairs with e < eps_trace are dropped, so it never holds more than
log(eps_trace) / log(lambda) + 1 entries per step of the episode (7 for lambda 0.5, 0.01).
`trace="accumulating"` adds 1 per visit (eq. 5); `"replacing"` sets it to 1.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from learning.agents.base import (
    UNIT,
    AgentStateError,
    Interval,
    ints_array,
    require_array,
    require_ints,
)
from learning.agents.sarsa import SarsaAgent
from learning.agents.tabular import TABULAR_DEFAULTS, TABULAR_RANGES
from learning.board import State


class SarsaLambdaAgent(SarsaAgent):
    name = "sarsa_lambda"
    defaults: ClassVar[dict[str, Any]] = {
        **TABULAR_DEFAULTS,
        "lam": 0.5,
        "trace": "accumulating",
        "eps_trace": 0.01,
    }
    ranges: ClassVar[dict[str, Interval]] = {
        **TABULAR_RANGES,
        "lam": UNIT,
        "eps_trace": Interval(0.0, 1.0, low_open=True),
    }

    def __init__(self, *args: Any, **params: Any) -> None:
        super().__init__(*args, **params)
        self.lam = float(self.params["lam"])
        self.eps_trace = float(self.params["eps_trace"])
        if self.params["trace"] not in ("accumulating", "replacing"):
            raise ValueError("trace must be 'accumulating' or 'replacing'")
        self.replacing = self.params["trace"] == "replacing"
        self.trace: dict[tuple[int, int], float] = {}

    def begin_episode(self, state: State) -> None:
        super().begin_episode(state)
        self.trace.clear()

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        self.real_steps += 1
        s, s_next = self.index(state), self.index(next_state)
        _, q_next = self.next_action(s_next, done)
        delta = reward + self.gamma * q_next - self.q.row(s)[action]  # eq. 6
        key = (s, action)
        self.trace[key] = 1.0 if self.replacing else self.trace.get(key, 0.0) + 1.0  # eq. 5
        decay = self.gamma * self.lam
        step = self.alpha * delta
        live: dict[tuple[int, int], float] = {}
        for (ts, ta), e in self.trace.items():  # eq. 7 over the live pairs only
            self.q.update(ts, ta, step * e)
            e *= decay
            if e >= self.eps_trace:  # eq. 8
                live[(ts, ta)] = e
        self.trace = {} if done else live

    def state_arrays(self) -> dict[str, np.ndarray]:
        pairs = ints_array(list(self.trace), (-1, 2))
        values = np.array(list(self.trace.values()), dtype=float)
        return {**super().state_arrays(), "trace_pairs": pairs, "trace_values": values}

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        super().load_arrays(arrays)
        pairs = require_ints(arrays, "trace_pairs", (None, 2))
        values = require_array(arrays, "trace_values", "f", (len(pairs),))
        if len(pairs) and not (
            0 <= pairs[:, 0].min() <= pairs[:, 0].max() < self.board.n_states
            and 0 <= pairs[:, 1].min() <= pairs[:, 1].max() < self.q.n_actions
        ):
            raise AgentStateError("the stored eligibility trace holds pairs off the board")
        self.trace = {
            (int(s), int(a)): float(e) for (s, a), e in zip(pairs.tolist(), values, strict=True)
        }
