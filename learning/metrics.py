"""The paper's indexes: n_s (eq. 12) and l_t (eq. 13), and the mu_20 moving average."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from learning.board import Board, State


def n_s(n_steps: int, n_bk: int) -> float:
    return n_steps / n_bk


def l_t(length: float, d_b_star: float, n_bk: int) -> float:
    return (length - d_b_star) / n_bk


def path_length(board: Board, cells: Sequence[int]) -> float:
    """Euclidean length of a pointer path given as consecutive cells (start included)."""
    return float(sum(board.dist[a, b] for a, b in itertools.pairwise(cells)))


def episode_metrics(board: Board, start: State, cells: Sequence[int]) -> tuple[float, float]:
    """(n_s, l_t) of one episode from its start state and the cells the pointer landed on
    (on the arm these are the touched cells, which a miss makes differ from the commands)."""
    blacks = board.black_cells(start.black)
    n_bk = len(blacks)
    if n_bk == 0:
        raise ValueError("an episode needs at least one black cell")
    d_b_star = float(min(board.dist[start.position, b] for b in blacks))
    length = path_length(board, [start.position, *cells])
    return n_s(len(cells), n_bk), l_t(length, d_b_star, n_bk)


def moving_average(values: Sequence[float], window: int = 20) -> np.ndarray:
    """Mean of the most recent `window` values at each point (fewer at the beginning)."""
    x = np.asarray(values, dtype=float)
    c = np.cumsum(np.insert(x, 0, 0.0))
    i = np.arange(1, len(x) + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)
