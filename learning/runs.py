"""Run folders: the hand-over from `minarm train` to policy, render, replay and plots.

    RUN_DIR/config.json    what was trained: board, start rule, agent name and parameters
    RUN_DIR/episodes.csv   one row per episode (EpisodeRecord fields)
    RUN_DIR/agent.npz      the agent's arrays (no pickle), plus `agent_name`
    RUN_DIR/checkpoint.npz agent arrays + loop state + record counts, in one file (resume)
    RUN_DIR/summary.json   the summary `minarm train --json` prints

Every file is written to a temporary file in the same folder and moved into place, so a
reader never sees half a file. The checkpoint is one file so that agent and loop can never
come from different moments; records written after it (episodes.csv and any append-only
log) are cut back to the row counts it stores when a run resumes.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import platform
import subprocess
import tempfile
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from learning.agents import Agent, make_agent
from learning.agents.base import require_array
from learning.board import Board
from learning.training import EPISODE_FIELDS, EpisodeRecord, LoopState

CONFIG, EPISODES, AGENT, CHECKPOINT, SUMMARY = (
    "config.json",
    "episodes.csv",
    "agent.npz",
    "checkpoint.npz",
    "summary.json",
)
CHECKPOINT_FORMAT = "minarm-checkpoint-1"
# Config fields a resumed run may change; the rest identify the run a checkpoint belongs to.
RESUMABLE_FIELDS = ("actions", "checkpoint_every")


class RunFolderError(ValueError):
    """A run folder or file that is missing, foreign or damaged."""


def write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o644)  # mkstemp's 0600 would hide results from others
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
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):  # a bare .npy file
            raise ValueError("a single array, not an archive of arrays")
        with npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise RunFolderError(f"{path}: not a valid NPZ file ({message})") from None
    foreign = sorted(k for k, v in arrays.items() if not isinstance(v, np.ndarray))
    if foreign:  # np.load hands back members that are not .npy files as raw bytes
        raise RunFolderError(f"{path}: not a valid NPZ file (member {foreign[0]!r} is no array)")
    return arrays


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


def _config_agent(run_dir: Path, config: Mapping[str, Any]) -> Agent:
    """A fresh agent as the run folder's config describes it."""
    try:
        name = str(config["agent"])
        params = dict(config["agent_params"])
        board = Board(int(config["rows"]), int(config["cols"]))
        seed = int(config["seed"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RunFolderError(f"{run_dir / CONFIG}: missing or bad field ({exc})") from None
    try:
        return make_agent(name, board, seed, **params)
    except ValueError as exc:
        raise RunFolderError(f"{run_dir / CONFIG}: {exc}") from None


def _load_into(agent: Agent, arrays: dict[str, np.ndarray], path: Path) -> None:
    stored = arrays.pop("agent_name", None)
    if stored is None or stored.dtype.kind != "U" or str(stored) != agent.name:
        raise RunFolderError(f"{path}: not the state of a {agent.name!r} agent")
    try:
        agent.load_arrays(arrays)
    except ValueError as exc:
        raise RunFolderError(f"{path}: {exc}") from None


def load_agent(run_dir: Path) -> tuple[Agent, dict[str, Any]]:
    """Rebuild the trained agent of a run folder from its config and arrays."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: not a run folder")
    config = read_json(run_dir / CONFIG)
    agent = _config_agent(run_dir, config)
    _load_into(agent, read_npz(run_dir / AGENT), run_dir / AGENT)
    return agent, config


def config_digest(config: Mapping[str, Any]) -> str:
    """What makes a checkpoint belong to a run: its config without the resumable fields."""
    fixed = {k: v for k, v in config.items() if k not in RESUMABLE_FIELDS}
    return hashlib.sha256(json.dumps(fixed, sort_keys=True).encode()).hexdigest()


@dataclass
class Checkpoint:
    agent: Agent
    loop: LoopState
    rows: dict[str, int]  # data rows of each record file at the time of the checkpoint


def save_checkpoint(
    path: Path,
    agent: Agent,
    loop: LoopState,
    config: Mapping[str, Any],
    rows: Mapping[str, int],
) -> None:
    arrays: dict[str, np.ndarray] = {
        "format": np.array(CHECKPOINT_FORMAT),
        "config_digest": np.array(config_digest(config)),
        "agent_name": np.array(agent.name),
    }
    arrays.update({f"agent/{k}": v for k, v in agent.state_arrays().items()})
    arrays.update({f"loop/{k}": v for k, v in loop.to_arrays().items()})
    arrays.update({f"rows/{k}": np.array(n, dtype=np.int64) for k, n in rows.items()})
    write_npz(path, arrays)


def load_checkpoint(run_dir: Path) -> tuple[Checkpoint, dict[str, Any]]:
    """The run folder's last checkpoint, checked to belong to its config."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: not a run folder")
    config = read_json(run_dir / CONFIG)
    path = run_dir / CHECKPOINT
    arrays = read_npz(path)

    def text(key: str) -> str:
        a = arrays.get(key)
        if a is None or a.dtype.kind != "U" or a.ndim != 0:
            raise RunFolderError(f"{path}: not a minarm checkpoint (no {key!r})")
        return str(a)

    if text("format") != CHECKPOINT_FORMAT:
        raise RunFolderError(f"{path}: unknown checkpoint format {text('format')!r}")
    if text("config_digest") != config_digest(config):
        raise RunFolderError(f"{path}: belongs to another run (its config differs)")
    agent = _config_agent(run_dir, config)
    part = {k[6:]: v for k, v in arrays.items() if k.startswith("agent/")}
    _load_into(agent, {**part, "agent_name": arrays["agent_name"]}, path)
    try:
        loop = LoopState.from_arrays({k[5:]: v for k, v in arrays.items() if k.startswith("loop/")})
        rows = {
            k[5:]: int(require_array(arrays, k, "i", ())) for k in arrays if k.startswith("rows/")
        }
    except ValueError as exc:
        raise RunFolderError(f"{path}: {exc}") from None
    if loop.real_actions < 0 or any(n < 0 for n in rows.values()):
        raise RunFolderError(f"{path}: negative counters")
    return Checkpoint(agent, loop, rows), config


def git_commit(repo: Path | None = None) -> str | None:
    """HEAD of the code's repository, '+dirty' if it has changes; None outside git."""
    where = str(repo or Path(__file__).resolve().parent)
    try:
        head = subprocess.run(
            ["git", "-C", where, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", where, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def provenance() -> dict[str, Any]:
    """What produced a result (SIM.md: store seeds, versions and git SHA with results)."""
    versions = {}
    for package in ("minarm", "numpy", "mujoco", "dm-control", "mink", "gymnasium"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return {"git_commit": git_commit(), "python": platform.python_version(), **versions}
