"""Ant Colony System: config A's optimum, valid paths, determinism, 4 x 2 optimality."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from learning import aco
from learning.aco import AcsParams, aco_solve, nearest_neighbour_cost
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, State, valid_start_states
from learning.exact import optimal_order


def config_a() -> tuple[Board, int]:
    board = Board.from_spec(CONFIG_A_SPEC)
    return board, board.index(*CONFIG_A_START)


def test_config_a_optimum_with_fixed_seed() -> None:
    board, start = config_a()
    result = aco_solve(board, start, seed=0)
    assert [board.rc(c) for c in result.order] == [(3, 1), (2, 0), (1, 1), (0, 0)]
    assert result.cost == 7.0


def test_iteration_found_is_the_iteration_that_first_reached_the_best_cost(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Random numbers are drawn in blocks of iterations; with one iteration per block a run
    # cut short draws exactly the numbers of the long run's first iterations. Cut it just
    # before the reported iteration and the best cost is not reached yet; cut it there and
    # it is.
    monkeypatch.setattr(aco, "_RANDOM_BLOCK", 1)
    board, start = config_a()
    full = aco_solve(board, start, seed=2)
    found = full.iteration_found
    assert full.cost == 7.0 and 1 < found <= 500  # this seed's ants need a few iterations
    before = aco_solve(board, start, seed=2, params=AcsParams(iterations=found - 1))
    at = aco_solve(board, start, seed=2, params=AcsParams(iterations=found))
    assert before.cost > 7.0
    assert at == full


def test_config_a_nearest_neighbour_is_worse_than_optimal() -> None:
    # TASK.md: nearest neighbour with lowest-index ties costs 15 on config A (optimum 7).
    board, start = config_a()
    state = board.reset(start)
    nodes = np.array([state.position, *board.black_cells(state.black)])
    assert nearest_neighbour_cost(board.sq_dist[np.ix_(nodes, nodes)]) == 15.0


def test_pure_exploitation_first_iteration_is_nearest_neighbour() -> None:
    # q0 = 1: every ant takes argmax tau * eta**beta; with tau still uniform where it looks,
    # that is the nearest-neighbour path (lowest index on ties), 15 on config A.
    board, start = config_a()
    result = aco_solve(board, start, seed=0, params=AcsParams(q0=1.0, iterations=1))
    assert result.cost == 15.0 and result.iteration_found == 1


def test_same_seed_same_result_other_seed_still_valid() -> None:
    board = Board.from_spec("BBB/BWB/BBB")
    a = aco_solve(board, 4, seed=11, params=AcsParams(iterations=30))
    assert a == aco_solve(board, 4, seed=11, params=AcsParams(iterations=30))
    assert sorted(aco_solve(board, 4, seed=12, params=AcsParams(iterations=30)).order) == sorted(
        board.black_cells()
    )


@settings(max_examples=40, deadline=None)
@given(rows=st.integers(1, 4), cols=st.integers(1, 4), data=st.data())
def test_paths_visit_every_black_cell_once_at_their_reported_cost(
    rows: int, cols: int, data: st.DataObject
) -> None:
    board = Board(rows, cols)
    start = data.draw(st.integers(0, board.n_cells - 1))
    bits = data.draw(st.lists(st.booleans(), min_size=board.n_cells, max_size=board.n_cells))
    mask = sum(1 << i for i, black in enumerate(bits) if black) & ~(1 << start)
    objective = data.draw(st.sampled_from(["return", "length"]))
    state = State(start, mask)
    result = aco_solve(
        board,
        state,
        seed=data.draw(st.integers(0, 99)),
        objective=objective,
        params=AcsParams(iterations=15),
    )
    assert sorted(result.order) == list(board.black_cells(mask))
    cost = board.sq_dist if objective == "return" else board.dist
    path = [start, *result.order]
    assert np.isclose(result.cost, sum(cost[a, b] for a, b in itertools.pairwise(path)))
    assert result.cost >= optimal_order(board, state, objective)[1] - 1e-9


def test_nothing_black_is_an_empty_path() -> None:
    assert aco_solve(Board(2, 2), State(0, 0), seed=0).order == ()


def test_length_objective_finds_the_euclidean_optimum_on_config_a() -> None:
    board, start = config_a()
    result = aco_solve(board, start, seed=1, objective="length")
    assert np.isclose(result.cost, optimal_order(board, start, "length")[1])


def test_return_optimal_on_at_least_99_percent_of_sampled_4x2_start_states() -> None:
    board = Board(4, 2)
    states = valid_start_states(board)[::10]  # 102 of the 1016; the benchmark runs all
    hits = sum(
        aco_solve(board, s, seed=i).cost == optimal_order(board, s)[1] for i, s in enumerate(states)
    )
    assert hits >= 0.99 * len(states)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="q0"):
        AcsParams(q0=1.5)
    with pytest.raises(ValueError, match="iterations"):
        AcsParams(iterations=0)
