"""Task variants: cost tables (CSV), slipping moves, and the optima that go with them."""

from __future__ import annotations

import itertools
import random
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, State, valid_start_states
from learning.environment import LogicBoard
from learning.exact import optimal_return
from learning.task import (
    CostTableError,
    Task,
    format_cost_table,
    parse_cost_table,
    random_cost_table,
    read_cost_table,
    scaled_to_eq9,
)
from learning.value_iteration import evaluate_subsets, solve_subsets, value_iteration

BOARD = Board(2, 2)


def test_csv_round_trip_is_bit_exact_and_ignores_the_diagonal(tmp_path: Path) -> None:
    table = random_cost_table(Board(4, 2), np.random.default_rng(0))
    path = tmp_path / "cost.csv"
    path.write_text(format_cost_table(table))
    back = read_cost_table(path, Board(4, 2))
    np.testing.assert_array_equal(back, table)
    text = "0,1,2,3\n1,-5,2,3\n1,2,nan,3\n1,2,3,0\n"  # any number on the diagonal
    assert np.all(np.diag(parse_cost_table(text, BOARD)) == 0.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1,2\n3,4\n", "expected 4 lines"),
        ("0,1,1,1\n1,0,1\n1,1,0,1\n1,1,1,0\n", "line 2 has 3 comma-separated numbers, expected 4"),
        ("0,1,1,1\n1,0,x,1\n1,1,0,1\n1,1,1,0\n", "line 2: 'x' is not a number"),
        ("0,1,1,1\n\n1,0,1,1\n1,1,0,1\n1,x,1,0\n", "line 5: 'x' is not a number"),  # as numbered
        ("0;1;1;1\n1;0;1;1\n1;1;0;1\n1;1;1;0\n", "line 1 has 1 comma-separated numbers"),
        ("0,1,1,1\n1,0,inf,1\n1,1,0,1\n1,1,1,0\n", "entry (1, 2) is not finite"),
        ("0,1,1,1\n1,0,1,1\n1,1,0,1\n1,0,1,0\n", "entry (3, 1) must be positive"),
        ("0,1,1,1\n1,0,1,1\n1,1,0,-2\n1,1,1,0\n", "entry (2, 3) must be positive"),
    ],
)
def test_bad_tables_are_refused_in_one_line(text: str, message: str) -> None:
    with pytest.raises(CostTableError, match=re.escape(message)) as info:
        parse_cost_table(text, BOARD)
    assert "\n" not in str(info.value)


def test_a_spreadsheets_byte_order_mark_is_read(tmp_path: Path) -> None:
    path = tmp_path / "excel.csv"
    path.write_text("0,1,1,1\n1,0,2,1\n1,1,0,1\n1,1,1,0\n", encoding="utf-8-sig")
    assert read_cost_table(path, BOARD)[1, 2] == 2.0


def test_missing_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(CostTableError, match="no such file"):
        read_cost_table(tmp_path / "nope.csv", BOARD)


@pytest.mark.parametrize(("slip", "v_b"), [(-0.1, None), (1.0, None), (0.1, -1.0), (0.1, np.nan)])
def test_task_refuses_bad_slip_and_v_b(slip: float, v_b: float | None) -> None:
    with pytest.raises(ValueError, match=r"slip|v_b"):
        Task.make(BOARD, v_b, slip=slip)


def test_scaled_table_has_eq9_mean() -> None:
    board = Board(4, 2)
    off = ~np.eye(8, dtype=bool)
    scaled = scaled_to_eq9(np.full((8, 8), 3.0), board)
    assert np.isclose(scaled[off].mean(), board.sq_dist[off].mean())
    assert np.allclose(scaled[off], scaled[off][0])


