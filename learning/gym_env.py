"""`CheckerboardEnv`: the checkerboard task with the Gymnasium API, for outside tools.

Registered as "minarm/Checkerboard-v0" (see `learning/__init__.py`); with no arguments it is
config A (board BW/WB/BW/WB, start 3,0), so `gymnasium.make` needs none. Observation: a Dict
with the pointer cell (`position`, Discrete(n)) and the black cells (`board`,
MultiBinary(n)); action: the target cell, Discrete(n). It wraps any `Environment` back end
(the logic board by default), so a MuJoCo or hardware back end gets the same API for free;
the training loop drives the back end directly, without dict observations.

Task variants as keyword arguments: `cost_table` (a CSV path or an n x n array, see
`learning.task`) and `slip`; slips are drawn from the seed of the last `reset(seed=...)`
(0 before any) and the real actions since, so a seeded episode sequence is reproducible.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, BoardSpecError, State, parse_start
from learning.environment import Environment, LogicBoard
from learning.metrics import episode_metrics
from learning.task import Task, check_cost_table, read_cost_table
from learning.training import random_start

ENV_ID = "minarm/Checkerboard-v0"


class CheckerboardEnv(gym.Env[dict[str, Any], np.int64]):
    """Fixed start (`board` spec + `start` "R,C" or (r, c)) or random valid start states;
    config A when neither a board nor a size is given.

    `reset(options={"state": (p, mask)})` or `{"start": (r, c)}` overrides the start for one
    episode. `info` carries the tabular state index and, at the end, n_s and l_t.
    """

    metadata: dict[str, Any] = {"render_modes": ["ansi"], "render_fps": 1}  # noqa: RUF012

    def __init__(
        self,
        board: str | Board | None = None,
        start: str | tuple[int, int] | None = None,
        *,
        random_starts: bool = False,
        rows: int | None = None,
        cols: int | None = None,
        v_b: float | None = None,
        core: Environment | None = None,
        render_mode: str | None = None,
        cost_table: str | Path | np.ndarray | None = None,
        slip: float = 0.0,
    ) -> None:
        if core is not None:
            geometry = core.board
        elif isinstance(board, Board):
            geometry = board
        elif board is not None:
            geometry = Board.from_spec(board)
        elif rows is not None and cols is not None:
            geometry = Board(rows, cols)
        elif rows is None and cols is None:
            geometry = Board.from_spec(CONFIG_A_SPEC)
            if start is None and not random_starts:
                start = CONFIG_A_START
        else:
            raise BoardSpecError("CheckerboardEnv needs rows and cols together")
        if core is None:
            task = Task.make(geometry, v_b, cost=cost_table_of(cost_table, geometry), slip=slip)
            core = LogicBoard(geometry, task=task)
        elif cost_table is not None or slip:
            raise ValueError("with a core, give the task variant to the core's constructor")
        self.core: Environment = core
        self.geometry = geometry
        self.random_starts = random_starts
        self.fixed_start: State | None = None
        if not random_starts:
            if start is None:
                raise BoardSpecError("CheckerboardEnv needs a start cell unless random_starts=True")
            cell = (
                parse_start(start, geometry) if isinstance(start, str) else geometry.index(*start)
            )
            self.fixed_start = geometry.reset(cell)
            if self.fixed_start.black == 0:
                raise BoardSpecError("the board has no black cell to touch from this start")
        n = geometry.n_cells
        self.observation_space = spaces.Dict(
            {"position": spaces.Discrete(n), "board": spaces.MultiBinary(n)}
        )
        self.action_space = spaces.Discrete(n)
        self.render_mode = render_mode
        self._n_bytes = (n + 7) // 8
        self._start = self.fixed_start
        self._state: State | None = None
        self._cells: list[int] = []

    def _obs(self, state: State) -> dict[str, Any]:
        return {
            "position": np.int64(state.position),
            "board": self._board_bits(state.black),
        }

    def _board_bits(self, black: int) -> np.ndarray:
        """The mask as 0/1 per cell; through bytes, since a board can have more than 64 cells."""
        raw = np.frombuffer(black.to_bytes(self._n_bytes, "little"), dtype=np.uint8)
        bits = np.unpackbits(raw, bitorder="little")[: self.geometry.n_cells]
        return bits.astype(np.int8)

    def _info(self, state: State) -> dict[str, Any]:
        return {"state_index": self.geometry.state_index(state)}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None and hasattr(self.core, "steps"):
            self.core.seed, self.core.steps = int(seed), 0  # type: ignore[attr-defined]
        options = options or {}
        if "state" in options:
            p, mask = (int(x) for x in options["state"])
            n = self.geometry.n_cells
            if not (0 <= p < n and 0 <= mask < 1 << n):
                raise ValueError(
                    f"options['state'] = ({p}, {mask}): the position must be a cell 0..{n - 1} "
                    f"and the mask a subset of the {n} cells"
                )
            start = State(p, mask & ~(1 << p))
        elif "start" in options:
            start = self.geometry.reset(self.geometry.index(*options["start"]))
        elif self.fixed_start is not None:
            start = self.fixed_start
        else:
            seed_int = int(self.np_random.integers(1 << 62))
            start = random_start(self.geometry, random.Random(seed_int))
        if start.black == 0:
            raise BoardSpecError("the start state has no black cell to touch")
        self._start = start
        self._state = self.core.reset(start)
        self._cells = []
        return self._obs(self._state), self._info(self._state)

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f"action {action!r} is not a cell of the board")
        self._state, reward, done = self.core.step(a)
        self._cells.append(self._state.position)  # where the pointer landed
        info = self._info(self._state)
        if done:
            assert self._start is not None
            info["n_s"], info["l_t"] = episode_metrics(self.geometry, self._start, self._cells)
        return self._obs(self._state), float(reward), bool(done), False, info

    def render(self) -> str | None:
        if self.render_mode != "ansi" or self._state is None:
            return None
        rows = self.geometry.spec(self._state.black).split("/")
        r, c = self.geometry.rc(self._state.position)
        rows[r] = rows[r][:c] + "*" + rows[r][c + 1 :]
        return "\n".join(rows)


def cost_table_of(table: str | Path | np.ndarray | None, board: Board) -> np.ndarray | None:
    """A cost table given as a CSV path or an array, checked against the board."""
    if table is None:
        return None
    if isinstance(table, str | Path):
        return read_cost_table(Path(table), board)
    return check_cost_table(table, board)
