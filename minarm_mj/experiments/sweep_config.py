"""The sweep grid: a TOML file read into grid cells and, per seed, `minarm train` runs.

    seeds = 10                 # 10 -> seeds 0..9; or a list such as [0, 4, 7]
    actions = 1000             # real actions per run; a list makes it a grid axis
    backend = "logic"          # "logic" or "mujoco"; a list makes it a grid axis
    train_args = []            # extra `minarm train` arguments, passed on as they are
    plots = false              # per-run plots from train (`minarm report` draws the sweep's)
    checkpoint_every = 0       # train's --checkpoint-every N; 0 (default): at start and end
                               # only, so a killed run is rerun from scratch
    cost = "eq9"               # task variants, each a grid axis when a list: "eq9",
                               # "arm-time" or a cost table "FILE.csv" (train's --cost-table)
    slip = 0.0                 # train's --slip P

    [[agent]]
    name = "sarsa"
    params = { epsilon = 0.05 }        # fixed hyper-parameters
    grid = { alpha = [0.1, 0.5] }      # every list here is one grid axis

    [[board]]                          # a fixed configuration: protocol (a)
    spec = "BW/WB/BW/WB"
    start = [3, 0]                     # or "3,0"
    [[board]]                          # a random configuration per seed: `black` black
    rows = 6                           # cells and a start cell off them, drawn from the
    cols = 6                           # seed, so every learner meets the same boards
    black = 12
    [[board]]                          # random starts: protocol (b)
    rows = 4
    cols = 2
    random_starts = true               # (no start: rows and cols colour no cell to track)

The grid is agents (with their hyper-parameter grids) x boards x back ends x actions; each
cell runs once per seed, at most MAX_RUNS runs in all (counted before any is enumerated),
on boards of at most `learning.board.MAX_CELLS` cells. Structure and types are checked here,
each mistake one line naming its key; what only `minarm train` can judge (an unknown agent,
a bad board spec, a start off the board) fails that cell's runs, which the sweep records
and goes past. A new top-level key or [[board]] key is one entry in TOP_KEYS / BOARD_KEYS
and its reading in `parse_plan` / `_board`.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import random
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from learning.board import MAX_CELLS

BACKENDS = ("logic", "mujoco")
TOP_KEYS = {
    "seeds",
    "actions",
    "backend",
    "train_args",
    "plots",
    "checkpoint_every",
    "agent",
    "board",
    "cost",
    "slip",
}
AGENT_KEYS = {"name", "params", "grid"}
BOARD_KEYS = {"spec", "start", "rows", "cols", "black", "random_starts"}
MAX_SEEDS = 100_000
MAX_RUNS = 100_000  # grid cells x seeds; more would be weeks of runs and a huge folder
SET_BY_SWEEP = (  # train options that the grid and the seed set
    "--agent",
    "--backend",
    "--board",
    "--start",
    "--random-starts",
    "--rows",
    "--cols",
    "--param",
    "--actions",
    "--seed",
    "--out",
    "--resume",
    "--checkpoint-every",
    "--no-plots",
    "--cost",
    "--cost-table",
    "--slip",
)

Scalar = bool | int | float | str


class SweepConfigError(ValueError):
    """A sweep file that cannot be read as a grid; the message names the key."""


@dataclass(frozen=True)
class Cell:
    """One grid cell: every setting of a run except its seed."""

    agent: str
    params: dict[str, Scalar]
    board: dict[str, Any]  # the [[board]] table, normalised (start as [r, c])
    backend: str
    actions: int
    train_args: tuple[str, ...]
    cost: str = "eq9"  # "eq9", "arm-time" or a cost table file
    slip: float = 0.0

    def key(self) -> dict[str, Any]:
        key = {
            "agent": self.agent,
            "params": self.params,
            "board": self.board,
            "backend": self.backend,
            "actions": self.actions,
            "train_args": list(self.train_args),
        }
        # only when set, so that the ids of cells from before task variants stay as they were
        if self.cost != "eq9":
            key["cost"] = self.cost
        if self.slip:
            key["slip"] = self.slip
        return key

    @property
    def id(self) -> str:
        """Stable across edits of the file: a hash of the cell's settings, readable prefix."""
        digest = hashlib.sha1(json.dumps(self.key(), sort_keys=True).encode()).hexdigest()[:8]
        return f"{_slug(self.agent)}-{self.board['rows']}x{self.board['cols']}-{digest}"

    @property
    def label(self) -> str:
        b = self.board
        if "spec" in b:
            where = f"{b['spec']} @{b['start'][0]},{b['start'][1]}"
        elif "black" in b:
            where = f"{b['rows']}x{b['cols']}, {b['black']} black (random per seed)"
        else:
            where = f"{b['rows']}x{b['cols']} random starts"
        params = "".join(f" {k}={v}" for k, v in sorted(self.params.items()))
        task = "" if self.cost == "eq9" else f" | cost {self.cost}"
        task += f" | slip {self.slip:g}" if self.slip else ""
        return f"{self.agent}{params} | {where} | {self.backend} | K={self.actions}{task}"


