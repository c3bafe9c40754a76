"""Hover and touch joint angles for every board cell, solved once and cached.

A move is lift -> transfer above the target -> descend, so each cell needs two IK waypoints:
the tip ~2 cm above the cell and ~1 mm pressed into it. Tables are cached in memory and,
when asked, on disk, keyed by a hash of the arm's geometry, the cell centres and the solver
settings, so a changed model or board never reuses stale angles.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ik.crosscheck import Solver

HOVER_HEIGHT = 0.02  # m above the cell surface
PRESS_DEPTH = 0.001  # m the tip sphere sinks into the cell
MAX_ERROR_MM = 1.0  # a cell the arm misses by more than this is unreachable
CACHE_VERSION = b"cell-table-v1"

_memory: dict[str, CellTable] = {}


class UnreachableCellError(ValueError):
    """A board cell the arm cannot reach within MAX_ERROR_MM (or within limits)."""


@dataclass(frozen=True, eq=False)
class CellTable:
    hover: np.ndarray  # (n_cells, n_joints)
    touch: np.ndarray  # (n_cells, n_joints)
    hover_targets: np.ndarray  # (n_cells, 3) tip site targets, world metres
    touch_targets: np.ndarray  # (n_cells, 3)
    error_mm: np.ndarray  # (n_cells, 2): hover, touch, by forward kinematics
    key: str

    @property
    def n_cells(self) -> int:
        return len(self.hover)


def cell_targets(
    centres: np.ndarray,
    tip_radius: float,
    hover_height: float = HOVER_HEIGHT,
    press_depth: float = PRESS_DEPTH,
) -> tuple[np.ndarray, np.ndarray]:
    """Tip-site targets (hover, touch) for cell surface centres (the site is the sphere's
    centre, so touching puts it one radius above the surface, less the press depth)."""
    centres = np.asarray(centres, dtype=float)
    up = np.array([0.0, 0.0, 1.0])
    return (
        centres + up * (tip_radius + hover_height),
        centres + up * (tip_radius - press_depth),
    )


def table_key(solver: Solver, hover_targets: np.ndarray, touch_targets: np.ndarray) -> str:
    digest = hashlib.sha256(CACHE_VERSION)
    digest.update(solver.kin.fingerprint())
    digest.update(type(solver).__name__.encode())
    digest.update(repr(getattr(solver, "config", None)).encode())
    digest.update(np.ascontiguousarray(hover_targets).tobytes())
    digest.update(np.ascontiguousarray(touch_targets).tobytes())
    return digest.hexdigest()


def build_cell_table(
    solver: Solver,
    centres: np.ndarray,
    *,
    tip_radius: float,
    hover_height: float = HOVER_HEIGHT,
    press_depth: float = PRESS_DEPTH,
    max_error_mm: float = MAX_ERROR_MM,
    labels: Sequence[str] | None = None,
    cache_dir: Path | None = None,
) -> CellTable:
    """Solve (or load) hover and touch angles for every cell; raise naming a missed cell.

    Hover of cell i is seeded with hover of cell i-1 (home for the first), touch with its own
    hover, so neighbouring cells get neighbouring arm postures.
    """
    hover_t, touch_t = cell_targets(centres, tip_radius, hover_height, press_depth)
    key = table_key(solver, hover_t, touch_t)
    table = _memory.get(key)
    if table is None and cache_dir is not None:
        table = _load(cache_dir, key, len(hover_t), solver.kin.n_joints)
    if table is None:
        table = _solve(solver, hover_t, touch_t, key, max_error_mm, labels)
        if cache_dir is not None:
            _save(cache_dir, table)
    _memory[key] = table
    return table


def clear_memory_cache() -> None:
    _memory.clear()


def _solve(
    solver: Solver,
    hover_t: np.ndarray,
    touch_t: np.ndarray,
    key: str,
    max_error_mm: float,
    labels: Sequence[str] | None,
) -> CellTable:
    kin = solver.kin
    n = len(hover_t)
    hover = np.zeros((n, kin.n_joints))
    touch = np.zeros((n, kin.n_joints))
    errors = np.zeros((n, 2))
    seed = None
    for i in range(n):
        for j, (target, out) in enumerate(((hover_t[i], hover), (touch_t[i], touch))):
            result = solver.solve(target, seed if j == 0 else hover[i])
            if result.error_mm > max_error_mm or not result.converged:
                name = labels[i] if labels else f"cell {i}"
                what = "hover" if j == 0 else "touch"
                raise UnreachableCellError(
                    f"{name} is unreachable: {what} target {np.round(target, 4).tolist()} "
                    f"missed by {result.error_mm:.2f} mm (tilt {result.tilt_deg:.1f} deg)"
                )
            out[i] = result.q
            errors[i, j] = result.error_mm
        seed = hover[i]
    return CellTable(hover, touch, hover_t, touch_t, errors, key)


def _path(cache_dir: Path, key: str) -> Path:
    return Path(cache_dir) / f"cell_table_{key[:24]}.npz"


def _load(cache_dir: Path, key: str, n_cells: int, n_joints: int) -> CellTable | None:
    path = _path(cache_dir, key)
    if not path.exists():
        return None
    shapes = {
        "hover": (n_cells, n_joints),
        "touch": (n_cells, n_joints),
        "hover_targets": (n_cells, 3),
        "touch_targets": (n_cells, 3),
        "error_mm": (n_cells, 2),
    }
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            arrays = {name: data[name] for name in shapes}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None  # a damaged cache file is rebuilt, never trusted
    for name, shape in shapes.items():
        a = arrays[name]
        if a.shape != shape or a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            return None
    return CellTable(**arrays, key=key)


def _save(cache_dir: Path, table: CellTable) -> None:
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=cache_dir, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(
                f,
                hover=table.hover,
                touch=table.touch,
                hover_targets=table.hover_targets,
                touch_targets=table.touch_targets,
                error_mm=table.error_mm,
                key=np.array(table.key),
            )
        os.replace(tmp, _path(cache_dir, table.key))
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
