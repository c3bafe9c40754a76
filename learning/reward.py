"""Eq. (9) as resolved in TASK.md: squared step to a black cell, -v_b for a white one."""

from __future__ import annotations

import numpy as np

from learning.board import Board, State


def default_v_b(board: Board) -> float:
    """The largest squared step on the board: no optimal path then visits a white cell."""
    return float((board.rows - 1) ** 2 + (board.cols - 1) ** 2)


def reward(
    board: Board, state: State, action: int, v_b: float, cost: np.ndarray | None = None
) -> float:
    """Eq. 9, or `cost[p, action]` for a black target when a cost table is given."""
    if state.black >> action & 1:
        table = board.sq_dist if cost is None else cost
        return -float(table[state.position, action])
    return -float(v_b)


def step(
    board: Board, state: State, action: int, v_b: float, cost: np.ndarray | None = None
) -> tuple[State, float, bool]:
    """The logic transition: the pointer lands on `action`, a black target turns white."""
    r = reward(board, state, action, v_b, cost)
    nxt = State(action, state.black & ~(1 << action))
    return nxt, r, nxt.black == 0
