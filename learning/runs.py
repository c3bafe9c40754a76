"""Run folders: the hand-over from `minarm train` to policy, render, replay and plots.

    RUN_DIR/config.json    what was trained: board, start rule, agent name and parameters
    RUN_DIR/episodes.csv   one row per episode (EpisodeRecord fields)
    RUN_DIR/agent.npz      the agent's arrays (no pickle), plus `agent_name`
    RUN_DIR/checkpoint.npz agent arrays + loop state + record counts, in one file (resume)
    RUN_DIR/summary.json   the summary `minarm train --json` prints

Every file is written to a temporary file in the same folder and moved into place, so a
reader never sees half a file; the records (episodes.csv and any per-action log) are
append-only. The checkpoint is one file so that agent and loop can never come from
different moments; records written after it are cut back to the row counts it stores when
a run resumes (`learning.lifecycle` runs a folder from creation to its summary).

Everything read back is checked before use: config.json field by field (`read_config`), an
NPZ member's header against the bytes the member holds, before numpy allocates anything.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import platform
import subprocess
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from learning.agents import Agent, make_agent
from learning.agents.base import require_array
from learning.board import Board, BoardSpecError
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
RESUMABLE_FIELDS = ("actions", "checkpoint_every", "checkpoint_seconds")
# All NPZ members together may claim at most this many bytes (no learner state comes near).
MAX_NPZ_BYTES = 1 << 31
NPY_MAGIC, ZIP_MAGIC = b"\x93NUMPY", b"PK\x03\x04"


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


def _check_members(path: Path) -> None:
    """Each .npy member's header must describe exactly the bytes the member holds, and all
    of them together at most MAX_NPZ_BYTES: a crafted header cannot make numpy allocate
    what the file does not contain."""
    with open(path, "rb") as f:
        magic = f.read(len(ZIP_MAGIC))
    if magic.startswith(NPY_MAGIC[: len(magic)]) and magic:
        raise ValueError("a single array, not an archive of arrays")
    if magic != ZIP_MAGIC:
        raise ValueError("not a zip archive")
    size = path.stat().st_size
    claimed = 0
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            claimed += info.file_size
            if claimed > MAX_NPZ_BYTES:
                raise ValueError(f"its members claim more than {MAX_NPZ_BYTES} bytes")
            if info.compress_type == zipfile.ZIP_STORED and info.file_size > size:
                raise ValueError(f"member {info.filename!r} claims more bytes than the file has")
            if not info.filename.endswith(".npy"):
                continue  # np.load hands such members back as bytes; refused below
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(member)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(member)
                else:
                    raise ValueError(f"member {info.filename!r}: .npy version {version}")
                header = member.tell()
            if dtype.hasobject:
                raise ValueError(f"member {info.filename!r} holds Python objects")
            nbytes = math.prod(shape) * dtype.itemsize
            if header + nbytes != info.file_size:
                raise ValueError(
                    f"member {info.filename!r} claims a {shape} {dtype} array "
                    f"({nbytes} bytes) but holds {info.file_size - header}"
                )


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an NPZ file, never unpickling; a damaged file is one RunFolderError."""
    try:
        _check_members(path)
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, MemoryError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise RunFolderError(f"{path}: not a valid NPZ file ({message})") from None
    foreign = sorted(k for k, v in arrays.items() if not isinstance(v, np.ndarray))
    if foreign:  # np.load hands back members that are not .npy files as raw bytes
        raise RunFolderError(f"{path}: not a valid NPZ file (member {foreign[0]!r} is no array)")
    return arrays


def episode_row(r: EpisodeRecord) -> list[str]:
    """One episodes.csv row; floats with repr, so they read back bit for bit."""
    return [
        str(r.episode),
        str(r.real_actions),
        str(r.steps),
        repr(r.ret),
        repr(r.n_s),
        repr(r.l_t),
        str(r.start_position),
        str(r.start_black),
        str(int(r.complete)),
    ]


