"""The paper's predictive learner: SARSA(lambda) plus a transition model and a virtual agent.

Real actions update Q by SARSA(lambda) as in `sarsa_lambda`. Each real transition
(s, a, r, s*) is also written into the state-to-state model Q_s (eqs. 10-11), kept sparse: a
dict s -> {a: (s*, r, done)}, at most one entry per action of a state. Between two real
actions (and from each episode's start) a virtual agent learns from Q_s; virtual steps are
never real actions. The paper does not say which update the virtual agent makes (eq. 10
and Figs. 5-6 leave it open), so `virtual_update` picks one of two readings:

- "max" (the default, our first reading; every figure before this option used it): the
  virtual agent expands the tree of predicted states reachable from the current state
  through Q_s (the paper's parallel simulated trials, Fig. 6), breadth first up to
  `tree_depth` levels and `tree_nodes` states, then backs values up from the leaves to the
  root with max (Q-learning) backups:
  Q(x, a) <- Q(x, a) + virtual_alpha * (r + gamma * max Q(x*, .) - Q(x, a)).
  The same backups are re-applied to the episode's traced states after every real SARSA
  update, since the on-policy update pulls them towards exploratory actions.
- "sarsa" (the text read literally: the virtual agent *simulates trials* on the learned
  model): `virtual_episodes` epsilon-greedy SARSA(lambda) episodes run in Q_s from the
  current state, each up to `tree_depth` steps, with the real learner's alpha, gamma,
  lambda, trace kind and epsilon schedule, and a trace of their own. A trial acts only
  among the actions Q_s knows in its state (it can simulate nothing else) and ends at a
  terminal state, at a state Q_s knows no action of (bootstrapping on max Q there), or
  after `tree_depth` steps. Its draws come from an rng of its own, so the real behaviour's
  random stream is the same under both readings.
Untried actions keep their optimistic values under both, so what the virtual agent learns
steers the real one towards them.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from learning.agents.base import (
    STEP,
    Interval,
    ints_array,
    require_array,
    require_transitions,
    rng_from_array,
    rng_to_array,
)
from learning.agents.sarsa_lambda import SarsaLambdaAgent
from learning.board import State

VIRTUAL_UPDATES = ("max", "sarsa")


class PredictiveAgent(SarsaLambdaAgent):
    name = "predictive"
    defaults: ClassVar[dict[str, Any]] = {
        **SarsaLambdaAgent.defaults,
        "tree_depth": 8,
        "tree_nodes": 256,
        "virtual_alpha": 1.0,
        "virtual_update": "max",
        "virtual_episodes": 8,
    }
    ranges: ClassVar[dict[str, Interval]] = {**SarsaLambdaAgent.ranges, "virtual_alpha": STEP}

    def __init__(self, *args: Any, **params: Any) -> None:
        super().__init__(*args, **params)
        self.tree_depth = int(self.params["tree_depth"])
        self.tree_nodes = int(self.params["tree_nodes"])
        self.virtual_alpha = float(self.params["virtual_alpha"])
        self.virtual_update = self.params["virtual_update"]
        if self.virtual_update not in VIRTUAL_UPDATES:
            raise ValueError(
                f"predictive: virtual_update must be one of {', '.join(VIRTUAL_UPDATES)}, "
                f"got {self.virtual_update!r}"
            )
        self.virtual_episodes = int(self.params["virtual_episodes"])
        self.virtual_rng = random.Random(f"{self.seed}:virtual")
        self.model: dict[int, dict[int, tuple[int, float, bool]]] = {}  # Q_s
        self._stored_model: dict[str, np.ndarray] | None = None  # Q_s as arrays, until it changes
        self.virtual_steps = 0

    def begin_episode(self, state: State) -> None:
        super().begin_episode(state)
        self.think(self.index(state))

    def think(self, root: int) -> None:
        """Let the virtual agent learn from Q_s, starting at `root`."""
        if self.virtual_update == "max":
            self.simulate(root)
        else:
            self.simulate_trials(root)

    def observe(
        self, state: State, action: int, reward: float, next_state: State, done: bool
    ) -> None:
        known = self.model.setdefault(self.index(state), {})
        entry = (self.index(next_state), reward, done)
        if known.get(action) != entry:
            known[action] = entry
            self._stored_model = None
        if self.virtual_update != "max":
            super().observe(state, action, reward, next_state, done)
            return
        recent = [s for s, _ in reversed(self.trace)]  # the episode's live states, newest first
        super().observe(state, action, reward, next_state, done)
        # The on-policy update pulled the traced pairs towards exploratory a*; back them up
        # on the model again so the greedy policy reflects what is known.
        for x in dict.fromkeys([self.index(state), *recent]):
            self.backup(x)

    def next_action(self, s_next: int, done: bool) -> tuple[int, float]:
        """Think ahead from s* before drawing the next real action there."""
        if not done:
            self.think(s_next)
        return super().next_action(s_next, done)

    # --- "max": tree expansion and max backups -------------------------------------------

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

    # --- "sarsa": simulated epsilon-greedy SARSA(lambda) trials --------------------------

    def _virtual_choice(self, x: int, known: dict[int, tuple[int, float, bool]]) -> int:
        """Epsilon-greedy over the actions Q_s knows in x (lowest index among ties)."""
        actions = sorted(known)
        if self.virtual_rng.random() < self.explore(self.real_steps):
            return actions[self.virtual_rng.randrange(len(actions))]
        row = self.q.row(x)
        return max(actions, key=lambda a: (row[a], -a))

    def simulate_trials(self, root: int) -> None:
        """`virtual_episodes` SARSA(lambda) episodes in Q_s from `root`."""
        model, q = self.model, self.q
        decay = self.gamma * self.lam
        for _ in range(self.virtual_episodes):
            known = model.get(root)
            if not known:
                return
            x, a = root, self._virtual_choice(root, known)
            trace: dict[tuple[int, int], float] = {}
            for _ in range(self.tree_depth):
                y, r, d = known[a]
                ahead = None if d else model.get(y)
                b = self._virtual_choice(y, ahead) if ahead else None
                if d:
                    target = r
                elif b is None:
                    target = r + self.gamma * q.value(y)
                else:
                    target = r + self.gamma * float(q.row(y)[b])
                delta = target - q.row(x)[a]
                trace[(x, a)] = 1.0 if self.replacing else trace.get((x, a), 0.0) + 1.0
                step = self.alpha * delta
                live: dict[tuple[int, int], float] = {}
                for (ts, ta), e in trace.items():
                    q.update(ts, ta, step * e)
                    if e * decay >= self.eps_trace:
                        live[(ts, ta)] = e * decay
                trace = live
                self.virtual_steps += 1
                if b is None or ahead is None:
                    break
                x, a, known = y, b, ahead

    # --- storage -------------------------------------------------------------------------

    def state_arrays(self) -> dict[str, np.ndarray]:
        # A checkpoint follows every arm episode, and once explored Q_s rarely changes:
        # its arrays (read-only, so every caller may keep them) are rebuilt only when it does.
        if self._stored_model is None:
            rows = [
                (s, a, y, r, d) for s, acts in self.model.items() for a, (y, r, d) in acts.items()
            ]
            self._stored_model = {
                "model_sa": ints_array([(s, a) for s, a, *_ in rows], (-1, 2)),
                "model_next": ints_array([row[2] for row in rows], (-1,)),
                "model_reward": np.array([row[3] for row in rows], dtype=float),
                "model_done": np.array([row[4] for row in rows], dtype=bool),
            }
            for a in self._stored_model.values():
                a.flags.writeable = False
        arrays = {
            **super().state_arrays(),
            **self._stored_model,
            "virtual_steps": np.array(self.virtual_steps, dtype=np.int64),
        }
        if self.virtual_update == "sarsa":
            arrays["virtual_rng"] = rng_to_array(self.virtual_rng)
        return arrays

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        super().load_arrays(arrays)
        self.model, self._stored_model = {}, None
        for s, a, r, y, d in require_transitions(
            arrays, "model_sa", self.board.n_states, self.q.n_actions
        ):
            self.model.setdefault(s, {})[a] = (y, r, d)
        self.virtual_steps = int(require_array(arrays, "virtual_steps", "i", ()))
        if self.virtual_update == "sarsa":
            self.virtual_rng = rng_from_array(require_array(arrays, "virtual_rng", "u", (626,)))