def test_logic_board_charges_the_table_for_black_targets_and_v_b_for_white() -> None:
    board = Board.from_spec("BB/WB")
    table = np.arange(16, dtype=float).reshape(4, 4) + 1
    env = LogicBoard(board, task=Task.make(board, 7.5, cost=table))
    env.reset(State(2, 0b1011))
    assert env.step(0) == (State(0, 0b1010), -table[2, 0], False)
    assert env.step(2) == (State(2, 0b1010), -7.5, False)  # white
    assert env.step(3) == (State(3, 0b0010), -table[2, 3], False)
    assert env.step(1) == (State(1, 0), -table[3, 1], True)


def test_slip_lands_on_uniform_neighbours_at_the_given_rate() -> None:
    board = Board(3, 3)
    task = Task.make(board, slip=0.3)
    env = LogicBoard(board, task=task, seed=4)
    landed: Counter = Counter()
    draws = 6000
    for _ in range(draws):
        env.reset(State(0, 0))
        landed[env.step(4)[0].position] += 1  # the centre: four neighbours
    assert set(landed) == {1, 3, 4, 5, 7}
    slips = draws - landed[4]
    sd = (draws * 0.3 * 0.7) ** 0.5
    assert abs(slips - 0.3 * draws) < 4 * sd  # 4 sigma: a wrong rate fails
    for cell in (1, 3, 5, 7):  # each neighbour gets a quarter of the slips
        assert abs(landed[cell] - slips / 4) < 4 * (slips * 0.25 * 0.75) ** 0.5
    corner = task.landing[0]
    assert corner[0] == 0.7 and corner[1] == corner[3] == 0.15 and corner.sum() == 1.0


def test_no_slip_draws_nothing_and_matches_the_default_board() -> None:
    board = Board.from_spec(CONFIG_A_SPEC)
    plain, same = LogicBoard(board), LogicBoard(board, task=Task.make(board, slip=0.0), seed=9)
    rng = random.Random(0)
    for _ in range(50):
        s = State(rng.randrange(8), rng.randrange(256))
        a = rng.randrange(8)
        plain.reset(s)
        same.reset(s)
        assert plain.step(a) == same.step(a)


def naive_value_iteration(task: Task, sweeps: int = 300) -> np.ndarray:
    """Plain Bellman sweeps over every state from a pessimistic start (independent code)."""
    board = task.board
    n, full = board.n_cells, 1 << board.n_cells
    values = np.full((n, full), -1e3)
    values[:, 0] = 0.0
    for _ in range(sweeps):
        new = values.copy()
        for m, p in itertools.product(range(1, full), range(n)):
            best = -np.inf
            for a in range(n):
                q = 0.0
                for b in np.flatnonzero(task.landing[a]):
                    black = m >> b & 1
                    cost = task.cost[p, b] if black else task.v_b
                    q += task.landing[a, b] * (-cost + values[b, m & ~(1 << b) if black else m])
                best = max(best, q)
            new[p, m] = best
        if np.abs(new - values).max() < 1e-12:
            return new
        values = new
    raise AssertionError("naive value iteration did not converge")


@pytest.mark.parametrize(
    ("rows", "cols", "slip", "v_b"), [(2, 3, 0.2, None), (3, 2, 0.05, 1.0), (2, 2, 0.4, 0.0)]
)
def test_stochastic_optimum_matches_naive_value_iteration(rows, cols, slip, v_b) -> None:
    board = Board(rows, cols)
    table = random_cost_table(board, np.random.default_rng(rows * 10 + cols))
    task = Task.make(board, v_b, cost=table, slip=slip)
    result = value_iteration(board, task=task)
    np.testing.assert_allclose(result.values, naive_value_iteration(task).reshape(-1), atol=1e-9)


def test_deterministic_layers_match_the_sweeps_and_evaluation_matches_the_optimum() -> None:
    for board, v_b in ((Board(4, 2), None), (Board(3, 3), None), (Board(4, 2), 0.0)):
        task = Task.make(board, v_b)
        n = board.n_cells
        layered = solve_subsets(task.cost, task.v_b, np.eye(n), range(n))
        swept = value_iteration(board, v_b)
        np.testing.assert_array_equal(layered.values.reshape(-1), swept.values)
        evaluated = evaluate_subsets(task.cost, task.v_b, np.eye(n), range(n), layered.policy)
        np.testing.assert_array_equal(evaluated, layered.values)


