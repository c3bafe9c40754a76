"""The paper's predictive learner: SARSA(lambda) plus a transition model and a virtual agent.

Real actions update Q by SARSA(lambda) as in `sarsa_lambda`. Each real transition
(s, a, r, s*) is also written into the state-to-state model Q_s (eqs. 10-11), kept sparse: a
dict s -> {a: (s*, r, done)}, at most one entry per action of a state. Between two real
actions the virtual agent expands the tree of predicted states reachable from the current
state through Q_s (the paper's parallel simulated trials, Fig. 6), breadth first up to
`tree_depth` levels and `tree_nodes` states, then backs values up from the leaves to the
root: Q(x, a) <- Q(x, a) + virtual_alpha * (r + gamma * max Q(x*, .) - Q(x, a)). Untried
actions keep their optimistic values, so the backed-up tree steers exploration to them.
Virtual steps are never real actions. The tree is also expanded from each episode's start.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from learning.agents.base import STEP, Interval, ints_array, require_array, require_transitions
from learning.agents.sarsa_lambda import SarsaLambdaAgent
from learning.board import State


class PredictiveAgent(SarsaLambdaAgent):
    name = "predictive"
    defaults: ClassVar[dict[str, Any]] = {
        **SarsaLambdaAgent.defaults,
        "tree_depth": 8,
        "tree_nodes": 256,
        "virtual_alpha": 1.0,
    }
    ranges: ClassVar[dict[str, Interval]] = {**SarsaLambdaAgent.ranges, "virtual_alpha": STEP}

    def __init__(self, *args: Any, **params: Any) -> None:
        super().__init__(*args, **params)
        self.tree_depth = int(self.params["tree_depth"])
        self.tree_nodes = int(self.params["tree_nodes"])
        self.virtual_alpha = float(self.params["virtual_alpha"])
        self.model: dict[int, dict[int, tuple[int, float, bool]]] = {}  # Q_s
        self.virtual_steps = 0

    def begin_episode(self, state: State) -> None:
        super().begin_episode(state)
        self.simulate(self.index(state))

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        self.model.setdefault(self.index(state), {})[action] = (
            self.index(next_state),
            reward,
            done,
        )
        recent = [s for s, _ in reversed(self.trace)]  # the episode's live states, newest first
        super().observe(state, action, reward, next_state, done)
        # The on-policy update pulled the traced pairs towards exploratory a*; back them up
        # on the model again so the greedy policy reflects what is known.
        for x in dict.fromkeys([self.index(state), *recent]):
            self.backup(x)

    def next_action(self, s_next: int, done: bool) -> tuple[int, float]:
        """Think ahead from s* before drawing the next real action there."""
        if not done:
            self.simulate(s_next)
        return super().next_action(s_next, done)

    def backup(self, x: int) -> None:
        """Q(x, a) towards r + gamma * max Q(x*, .) for every action of x that Q_s knows."""
        q = self.q
        for a, (y, r, d) in self.model.get(x, {}).items():
            target = r if d else r + self.gamma * q.value(y)
            q.update(x, a, self.virtual_alpha * (target - q.row(x)[a]))
            self.virtual_steps += 1

    def simulate(self, root: int) -> None:
        """Expand the predicted-state tree from `root` and back its values up, leaves first."""
        model = self.model
        order, depth = [root], {root: 0}
        i = 0
        while i < len(order) and len(order) < self.tree_nodes:
            x = order[i]
            i += 1
            if depth[x] >= self.tree_depth:
                continue
            for y, _, d in model.get(x, {}).values():
                if not d and y not in depth:
                    depth[y] = depth[x] + 1
                    order.append(y)
        for x in reversed(order):
            self.backup(x)

    def state_arrays(self) -> dict[str, np.ndarray]:
        rows = [(s, a, y, r, d) for s, acts in self.model.items() for a, (y, r, d) in acts.items()]
        return {
            **super().state_arrays(),
            "model_sa": ints_array([(s, a) for s, a, *_ in rows], (-1, 2)),
            "model_next": ints_array([row[2] for row in rows], (-1,)),
            "model_reward": np.array([row[3] for row in rows], dtype=float),
            "model_done": np.array([row[4] for row in rows], dtype=bool),
            "virtual_steps": np.array(self.virtual_steps, dtype=np.int64),
        }

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        super().load_arrays(arrays)
        self.model = {}
        for s, a, r, y, d in require_transitions(
            arrays, "model_sa", self.board.n_states, self.q.n_actions
        ):
            self.model.setdefault(s, {})[a] = (y, r, d)
        self.virtual_steps = int(require_array(arrays, "virtual_steps", "i", ()))