def write_episodes(path: Path, records: Iterable[EpisodeRecord]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(EPISODE_FIELDS)
    writer.writerows(episode_row(r) for r in records)
    write_atomic(path, buf.getvalue().encode())


def iter_episodes(path: Path) -> Iterator[EpisodeRecord]:
    """The rows of an episodes CSV one at a time (memory does not grow with the file)."""
    try:
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                yield EpisodeRecord(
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
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, KeyError, TypeError, ValueError, csv.Error) as exc:
        raise RunFolderError(f"{path}: not an episodes CSV ({exc})") from None


def read_episodes(path: Path) -> list[EpisodeRecord]:
    return list(iter_episodes(path))


def save_agent(path: Path, agent: Agent) -> None:
    write_npz(path, {**agent.state_arrays(), "agent_name": np.array(agent.name)})


# --- config.json ---------------------------------------------------------------------


def _integer(minimum: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= minimum


def _number(positive: bool) -> Callable[[Any], bool]:
    def check(v: Any) -> bool:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
        return v > 0 if positive else v >= 0

    return check


def _cell(v: Any) -> bool:
    return v is None or (isinstance(v, list) and len(v) == 2 and all(map(_integer(0), v)))


# What each config.json field must be: (check, what the message says it must be). A field a
# later version adds gets its line here, and every command that reads a run folder checks it.
CONFIG_FIELDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "backend": (lambda v: v in ("logic", "mujoco"), "logic or mujoco"),
    "board": (lambda v: isinstance(v, str) and bool(v.strip()), "a board spec"),
    "rows": (_integer(1), "an integer >= 1"),
    "cols": (_integer(1), "an integer >= 1"),
    "start": (_cell, "null or [row, column]"),
    "random_starts": (lambda v: isinstance(v, bool), "true or false"),
    "agent": (lambda v: isinstance(v, str) and bool(v.strip()), "a learner's name"),
    "agent_params": (lambda v: isinstance(v, dict), "an object"),
    "seed": (_integer(0), "an integer >= 0"),
    "actions": (_integer(0), "an integer >= 0"),
    "checkpoint_every": (_integer(0), "an integer >= 0"),
    "checkpoint_seconds": (_number(False), "a finite number >= 0"),
    "v_b": (_number(False), "a finite number >= 0"),
    "move_time": (_number(True), "a finite number > 0"),
    "control_hz": (_number(True), "a finite number > 0"),
}
AGENT_FIELDS = ("agent", "agent_params", "rows", "cols", "seed")  # what rebuilds the agent
RUN_FIELDS = (*AGENT_FIELDS, "backend", "board", "start", "random_starts", "actions", "v_b")


def check_config(config: Mapping[str, Any], path: Path, required: Iterable[str] = ()) -> None:
    """Every known field of the right type (and the `required` ones there); the board spec
    agreeing with rows and cols, the start on it. One RunFolderError naming the field."""
    for key in required:
        if key not in config:
            raise RunFolderError(f"{path}: lacks the field {key!r}")
    for key, (ok, want) in CONFIG_FIELDS.items():
        if key in config and not ok(config[key]):
            raise RunFolderError(f"{path}: {key} must be {want}, got {config[key]!r}")
    if "board" in config:
        try:
            board = Board.from_spec(config["board"])
            if config.get("start") is not None:
                board.index(*config["start"])
        except BoardSpecError as exc:
            raise RunFolderError(f"{path}: {exc}") from None
        for key in ("rows", "cols"):
            if key in config and config[key] != getattr(board, key):
                raise RunFolderError(f"{path}: {key} {config[key]} does not match the board")


def read_config(run_dir: Path, required: Iterable[str] = AGENT_FIELDS) -> dict[str, Any]:
    """config.json of a run folder, checked (`check_config`); what every command reads."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: not a run folder")
    config = read_json(run_dir / CONFIG)
    check_config(config, run_dir / CONFIG, required)
    return config


def _config_agent(run_dir: Path, config: Mapping[str, Any]) -> Agent:
    """A fresh agent as the run folder's (checked) config describes it."""
    board = Board(config["rows"], config["cols"])
    try:
        return make_agent(config["agent"], board, config["seed"], **config["agent_params"])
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
    config = read_config(run_dir)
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


def checkpoint_arrays(
    agent: Agent, loop: LoopState, config: Mapping[str, Any], rows: Mapping[str, int]
) -> dict[str, np.ndarray]:
    """What checkpoint.npz holds: fresh arrays, so another thread may write them."""
    arrays: dict[str, np.ndarray] = {
        "format": np.array(CHECKPOINT_FORMAT),
        "config_digest": np.array(config_digest(config)),
        "agent_name": np.array(agent.name),
    }
    arrays.update({f"agent/{k}": v for k, v in agent.state_arrays().items()})
    arrays.update({f"loop/{k}": v for k, v in loop.to_arrays().items()})
    arrays.update({f"rows/{k}": np.array(n, dtype=np.int64) for k, n in rows.items()})
    return arrays


def save_checkpoint(
    path: Path,
    agent: Agent,
    loop: LoopState,
    config: Mapping[str, Any],
    rows: Mapping[str, int],
) -> None:
    write_npz(path, checkpoint_arrays(agent, loop, config, rows))


def load_checkpoint(run_dir: Path) -> tuple[Checkpoint, dict[str, Any]]:
    """The run folder's last checkpoint, checked to belong to its config."""
    run_dir = Path(run_dir)
    config = read_config(run_dir, RUN_FIELDS)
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
