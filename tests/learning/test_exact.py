"""Held-Karp against brute force, config A's optimum, and value iteration against both."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from learning.board import (
    CONFIG_A_SPEC,
    CONFIG_A_START,
    Board,
    BoardSpecError,
    State,
    valid_start_states,
)
from learning.exact import describe, held_karp, optimal_order, optimal_return, optimum
from learning.reward import step
from learning.value_iteration import value_iteration


def brute_force(cost: np.ndarray, start: int, targets: list[int]) -> tuple[tuple[int, ...], float]:
    """Cheapest order, the lexicographically smallest among exact ties."""
    best: tuple[float, tuple[int, ...]] | None = None
    for perm in itertools.permutations(sorted(targets)):
        path = (start, *perm)
        c = float(sum(cost[a, b] for a, b in itertools.pairwise(path)))
        if best is None or c < best[0]:
            best = (c, perm)
    assert best is not None
    return best[1], best[0]


@st.composite
def problems(draw: st.DrawFn) -> tuple[np.ndarray, int, list[int]]:
    n = draw(st.integers(1, 7))
    # Small integer costs: many exact ties, which exercises the tie-breaking rule.
    flat = draw(st.lists(st.integers(0, 6), min_size=n * n, max_size=n * n))
    cost = np.array(flat, dtype=float).reshape(n, n)
    start = draw(st.integers(0, n - 1))
    others = [i for i in range(n) if i != start]
    targets = draw(st.lists(st.sampled_from(others), unique=True) if others else st.just([]))
    return cost, start, targets


@settings(max_examples=150, deadline=None)
@given(problems())
def test_held_karp_matches_brute_force_with_lowest_order_on_ties(problem) -> None:
    cost, start, targets = problem
    order, total = held_karp(cost, start, targets)
    expect_order, expect_total = brute_force(cost, start, targets)
    assert total == expect_total
    assert tuple(order) == expect_order


@settings(max_examples=60, deadline=None)
@given(
    rows=st.integers(1, 3),
    cols=st.integers(1, 3),
    data=st.data(),
)
def test_board_objectives_match_brute_force(rows: int, cols: int, data: st.DataObject) -> None:
    board = Board(rows, cols)
    start = data.draw(st.integers(0, board.n_cells - 1))
    bits = data.draw(st.lists(st.booleans(), min_size=board.n_cells, max_size=board.n_cells))
    mask = sum(1 << i for i, black in enumerate(bits) if black) & ~(1 << start)
    state = State(start, mask)
    targets = list(board.black_cells(mask))
    for objective, cost in (("return", board.sq_dist), ("length", board.dist)):
        order, total = optimal_order(board, state, objective)
        _, expect = brute_force(cost, start, targets)
        assert sorted(order) == targets
        assert math.isclose(total, expect, rel_tol=1e-12, abs_tol=1e-12)
        # the reported cost is the cost of the reported order
        recomputed = sum(cost[a, b] for a, b in itertools.pairwise([start, *order]))
        assert math.isclose(total, recomputed, rel_tol=1e-12, abs_tol=1e-12)


def test_result_does_not_depend_on_target_order() -> None:
    rng = np.random.default_rng(3)
    cost = rng.integers(0, 4, (8, 8)).astype(float)
    targets = [5, 1, 7, 3, 2]
    assert held_karp(cost, 0, targets) == held_karp(cost, 0, sorted(targets)[::-1])


def test_no_targets_is_an_empty_path() -> None:
    assert held_karp(np.zeros((3, 3)), 1, []) == ([], 0.0)


@pytest.mark.parametrize(
    ("cost", "start", "targets", "message"),
    [
        (np.zeros((2, 3)), 0, [1], "square"),
        (-np.ones((3, 3)), 0, [1], "non-negative"),
        (np.full((3, 3), np.nan), 0, [1], "finite"),
        (np.zeros((3, 3)), 0, [1, 1], "duplicates"),
        (np.zeros((3, 3)), 1, [1, 2], "must not be one of the targets"),
        (np.zeros((3, 3)), 0, [3], "below 3"),
    ],
)
def test_held_karp_rejects_bad_input(cost, start, targets, message) -> None:
    with pytest.raises(ValueError, match=message):
        held_karp(cost, start, targets)


def config_a() -> tuple[Board, int]:
    board = Board.from_spec(CONFIG_A_SPEC)
    return board, board.index(*CONFIG_A_START)


def test_config_a_optimum_is_the_documented_unique_path() -> None:
    board, start = config_a()
    best = optimum(board, start)
    assert [board.rc(c) for c in best.path] == [(3, 0), (3, 1), (2, 0), (1, 1), (0, 0)]
    assert best.episode_return == -7.0
    assert math.isclose(best.length, 1 + 3 * math.sqrt(2))
    assert best.n_s == 1.0
    assert math.isclose(best.l_t, 3 * math.sqrt(2) / 4)
    # unique: no other order of the four black cells reaches return -7
    state = board.reset(start)
    returns = [
        describe(board, state, perm).episode_return
        for perm in itertools.permutations(board.black_cells(state.black))
    ]
    assert max(returns) == -7.0 and returns.count(-7.0) == 1
    # the Euclidean optimum is the same path here
    assert optimum(board, start, "length").order == best.order


def test_unknown_objective_is_refused() -> None:
    board, start = config_a()
    with pytest.raises(ValueError, match="objective"):
        optimal_order(board, start, "speed")  # type: ignore[arg-type]


def test_describe_charges_v_b_for_white_targets() -> None:
    board, start = config_a()
    white = board.index(2, 1)
    ep = describe(board, start, [white, *optimum(board, start).order], v_b=10.0)
    # white detour: -10, then (2,1) -> (3,1) costs 1 and the rest as before (2 + 2 + 2)
    assert ep.episode_return == -10.0 - 1 - 2 - 2 - 2
    assert ep.n_s == 5 / 4


def test_value_iteration_equals_held_karp_on_4x2_at_default_v_b() -> None:
    board = Board(4, 2)
    result = value_iteration(board)
    for state in valid_start_states(board):
        assert result.value(board, state) == optimal_return(board, state)


def test_value_iteration_equals_held_karp_on_every_3x3_start_state() -> None:
    board = Board(3, 3)
    result = value_iteration(board)
    for state in valid_start_states(board):  # every colouring of every 3 x 3 board
        assert result.value(board, state) == optimal_return(board, state)


def test_value_iteration_greedy_policy_walks_config_a_optimum() -> None:
    board, start = config_a()
    result = value_iteration(board)
    state = board.reset(start)
    actions = []
    while state.black:
        action = int(result.policy[board.state_index(state)])
        actions.append(action)
        state, _, _ = step(board, state, action, 10.0)
    assert tuple(actions) == optimum(board, start).order
    assert result.value(board, board.reset(start)) == -7.0


def test_value_iteration_uses_free_white_cells_when_v_b_is_zero() -> None:
    # Every black cell of config A has a white neighbour: hop there for free, then step 1.
    board, start = config_a()
    assert value_iteration(board, v_b=0.0).value(board, board.reset(start)) == -4.0


def test_value_iteration_refuses_a_5x5_board_in_one_line() -> None:
    with pytest.raises(BoardSpecError, match="value iteration") as info:
        value_iteration(Board(5, 5, 1))
    assert "\n" not in str(info.value)


def test_value_iteration_rejects_negative_v_b() -> None:
    board, _ = config_a()
    with pytest.raises(ValueError, match="v_b"):
        value_iteration(board, v_b=-1.0)
