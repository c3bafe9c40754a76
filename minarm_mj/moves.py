"""moves.csv in a run folder: what the arm did on every real action, one row each.

Columns: real_action (1-based), episode, step (1-based within the episode), commanded,
touched (-1 = a miss), settled (0/1), move_time (simulated s), force (N), then the joint
angles at touch (q_<joint>, rad). Floats are written with repr, so they read back bit for bit.

`minarm train` writes it append-only (a `learning.lifecycle.RecordLog`), flushed before
every checkpoint; a resumed run first cuts it back to the rows its checkpoint counted, so
rows of actions the checkpoint does not know (or a half-written last line) never survive a
crash.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from learning.runs import RunFolderError
from minarm_mj.simulator import CellMove

MOVES = "moves.csv"
FIXED = ("real_action", "episode", "step", "commanded", "touched", "settled", "move_time", "force")


def header(joint_names: Sequence[str]) -> list[str]:
    return [*FIXED, *(f"q_{j}" for j in joint_names)]


def move_row(real_action: int, episode: int, step: int, move: CellMove) -> list[str]:
    return [
        str(real_action),
        str(episode),
        str(step),
        str(-1 if move.commanded is None else move.commanded),
        str(-1 if move.touched is None else move.touched),
        str(int(move.settled)),
        repr(move.move_time),
        repr(move.force),
        *(repr(float(x)) for x in move.q),
    ]


def _read_lines(path: Path) -> list[str]:
    try:
        return path.read_text().splitlines(keepends=True)
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path}: not readable ({exc})") from None


@dataclass(frozen=True)
class MoveTable:
    """moves.csv as arrays (one entry per real action)."""

    real_action: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    commanded: np.ndarray
    touched: np.ndarray  # -1 = miss
    settled: np.ndarray
    move_time: np.ndarray
    force: np.ndarray
    q: np.ndarray  # (n, n_joints)

    @property
    def misses(self) -> int:
        return int((self.touched < 0).sum())

    @property
    def wrong_cells(self) -> int:
        return int(((self.touched >= 0) & (self.touched != self.commanded)).sum())

    def episode_actions(self, episode: int) -> list[int]:
        return self.commanded[self.episode == episode].tolist()


def read_moves(path: Path) -> MoveTable:
    text = "".join(_read_lines(Path(path)))
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or tuple(rows[0][: len(FIXED)]) != FIXED:
        raise RunFolderError(f"{path}: not a moves record")
    width = len(rows[0])
    body = rows[1:]
    try:
        if any(len(r) != width for r in body):
            raise ValueError("a row has the wrong number of columns")
        a = np.array(body, dtype=float).reshape(len(body), width)
    except ValueError as exc:
        raise RunFolderError(f"{path}: not a moves record ({exc})") from None
    ints = a[:, :6].astype(np.int64)
    return MoveTable(*(ints[:, i] for i in range(6)), a[:, 6], a[:, 7], a[:, 8:])