def test_evaluating_a_policy_that_can_loop_gives_minus_infinity_only_where_it_can() -> None:
    board = Board(1, 4)  # cells 0 1 2 3 in a row; cell 3 is the one black target
    task = Task.make(board, slip=0.2)  # v_b = 9
    # 0 and 1 send the pointer to 0: it never leaves {0, 1}. 2 sends it to 3 (slips back
    # onto 2). 3 sends it to 2, which can slip onto 1 and be lost in the loop.
    policy = np.array([[-1, 0], [-1, 0], [-1, 3], [-1, 2]])
    values = evaluate_subsets(task.cost, task.v_b, task.landing, (3,), policy)
    assert values[0, 1] == values[1, 1] == values[3, 1] == -np.inf
    # from 2: V = 0.8 * (-1) + 0.2 * (-9 + V)
    assert np.isclose(values[2, 1], (-0.8 - 0.2 * 9) / 0.8)


def test_a_state_that_never_finishes_spoils_only_the_moves_that_can_reach_it() -> None:
    """One layer up from a looping state, a move that cannot land there keeps its value
    (0 * -inf must not turn into nan, which reads as never finishing)."""
    board = Board(1, 3)  # cells 0 1 2 in a row; targets 1 (bit 0) and 2 (bit 1)
    cost = board.sq_dist.astype(float)
    policy = np.full((3, 4), -1)
    policy[:, 1] = 1  # only cell 1 black: touch it
    policy[0, 2], policy[1, 2], policy[2, 2] = 1, 0, 2  # only cell 2 black: 0 <-> 1, forever
    policy[:, 3] = 2  # both black: cell 2 first, then 1
    sure = np.eye(3)
    values = evaluate_subsets(cost, 9.0, sure, (1, 2), policy)
    assert values[0, 2] == -np.inf and values[0, 3] == -cost[0, 2] - cost[2, 1]
    near = np.array([[1.0, 0.0, 0.0], [0.1, 0.9, 0.0], [0.0, 0.0, 1.0]])  # 1 slips onto 0
    values = evaluate_subsets(cost, 9.0, near, (1, 2), policy)
    assert values[0, 2] == -np.inf and np.isfinite(values[0, 3])
    near[2] = [0.0, 0.1, 0.9]  # now sent to 2 it can land on 1, and then never finish
    assert evaluate_subsets(cost, 9.0, near, (1, 2), policy)[0, 3] == -np.inf


def test_cost_table_optimum_uses_the_table() -> None:
    board = Board.from_spec(CONFIG_A_SPEC)
    start = board.reset(board.index(*CONFIG_A_START))
    table = np.ones((8, 8))
    task = Task.make(board, cost=table)  # every black move costs 1: any order is optimal
    assert optimal_return(board, start, task) == -4.0
    assert not task.white_detours_pay()
    cheap_white = Task.make(board, 0.5, cost=random_cost_table(board, np.random.default_rng(1)))
    assert cheap_white.white_detours_pay()
    swept = value_iteration(board, task=cheap_white)
    for state in valid_start_states(board)[::37]:
        assert swept.value(board, state) >= optimal_return(board, state, cheap_white) - 1e-12


def test_slips_depend_on_seed_and_real_action_count_only() -> None:
    """A back end resumed at real action 30 draws the slips the uninterrupted one drew."""
    board = Board(3, 3)
    task = Task.make(board, slip=0.5)

    def landings(seed: int, first: int, count: int) -> list[int]:
        env = LogicBoard(board, task=task, seed=seed, step=first)
        out = []
        for _ in range(count):
            env.reset(State(0, 0))
            out.append(env.step(4)[0].position)
        return out

    whole = landings(7, 0, 60)
    assert landings(7, 30, 30) == whole[30:]
    assert landings(8, 0, 60) != whole
    assert 10 < sum(cell != 4 for cell in whole) < 50