@dataclass(frozen=True)
class RunJob:
    """One `minarm train` run; `error` set means it cannot even be set up (recorded as is)."""

    cell_id: str
    seed: int
    run_dir: str
    argv: tuple[str, ...]  # train's arguments, without --out
    error: str | None = None


@dataclass(frozen=True)
class SweepPlan:
    source: dict[str, Any]  # the file as read
    cells: tuple[Cell, ...]
    seeds: tuple[int, ...]

    def jobs(self, out: Path) -> list[RunJob]:
        return [make_job(cell, seed, out) for cell in self.cells for seed in self.seeds]

    def to_json(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "seeds": list(self.seeds),
            "cells": [{"id": c.id, "label": c.label, **c.key()} for c in self.cells],
        }


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text.lower())[:24] or "agent"


def run_dir(out: Path, cell_id: str, seed: int) -> Path:
    return out / "runs" / cell_id / f"seed-{seed}"


# --- reading the file ------------------------------------------------------------------


def load_plan(path: Path) -> SweepPlan:
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SweepConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepConfigError(f"{path}: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepConfigError(f"{path}: not valid TOML ({exc})") from None
    return parse_plan(data)


def parse_plan(data: dict[str, Any]) -> SweepPlan:
    _unknown(data, TOP_KEYS, "")
    seeds = _seeds(data.get("seeds", 1))
    actions = [_int(v, f"actions{i}", 0) for i, v in _axis(data.get("actions", 1000), "actions")]
    backends = [
        _backend(v, f"backend{i}") for i, v in _axis(data.get("backend", "logic"), "backend")
    ]
    train_args = _train_args(data.get("train_args", []), "train_args")
    plots = data.get("plots", False)
    if not isinstance(plots, bool):
        raise SweepConfigError("plots: expected true or false")
    if not plots:
        train_args = (*train_args, "--no-plots")
    every = _int(data.get("checkpoint_every", 0), "checkpoint_every", 0)
    train_args = (*train_args, "--checkpoint-every", str(every))
    agents = [_agent(t, f"agent[{i}]") for i, t in enumerate(_tables(data, "agent"))]
    boards = [_board(t, f"board[{i}]") for i, t in enumerate(_tables(data, "board"))]
    costs = [_cost(v, f"cost{i}") for i, v in _axis(data.get("cost", "eq9"), "cost")]
    slips = [_slip(v, f"slip{i}") for i, v in _axis(data.get("slip", 0.0), "slip")]
    variants = sum(math.prod(len(axis) for axis in axes) for _, _, axes in agents)
    runs = variants * len(boards) * len(backends) * len(actions) * len(seeds)
    runs *= len(costs) * len(slips)
    if runs > MAX_RUNS:
        raise SweepConfigError(f"the grid has {runs} runs (cells x seeds); at most {MAX_RUNS}")
    cells: list[Cell] = []
    for name, params, axes in agents:
        points = ({**params, **dict(point)} for point in itertools.product(*axes))
        grid = itertools.product(points, boards, backends, actions, costs, slips)
        for variant, board, backend, k, cost, slip in grid:
            cells.append(Cell(name, variant, board, backend, k, train_args, cost, slip))
    ids = [c.id for c in cells]
    dup = next((c for c, i in zip(cells, ids, strict=True) if ids.count(i) > 1), None)
    if dup is not None:
        raise SweepConfigError(f"grid cell {dup.label!r} appears more than once")
    return SweepPlan(data, tuple(cells), seeds)


def _unknown(table: dict[str, Any], known: set[str], where: str) -> None:
    for key in table:
        if key not in known:
            raise SweepConfigError(
                f"{_where(where, key)}: unknown key; known: {', '.join(sorted(known))}"
            )


def _where(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _int(value: Any, key: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SweepConfigError(f"{key}: expected an integer, got {value!r}")
    if value < minimum:
        raise SweepConfigError(f"{key}: must be >= {minimum}, got {value}")
    return value


def _axis(value: Any, key: str) -> list[tuple[str, Any]]:
    """A scalar or a non-empty list of them, with the index text for messages."""
    if isinstance(value, list):
        if not value:
            raise SweepConfigError(f"{key}: an empty list leaves the grid empty")
        return [(f"[{i}]", v) for i, v in enumerate(value)]
    return [("", value)]


def _backend(value: Any, key: str) -> str:
    if value not in BACKENDS:
        raise SweepConfigError(f"{key}: expected one of {', '.join(BACKENDS)}, got {value!r}")
    return str(value)


def _cost(value: Any, key: str) -> str:
    """ "eq9", "arm-time" or a cost table file that exists (train checks what it holds
    against each board: a missing one would fail every run of its cells)."""
    if not isinstance(value, str) or not (
        value in ("eq9", "arm-time") or value.lower().endswith(".csv")
    ):
        raise SweepConfigError(f'{key}: expected "eq9", "arm-time" or a FILE.csv, got {value!r}')
    if value not in ("eq9", "arm-time") and not Path(value).is_file():
        raise SweepConfigError(
            f"{key}: {value}: no such file (paths are from where the sweep runs)"
        )
    return value


def _slip(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SweepConfigError(f"{key}: expected a number, got {value!r}")
    if not 0.0 <= value < 1.0:
        raise SweepConfigError(f"{key}: must lie in [0, 1), got {value}")
    return float(value)


def _seeds(value: Any) -> tuple[int, ...]:
    if isinstance(value, list):
        if not value:
            raise SweepConfigError("seeds: an empty list runs nothing")
        seeds = tuple(_int(v, f"seeds[{i}]", 0) for i, v in enumerate(value))
        if len(set(seeds)) != len(seeds):
            raise SweepConfigError("seeds: a seed is listed twice")
        return seeds
    n = _int(value, "seeds", 1)
    if n > MAX_SEEDS:
        raise SweepConfigError(f"seeds: at most {MAX_SEEDS}, got {n}")
    return tuple(range(n))


def _train_args(value: Any, key: str) -> tuple[str, ...]:
    """Extra train options; not those the grid sets, which would win over the cell's own
    (train's argparse takes the last of a repeated option, and abbreviations)."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SweepConfigError(f"{key}: expected a list of strings")
    for arg in value:
        name = arg.split("=", 1)[0]
        taken = [o for o in SET_BY_SWEEP if len(name) > 2 and o.startswith(name)]
        if taken:
            raise SweepConfigError(f"{key}: {arg!r}: {taken[0]} is set by the sweep")
    return tuple(value)


def _tables(data: dict[str, Any], key: str) -> list[dict[str, Any]]:
    tables = data.get(key)
    if tables is None:
        raise SweepConfigError(f"{key}: missing; add at least one [[{key}]] table")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise SweepConfigError(f"{key}: expected one or more [[{key}]] tables")
    return tables


def _scalar(value: Any, key: str) -> Scalar:
    if not isinstance(value, bool | int | float | str):
        raise SweepConfigError(f"{key}: expected a number, string or boolean, got {value!r}")
    return value


def _agent(
    table: dict[str, Any], where: str
) -> tuple[str, dict[str, Scalar], list[list[tuple[str, Scalar]]]]:
    """The learner's name, fixed parameters and grid axes (expanded only once counted)."""
    _unknown(table, AGENT_KEYS, where)
    name = table.get("name")
    if not isinstance(name, str) or not name.strip():
        raise SweepConfigError(f"{_where(where, 'name')}: expected the learner's name")
    fixed, grid = table.get("params", {}), table.get("grid", {})
    for key, value in (("params", fixed), ("grid", grid)):
        if not isinstance(value, dict):
            raise SweepConfigError(f"{_where(where, key)}: expected a table")
    params = {k: _scalar(v, _where(where, f"params.{k}")) for k, v in fixed.items()}
    axes: list[list[tuple[str, Scalar]]] = []
    for k, values in grid.items():
        key = _where(where, f"grid.{k}")
        if k in params:
            raise SweepConfigError(f"{key}: also set in params")
        if not isinstance(values, list) or not values:
            raise SweepConfigError(f"{key}: expected a non-empty list of values")
        axes.append([(k, _scalar(v, f"{key}[{i}]")) for i, v in enumerate(values)])
    return name.strip(), params, axes


def _start(value: Any, key: str) -> list[int]:
    if isinstance(value, str):
        parts = value.split(",")
        try:
            value = [int(p) for p in parts]
        except ValueError:
            raise SweepConfigError(f'{key}: expected "R,C" or [R, C], got {value!r}') from None
    if not isinstance(value, list) or len(value) != 2:
        raise SweepConfigError(f'{key}: expected "R,C" or [R, C], got {value!r}')
    return [_int(v, key, 0) for v in value]


def _cells(n: int, where: str) -> None:
    if n > MAX_CELLS:
        raise SweepConfigError(f"{where}: a board of {n} cells; boards hold at most {MAX_CELLS}")


def _board(table: dict[str, Any], where: str) -> dict[str, Any]:
    _unknown(table, BOARD_KEYS, where)
    out: dict[str, Any] = {}
    if "start" in table:
        out["start"] = _start(table["start"], _where(where, "start"))
    for key in ("rows", "cols"):
        if key in table:
            out[key] = _int(table[key], _where(where, key), 1)
    random_starts = table.get("random_starts", False)
    if not isinstance(random_starts, bool):
        raise SweepConfigError(f"{_where(where, 'random_starts')}: expected true or false")
    if "spec" in table:
        spec = table["spec"]
        if not isinstance(spec, str):
            raise SweepConfigError(f"{_where(where, 'spec')}: expected a board spec string")
        for key in ("rows", "cols", "black", "random_starts"):
            if key in table:
                raise SweepConfigError(f"{_where(where, key)}: not with spec (spec sets the board)")
        if "start" not in out:
            raise SweepConfigError(f"{_where(where, 'start')}: a spec board needs its start cell")
        rows = spec.strip().split("/")
        _cells(len(rows) * len(rows[0]), _where(where, "spec"))
        return {
            "spec": spec.strip(),
            "start": out["start"],
            "rows": len(rows),
            "cols": len(rows[0]),
        }
    for key in ("rows", "cols"):
        if key not in out:
            raise SweepConfigError(
                f"{_where(where, key)}: missing; give spec and start, or rows and cols with "
                "black = N or random_starts = true"
            )
    _cells(out["rows"] * out["cols"], where)
    if "black" in table:
        if random_starts or "start" in out:
            raise SweepConfigError(
                f"{_where(where, 'black')}: a random configuration draws its own start; "
                "drop start and random_starts"
            )
        return {**out, "black": _int(table["black"], _where(where, "black"), 1)}
    if not random_starts:
        raise SweepConfigError(
            f"{_where(where, 'random_starts')}: rows and cols need black = N or "
            "random_starts = true"
        )
    if "start" in out:  # train's --start with --random-starts needs a --board spec
        raise SweepConfigError(
            f"{_where(where, 'start')}: random starts on rows and cols have no configuration "
            "for a start to track; drop start"
        )
    return {**out, "random_starts": True}


# --- from a cell and a seed to train's arguments -----------------------------------------


def random_configuration(rows: int, cols: int, black: int, seed: int) -> tuple[str, list[int]]:
    """`black` black cells and a start cell off them, drawn from the seed alone."""
    n = rows * cols
    if not 1 <= black <= n - 1:
        raise SweepConfigError(
            f"a {rows}x{cols} board holds 1 to {n - 1} black cells besides the start, not {black}"
        )
    cells = random.Random(seed).sample(range(n), black + 1)
    mask = sum(1 << c for c in cells[1:])
    spec = "/".join(
        "".join("B" if mask >> (r * cols + c) & 1 else "W" for c in range(cols))
        for r in range(rows)
    )
    return spec, list(divmod(cells[0], cols))


def train_argv(cell: Cell, seed: int) -> list[str]:
    b = cell.board
    argv = ["--agent", cell.agent, "--backend", cell.backend]
    if "spec" in b:
        argv += ["--board", b["spec"], "--start", "{},{}".format(*b["start"])]
    elif "black" in b:
        spec, start = random_configuration(b["rows"], b["cols"], b["black"], seed)
        argv += ["--board", spec, "--start", "{},{}".format(*start)]
    else:
        argv += ["--random-starts", "--rows", str(b["rows"]), "--cols", str(b["cols"])]
    for key, value in sorted(cell.params.items()):
        argv += ["--param", f"{key}={json.dumps(value)}"]
    if cell.cost == "arm-time":
        argv += ["--cost", "arm-time"]
    elif cell.cost != "eq9":
        argv += ["--cost-table", cell.cost]
    if cell.slip:
        argv += ["--slip", repr(cell.slip)]
    return [*argv, "--actions", str(cell.actions), "--seed", str(seed), *cell.train_args]


def make_job(cell: Cell, seed: int, out: Path) -> RunJob:
    folder = str(run_dir(out, cell.id, seed))
    try:
        return RunJob(cell.id, seed, folder, tuple(train_argv(cell, seed)))
    except SweepConfigError as exc:
        return RunJob(cell.id, seed, folder, (), error=str(exc))
