"""Board, cells and the tabular state encoding of TASK.md.

A board has `rows x cols` cells; cell (r, c) has index `r * cols + c` and planar coordinates
(x, y) = (c, r) in cell units. A state is the pointer cell plus the bitmask of cells that
are still black; its tabular index is `p * 2**n_cells + mask`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

# Dense tables are indexed by `p * 2**n + mask`; past this many cells they no longer fit.
MAX_DENSE_CELLS = 16
# The largest board of all: step-cost tables (and the factored learner's model) hold
# n_cells**2 entries, ~8 MB each at this size and 14.6 TiB at 1000 x 1000.
MAX_CELLS = 1024


class BoardSpecError(ValueError):
    """A board spec, start cell or board size that cannot be used."""


class State(NamedTuple):
    position: int
    black: int


@dataclass(frozen=True)
class Board:
    """Board geometry and its initial colouring (`black` = bitmask of black cells)."""

    rows: int
    cols: int
    black: int = 0

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise BoardSpecError(
                f"board must have at least 1 row and 1 column, got {self.rows}x{self.cols}"
            )
        if self.n_cells > MAX_CELLS:
            raise BoardSpecError(
                f"a {self.rows}x{self.cols} board has {self.n_cells} cells; boards hold at most "
                f"{MAX_CELLS} (tables over cell pairs grow as cells squared)"
            )
        if self.black < 0 or self.black >= 1 << self.n_cells:
            raise BoardSpecError(
                f"black mask {self.black} does not fit a {self.rows}x{self.cols} board"
            )

    @classmethod
    def from_spec(cls, spec: str) -> Board:
        """Parse 'BW/WB/BW/WB': rows top to bottom, B black, W white, case-insensitive."""
        text = spec.strip()
        if not text:
            raise BoardSpecError("empty board spec")
        rows = text.split("/")
        cols = len(rows[0])
        if len(rows) * cols > MAX_CELLS:  # refused before parsing a huge spec
            cls(len(rows), cols)
        mask = 0
        pos = 0
        for r, row in enumerate(rows):
            if len(row) != cols:
                raise BoardSpecError(
                    f"board spec {spec!r}: row {r} has {len(row)} cells, row 0 has {cols}"
                )
            for c, ch in enumerate(row):
                up = ch.upper()
                if up == "B":
                    mask |= 1 << (r * cols + c)
                elif up != "W":
                    raise BoardSpecError(
                        f"board spec {spec!r}: bad character {ch!r} at position {pos} "
                        "(use B, W and / between rows)"
                    )
                pos += 1
            pos += 1  # the '/'
        if cols == 0:
            raise BoardSpecError(f"board spec {spec!r}: empty row")
        return cls(len(rows), cols, mask)

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def n_states(self) -> int:
        return self.n_cells * (1 << self.n_cells)

    def spec(self, black: int | None = None) -> str:
        mask = self.black if black is None else black
        return "/".join(
            "".join("B" if mask >> (r * self.cols + c) & 1 else "W" for c in range(self.cols))
            for r in range(self.rows)
        )

    def with_black(self, black: int) -> Board:
        return Board(self.rows, self.cols, black)

    def index(self, r: int, c: int) -> int:
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            raise BoardSpecError(f"cell ({r}, {c}) is outside the {self.rows}x{self.cols} board")
        return r * self.cols + c

    def rc(self, cell: int) -> tuple[int, int]:
        return divmod(cell, self.cols)

    def black_cells(self, black: int | None = None) -> tuple[int, ...]:
        mask = self.black if black is None else black
        return tuple(i for i in range(self.n_cells) if mask >> i & 1)

    @cached_property
    def xy(self) -> np.ndarray:
        """(n_cells, 2) planar coordinates in cell units: x = column, y = row."""
        r, c = np.divmod(np.arange(self.n_cells), self.cols)
        return np.stack([c, r], axis=1).astype(float)

    @cached_property
    def sq_dist(self) -> np.ndarray:
        """(n_cells, n_cells) squared step lengths in cell units."""
        d = self.xy[:, None, :] - self.xy[None, :, :]
        return (d**2).sum(axis=-1)

    @cached_property
    def dist(self) -> np.ndarray:
        """(n_cells, n_cells) Euclidean step lengths in cell units."""
        return np.sqrt(self.sq_dist)

    def reset(self, start: int) -> State:
        """The pointer rests on the start cell, which counts as touched."""
        return State(start, self.black & ~(1 << start))

    def state_index(self, state: State) -> int:
        return state.position * (1 << self.n_cells) + state.black

    def state_from_index(self, index: int) -> State:
        p, mask = divmod(index, 1 << self.n_cells)
        return State(p, mask)

    def require_dense(self, what: str) -> None:
        """Refuse dense tables over the full state space where they cannot fit."""
        if self.n_cells > MAX_DENSE_CELLS:
            raise BoardSpecError(
                f"{what} needs a dense table of {self.n_cells} * 2**{self.n_cells} states; "
                f"boards of more than {MAX_DENSE_CELLS} cells are too large for it"
            )


def parse_start(text: str, board: Board) -> int:
    """Parse 'R,C' into a cell index of `board`."""
    parts = text.split(",")
    if len(parts) != 2:
        raise BoardSpecError(f"start {text!r}: expected R,C")
    try:
        r, c = (int(p) for p in parts)
    except ValueError:
        raise BoardSpecError(f"start {text!r}: R and C must be integers") from None
    return board.index(r, c)


def count_start_states(board: Board) -> int:
    """How many `valid_start_states` there are, without listing them."""
    return board.n_cells * ((1 << (board.n_cells - 1)) - 1)


def valid_start_states(board: Board) -> list[State]:
    """All (p, mask) with a non-empty mask and p not in it (1016 on 4 x 2)."""
    n = board.n_cells
    return [State(p, mask) for p in range(n) for mask in range(1, 1 << n) if not mask >> p & 1]


# Reference configuration "A" of TASK.md (stands in for the paper's Fig. 1).
CONFIG_A_SPEC = "BW/WB/BW/WB"
CONFIG_A_START = (3, 0)
