"""Reward (eq. 9 as resolved) and the paper's indexes on hand-worked cases."""

import math

import pytest

from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board
from learning.environment import LogicBoard
from learning.metrics import episode_metrics, moving_average
from learning.reward import default_v_b

BOARD = Board.from_spec(CONFIG_A_SPEC)
START = BOARD.reset(BOARD.index(*CONFIG_A_START))
OPTIMAL = [BOARD.index(r, c) for r, c in [(3, 1), (2, 0), (1, 1), (0, 0)]]


def run(cells: list[int]) -> tuple[float, bool]:
    env = LogicBoard(BOARD)
    env.reset(START)
    total, done = 0.0, False
    for a in cells:
        _, r, done = env.step(a)
        total += r
    return total, done


def test_config_a_optimal_path_return_and_indexes() -> None:
    total, done = run(OPTIMAL)
    assert done and total == -7.0  # 1 + 2 + 2 + 2
    n_s, l_t = episode_metrics(BOARD, START, OPTIMAL)
    assert n_s == 1.0
    assert l_t == pytest.approx(3 * math.sqrt(2) / 4)  # (1 + 3 sqrt 2 - 1) / 4


def test_nearest_neighbour_with_lowest_index_ties_costs_15() -> None:
    # From (3,0): (2,0) and (3,1) tie at 1, the lower index (2,0) wins; then (1,1) and
    # (3,1) tie at 2, (1,1) wins; then (0,0) at 2; the last step to (3,1) costs 10.
    total, _ = run([BOARD.index(2, 0), BOARD.index(1, 1), BOARD.index(0, 0), BOARD.index(3, 1)])
    assert total == -(1 + 2 + 2 + 10)


def test_white_target_costs_v_b_and_leaves_the_board() -> None:
    env = LogicBoard(BOARD)
    env.reset(START)
    state, r, done = env.step(BOARD.index(0, 1))  # white
    assert r == -default_v_b(BOARD) == -10.0 and not done
    assert state.black == START.black and state.position == 1
    n_s, _ = episode_metrics(BOARD, START, [1, *OPTIMAL])
    assert n_s == 5 / 4


def test_l_t_collinear_neighbours_go_below_one() -> None:
    board = Board.from_spec("BBB")
    start = board.reset(0)
    _, l_t = episode_metrics(board, start, [1, 2])
    assert l_t == pytest.approx(0.5)  # (n_bk - 1) / n_bk, not the paper's "minimum 1"


def test_moving_average_window() -> None:
    values = list(range(1, 41))
    mu = moving_average(values, 20)
    assert mu[0] == 1 and mu[19] == pytest.approx(10.5) and mu[39] == pytest.approx(30.5)
