"""Task variants: what a real action costs and where it lands.

TASK.md's task is the default: a move onto a black cell costs the squared step (eq. 9), one
onto a white cell costs `v_b`, and the pointer lands where it was sent. Two variants change
that, each a `Task` field:
- `cost`: any positive n x n table, cost[i, j] = a move from cell i onto black cell j (a user's
  CSV file, `read_cost_table`, or the arm's own move times, `minarm_mj.arm_time`); white
  targets still cost `v_b`. The diagonal is never charged (the pointer's cell is white).
- `slip`: with probability `slip` a real action lands on a uniformly drawn 4-neighbour of the
  target that lies on the board instead of on the target (a missed touch). The move is scored
  like any move onto the cell it landed on, and that cell is the one recoloured.
A learner is never handed a `Task`: environments use it to answer real actions, solvers and
the training loop's optimum checks use it to know the truth.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field, replace
from functools import cache, cached_property
from pathlib import Path
from typing import Any

import numpy as np

from learning.board import Board, BoardSpecError
from learning.reward import default_v_b

COST_SOURCES = ("eq9", "table", "arm-time")
TABLE_FILE = "cost_table.csv"  # a run folder's copy of its cost table


class CostTableError(ValueError):
    """A cost table (file or array) that does not fit the board or holds bad numbers."""


def four_neighbours(board: Board) -> tuple[tuple[int, ...], ...]:
    """Per cell, its 4-neighbours on the board (up, down, left, right): where a slip lands."""
    rows, cols = board.rows, board.cols
    out = []
    for cell in range(board.n_cells):
        r, c = divmod(cell, cols)
        near = [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)]
        out.append(tuple(i * cols + j for i, j in near if 0 <= i < rows and 0 <= j < cols))
    return tuple(out)


def neighbour_matrix(neighbours: tuple[tuple[int, ...], ...]) -> np.ndarray:
    """`four_neighbours` as an (n, n) boolean matrix."""
    near = np.zeros((len(neighbours), len(neighbours)), dtype=bool)
    for cell, cells in enumerate(neighbours):
        near[cell, list(cells)] = True
    return near


def slip_landing(near: np.ndarray, slip: float | np.ndarray) -> np.ndarray:
    """The uniform-slip transition model: sent to a, the pointer lands on a with
    probability 1 - slip (slip[a] per cell, if given so), else on a uniform 4-neighbour
    (`near`, a `neighbour_matrix`); a cell with none (a 1 x 1 board) keeps it."""
    count = near.sum(axis=1)
    slip = np.broadcast_to(np.asarray(slip, dtype=float), count.shape)
    model = np.where(near, (slip / np.maximum(count, 1))[:, None], 0.0)
    np.fill_diagonal(model, np.where(count > 0, 1.0 - slip, 1.0))
    return model


@dataclass(frozen=True, eq=False)
class Task:
    """Costs and landing rule of one board geometry; build it with `Task.make`."""

    board: Board  # the geometry; its colouring is not part of the task
    v_b: float
    cost: np.ndarray  # (n, n) cost of a move i -> j onto a black cell; diagonal 0
    slip: float = 0.0
    cost_source: str = "eq9"
    _cache: dict = field(default_factory=dict, repr=False)  # solver results, per task

    @classmethod
    def default(cls, board: Board, v_b: float | None = None) -> Task:
        """TASK.md's task, one shared instance per geometry and v_b (cheap to ask for)."""
        return _default_task(board.rows, board.cols, None if v_b is None else float(v_b))

    @classmethod
    def make(
        cls,
        board: Board,
        v_b: float | None = None,
        *,
        cost: np.ndarray | None = None,
        slip: float = 0.0,
        cost_source: str | None = None,
    ) -> Task:
        """Eq. 9 unless `cost` is given; `v_b` defaults to `default_v_b(board)`."""
        v_b = default_v_b(board) if v_b is None else float(v_b)
        if not (math.isfinite(v_b) and v_b >= 0):
            raise ValueError(f"v_b must be finite and >= 0, got {v_b}")
        if isinstance(slip, bool) or not isinstance(slip, int | float):
            raise ValueError(f"slip must be a probability, got {slip!r}")
        if not 0.0 <= slip < 1.0:
            raise ValueError(f"slip must lie in [0, 1), got {slip}")
        if cost is None:
            table = board.sq_dist.copy()
            source = cost_source or "eq9"
        else:
            table = check_cost_table(cost, board)
            source = cost_source or "table"
        if source not in COST_SOURCES:
            raise ValueError(f"cost source must be one of {', '.join(COST_SOURCES)}")
        table.setflags(write=False)
        return cls(board, v_b, table, float(slip), source)

    @property
    def n_cells(self) -> int:
        return self.board.n_cells

    @property
    def is_default(self) -> bool:
        """TASK.md's task: eq. 9 costs and moves that land where they are sent."""
        return self.cost_source == "eq9" and self.slip == 0.0

    @property
    def deterministic(self) -> bool:
        return self.slip == 0.0

    def without_slip(self) -> Task:
        """The same costs with every move landing where it was sent."""
        return self if self.slip == 0.0 else replace(self, slip=0.0, _cache={})

    @cached_property
    def cost_rows(self) -> list[list[float]]:
        """`cost` as Python lists: indexing numpy per step costs more than a logic step."""
        return self.cost.tolist()

    def white_detours_pay(self) -> bool:
        """Whether hopping over a white cell can beat a direct move (then Held-Karp over the
        black cells alone is not the optimum): v_b + cheapest move < dearest move."""
        off = ~np.eye(self.n_cells, dtype=bool)
        if not off.any():
            return False
        return bool(self.v_b + self.cost[off].min() < self.cost[off].max())

    @cached_property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """Per cell, its 4-neighbours on the board (up, down, left, right)."""
        return four_neighbours(self.board)

    @cached_property
    def landing(self) -> np.ndarray:
        """(n, n) probabilities: landing[a, b] = P(the pointer lands on b | sent to a)."""
        w = slip_landing(neighbour_matrix(self.neighbours), self.slip)
        w.setflags(write=False)
        return w

    def landed(self, action: int, seed: int, step: int) -> int:
        """The cell the `step`-th real action (from 0) of a run seeded `seed` lands on when
        sent to `action`. A pure function of (seed, step, action): a resumed run draws the
        slips the uninterrupted one would have, with nothing to checkpoint but the count."""
        if self.slip == 0.0 or unit_draw(seed, step, 0) >= self.slip:
            return action
        near = self.neighbours[action]
        return near[int(unit_draw(seed, step, 1) * len(near))] if near else action

    def memo(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        """A solver's result for this task, computed once (a task never changes)."""
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def describe(self) -> dict[str, object]:
        """The task as JSON-able fields (the table itself goes to a CSV file)."""
        return {"cost": self.cost_source, "slip": self.slip, "v_b": self.v_b}


def task_for(board: Board, v_b: float | None, task: Task | None) -> Task:
    """The task a back end on `board` answers with: `task` (an explicit `v_b` must agree
    with it), or TASK.md's default with `v_b`."""
    if task is None:
        return Task.default(board, v_b)
    if v_b is not None and float(v_b) != task.v_b:
        raise ValueError(f"v_b {v_b} differs from the task's {task.v_b}")
    if (task.board.rows, task.board.cols) != (board.rows, board.cols):
        raise BoardSpecError(
            f"the task is for a {task.board.rows}x{task.board.cols} board, "
            f"not {board.rows}x{board.cols}"
        )
    return task


@cache
def _default_task(rows: int, cols: int, v_b: float | None) -> Task:
    return Task.make(Board(rows, cols), v_b)


_MASK = (1 << 64) - 1


def _splitmix64(x: int) -> int:
    """One step of SplitMix64 (Steele, Lea and Flood 2014): a well-mixed 64-bit hash."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def unit_draw(seed: int, step: int, stream: int) -> float:
    """A uniform number in [0, 1) from (seed, step, stream) alone (counter-based)."""
    x = 0
    seed = int(seed)
    while True:  # fold seeds of any size, 64 bits at a time
        x = _splitmix64(x ^ (seed & _MASK))
        seed >>= 64
        if not seed:
            break
    x = _splitmix64(_splitmix64(x ^ int(step)) ^ int(stream))
    return (x >> 11) / float(1 << 53)


def check_cost_table(cost: np.ndarray, board: Board, name: str = "cost table") -> np.ndarray:
    """A copy of `cost` as an (n, n) float table with a zero diagonal, or a one-line error."""
    n = board.n_cells
    try:
        table = np.array(cost, dtype=float)
    except (TypeError, ValueError):
        raise CostTableError(f"{name}: not a table of numbers") from None
    if table.shape != (n, n):
        raise CostTableError(
            f"{name}: must be {n} x {n} for a {board.rows}x{board.cols} board "
            f"(n = rows*cols), got shape {'x'.join(map(str, table.shape))}"
        )
    off = ~np.eye(n, dtype=bool)
    if not np.all(np.isfinite(table[off])):
        i, j = np.argwhere(~np.isfinite(table) & off)[0]
        raise CostTableError(f"{name}: entry ({i}, {j}) is not finite: {table[i, j]}")
    if np.any(table[off] <= 0):
        i, j = np.argwhere((table <= 0) & off)[0]
        raise CostTableError(f"{name}: entry ({i}, {j}) must be positive, got {table[i, j]}")
    np.fill_diagonal(table, 0.0)
    return table


def parse_cost_table(text: str, board: Board, name: str = "cost table") -> np.ndarray:
    """Plain CSV: n lines of n comma-separated numbers, no header (blank lines skipped);
    line = from cell, column = to cell. Errors name the line as the file numbers it."""
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]
    n = board.n_cells
    if len(lines) != n:
        raise CostTableError(
            f"{name}: expected {n} lines (n = rows*cols for a {board.rows}x{board.cols} "
            f"board), got {len(lines)}"
        )
    rows = []
    for number, line in lines:
        fields = [f.strip() for f in line.split(",")]
        if len(fields) != n:
            raise CostTableError(
                f"{name}: line {number} has {len(fields)} comma-separated numbers, expected {n}"
            )
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_number(f))
            raise CostTableError(f"{name}: line {number}: {bad!r} is not a number") from None
    return check_cost_table(np.array(rows), board, name)


def read_cost_table(path: Path, board: Board) -> np.ndarray:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's byte-order mark is no number
    except FileNotFoundError:
        raise CostTableError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CostTableError(f"{path}: not readable ({exc})") from None
    return parse_cost_table(text, board, str(path))


def format_cost_table(cost: np.ndarray) -> str:
    """The CSV text `parse_cost_table` reads back bit for bit (floats written with repr)."""
    return "".join(",".join(repr(float(x)) for x in row) + "\n" for row in np.asarray(cost))


def table_digest(cost: np.ndarray) -> str:
    """SHA-256 of the table's CSV text: a run folder's table must be the one it ran on."""
    return hashlib.sha256(format_cost_table(cost).encode()).hexdigest()


def task_fields(task: Task) -> dict[str, object]:
    """A run config's task fields (`task_from_config` reads them back): the cost source,
    the slip and, for a table, the file in the run folder that holds it and its digest."""
    table = task.cost_source != "eq9"
    return {
        "cost": task.cost_source,
        "slip": task.slip,
        "cost_table": TABLE_FILE if table else None,
        "cost_table_sha256": table_digest(task.cost) if table else None,
    }


def task_from_config(config: Mapping[str, Any], board: Board, folder: Path) -> Task:
    """The task a run config describes (runs from before task variants: eq. 9, no slip); its
    fields as `learning.runs.check_config` checked them (`read_config`)."""
    source = config.get("cost", "eq9")
    slip = config.get("slip", 0.0)
    cost = None
    if source != "eq9":
        if config.get("cost_table") != TABLE_FILE:
            raise CostTableError(f"{folder}: cost {source!r} needs cost_table {TABLE_FILE!r}")
        cost = read_cost_table(Path(folder) / TABLE_FILE, board)
        if table_digest(cost) != config.get("cost_table_sha256"):
            raise CostTableError(f"{Path(folder) / TABLE_FILE}: not the table this run used")
    return Task.make(board, config.get("v_b"), cost=cost, slip=slip, cost_source=source)


def random_cost_table(
    board: Board, rng: np.random.Generator, low: float = 1.0, high: float = 10.0
) -> np.ndarray:
    """Position-dependent costs drawn uniformly in [low, high): no structure to find."""
    return check_cost_table(rng.uniform(low, high, (board.n_cells, board.n_cells)), board)


def scaled_to_eq9(table: np.ndarray, board: Board) -> np.ndarray:
    """`table` scaled so its mean over moves between distinct cells equals eq. 9's."""
    off = ~np.eye(board.n_cells, dtype=bool)
    table = check_cost_table(table, board)
    return table * (board.sq_dist[off].mean() / table[off].mean())


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
