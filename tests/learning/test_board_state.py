"""Board specs, state encoding, start states."""

import random
from collections import Counter

import pytest

from learning.board import Board, BoardSpecError, State, parse_start, valid_start_states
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


def test_random_start_is_uniform_over_valid_states() -> None:
    board = Board(3, 2)
    valid = set(valid_start_states(board))
    assert len(valid) == 6 * 31
    rng = random.Random(0)
    counts = Counter(random_start(board, rng) for _ in range(186 * 60))
    assert set(counts) == valid
    assert max(counts.values()) < 3 * min(counts.values())
