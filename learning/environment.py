"""The lean environment protocol every back end implements, and its logic-board version.

A learner never knows which environment it drives: the training loop talks to anything with
`board`, `reset(state)` and `step(action)`. One `step` is one real action (a real arm move
on hardware), so it is the only thing the loop counts; resets are free. The Gymnasium
wrapper (`learning.gym_env.CheckerboardEnv`) sits on top of this for outside tools; training
bypasses it because its dict observations cost more than a logic step.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from learning.board import Board, State
from learning.reward import default_v_b


@runtime_checkable
class Environment(Protocol):
    """A checkerboard back end: logic board, MuJoCo arm or hardware."""

    board: Board  # geometry (rows, cols) and the configured colouring
    v_b: float  # the reward's white-target charge (eq. 9), needed to score greedy paths

    def reset(self, state: State) -> State:
        """Put the pointer on `state.position` and colour the board as `state.black`."""
        ...

    def step(self, action: int) -> tuple[State, float, bool]:
        """Send the pointer to cell `action`: (next state, reward, episode done)."""
        ...


class LogicBoard:
    """The task's transition and reward (TASK.md) in plain Python, for speed."""

    def __init__(self, board: Board, v_b: float | None = None) -> None:
        self.board = board
        self.v_b = default_v_b(board) if v_b is None else float(v_b)
        if self.v_b < 0:
            raise ValueError(f"v_b must be >= 0, got {self.v_b}")
        # Python lists: indexing a numpy array per step costs more than the whole step.
        self._sq = board.sq_dist.tolist()
        self._n = board.n_cells
        self.state = board.reset(0) if board.black else State(0, 0)

    def reset(self, state: State) -> State:
        if not (0 <= state.position < self._n and 0 <= state.black < 1 << self._n):
            raise ValueError(
                f"state {state} does not fit the {self.board.rows}x{self.board.cols} board"
            )
        self.state = State(state.position, state.black)
        return self.state

    def step(self, action: int) -> tuple[State, float, bool]:
        if not 0 <= action < self._n:
            raise ValueError(f"action {action} is not a cell of the board")
        p, black = self.state
        bit = 1 << action
        r = -self._sq[p][action] if black & bit else -self.v_b
        black &= ~bit
        self.state = State(action, black)
        return self.state, r, black == 0
