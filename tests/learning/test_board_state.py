"""Board specs, state encoding, start states."""

import random
from collections import Counter

import pytest

from learning.board import (
    Board,
    BoardSpecError,
    State,
    count_start_states,
    parse_start,
    valid_start_states,
)
from learning.training import random_start


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [("BX/WB", "bad character 'X' at position 1"), ("BW/B", "row 1 has 1 cells"), ("", "empty")],
)
def test_bad_specs_name_the_problem(spec: str, fragment: str) -> None:
    with pytest.raises(BoardSpecError, match=fragment):
        Board.from_spec(spec)


def test_spec_round_trip_and_case() -> None:
    board = Board.from_spec("bw/Wb/BW/wB")
    assert board.spec() == "BW/WB/BW/WB" and (board.rows, board.cols) == (4, 2)
    assert board.black_cells() == (0, 3, 4, 7)


@pytest.mark.parametrize("text", ["4,0", "0,2", "-1,0", "1", "a,b"])
def test_bad_start(text: str) -> None:
    with pytest.raises(BoardSpecError):
        parse_start(text, Board(4, 2))


def test_state_index_round_trip() -> None:
    board = Board(4, 2)
    for index in (0, 1, 255, 256, 1689, 2047):
        assert board.state_index(board.state_from_index(index)) == index
    assert board.state_index(State(6, 0b10011001)) == 6 * 256 + 0b10011001


# Chi-square over 185 degrees of freedom (186 valid states of a 3 x 2 board): mean 185, sd
# 19.2; 292 is its 1 - 1e-6 quantile (Wilson-Hilferty), so a uniform sampler fails this
# test about once in a million runs.
CHI2_LIMIT_185 = 292.0


def chi_square(counts: Counter, cells: set, draws: int) -> float:
    expected = draws / len(cells)
    return sum((counts.get(s, 0) - expected) ** 2 / expected for s in cells)


def test_random_start_is_uniform_over_valid_states() -> None:
    board = Board(3, 2)
    valid = set(valid_start_states(board))
    assert len(valid) == 6 * 31
    rng = random.Random(0)
    draws = 186 * 200
    counts = Counter(random_start(board, rng) for _ in range(draws))
    assert set(counts) == valid
    assert chi_square(counts, valid, draws) < CHI2_LIMIT_185


def test_the_uniformity_check_rejects_a_sampler_biased_2_5x() -> None:
    """The statistic above catches one state drawn 2.5x as often as the others."""
    board = Board(3, 2)
    valid = sorted(valid_start_states(board))
    weights = [2.5] + [1.0] * (len(valid) - 1)
    rng = random.Random(0)
    draws = 186 * 200
    counts = Counter(rng.choices(valid, weights, k=draws))
    assert chi_square(counts, set(valid), draws) > CHI2_LIMIT_185


def test_the_start_state_count_is_the_listing_s() -> None:
    for rows, cols in ((1, 2), (2, 2), (4, 2), (3, 3)):
        board = Board(rows, cols)
        assert count_start_states(board) == len(valid_start_states(board))
