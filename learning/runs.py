"""Run folders: the hand-over from `minarm train` to policy, render, replay and plots.

    RUN_DIR/config.json    what was trained: board, start rule, agent name and parameters
    RUN_DIR/episodes.csv   one row per episode (EpisodeRecord fields)
    RUN_DIR/agent.npz      the agent's arrays (no pickle), plus `agent_name`
    RUN_DIR/loop.npz       the training loop's state (resume)
    RUN_DIR/summary.json   the summary `minarm train --json` prints

Every file is written to a temporary file in the same folder and moved into place, so a
reader never sees half a file.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from learning.agents import Agent, make_agent
from learning.board import Board
from learning.training import EPISODE_FIELDS, EpisodeRecord, LoopState

CONFIG, EPISODES, AGENT, LOOP, SUMMARY = (
    "config.json",
    "episodes.csv",
    "agent.npz",
    "loop.npz",
    "summary.json",
)


class RunFolderError(ValueError):
    """A run folder or file that is missing, foreign or damaged."""


def write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, obj: Any) -> None:
    write_atomic(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def read_json(path: Path) -> dict[str, Any]:
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(obj, dict):
        raise RunFolderError(f"{path}: expected a JSON object")
    return obj


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_atomic(path, buf.getvalue())


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an NPZ file, never unpickling; a damaged file is one RunFolderError."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise RunFolderError(f"{path}: not a valid NPZ file ({message})") from None


def write_episodes(path: Path, records: Iterable[EpisodeRecord]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(EPISODE_FIELDS)
    for r in records:
        writer.writerow(
            [
                r.episode,
                r.real_actions,
                r.steps,
                repr(r.ret),
                repr(r.n_s),
                repr(r.l_t),
                r.start_position,
                r.start_black,
                int(r.complete),
            ]
        )
    write_atomic(path, buf.getvalue().encode())


def read_episodes(path: Path) -> list[EpisodeRecord]:
    try:
        rows = list(csv.DictReader(io.StringIO(path.read_text())))
        return [
            EpisodeRecord(
                episode=int(row["episode"]),
                real_actions=int(row["real_actions"]),
                steps=int(row["steps"]),
                ret=float(row["ret"]),
                n_s=float(row["n_s"]),
                l_t=float(row["l_t"]),
                start_position=int(row["start_position"]),
                start_black=int(row["start_black"]),
                complete=bool(int(row["complete"])),
            )
            for row in rows
        ]
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise RunFolderError(f"{path}: not an episodes CSV ({exc})") from None


def save_agent(path: Path, agent: Agent) -> None:
    write_npz(path, {**agent.state_arrays(), "agent_name": np.array(agent.name)})


def load_agent(run_dir: Path) -> tuple[Agent, dict[str, Any]]:
    """Rebuild the trained agent of a run folder from its config and arrays."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: not a run folder")
    config = read_json(run_dir / CONFIG)
    try:
        name = str(config["agent"])
        params = dict(config["agent_params"])
        board = Board(int(config["rows"]), int(config["cols"]))
        seed = int(config["seed"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RunFolderError(f"{run_dir / CONFIG}: missing or bad field ({exc})") from None
    arrays = read_npz(run_dir / AGENT)
    stored = arrays.pop("agent_name", None)
    if stored is None or stored.dtype.kind != "U" or str(stored) != name:
        raise RunFolderError(f"{run_dir / AGENT}: not the state of a {name!r} agent")
    agent = make_agent(name, board, seed, **params)
    try:
        agent.load_arrays(arrays)
    except ValueError as exc:
        raise RunFolderError(f"{run_dir / AGENT}: {exc}") from None
    return agent, config


def save_loop(path: Path, loop: LoopState) -> None:
    write_npz(path, loop.to_arrays())


def load_loop(path: Path) -> LoopState:
    try:
        return LoopState.from_arrays(read_npz(path))
    except RunFolderError:
        raise
    except ValueError as exc:
        raise RunFolderError(f"{path}: {exc}") from None
