"""Run folders: the hand-over from `minarm train` to policy, render, replay and plots.

    RUN_DIR/config.json    what was trained: board, start rule, agent name and parameters
    RUN_DIR/episodes.csv   one row per episode (EpisodeRecord fields)
    RUN_DIR/agent.npz      the agent's arrays (no pickle), plus `agent_name`
    RUN_DIR/checkpoint.npz agent arrays + loop state + record counts, in one file (resume)
    RUN_DIR/checkpoint.synced.npz  while a run is unfinished: a recent one, fsync'd
    RUN_DIR/summary.json   the summary `minarm train --json` prints

Every file is written to a temporary file in the same folder and moved into place (or, for
the checkpoint, swapped in: `swap_in`), so a reader never sees half a file; the records
(episodes.csv and any per-action log) are append-only. The checkpoint is one file so that
agent and loop can never come from different moments; records written after it are cut
back to the row counts it stores when a run resumes (`learning.lifecycle` runs a folder
from creation to its summary).

Everything read back is checked before use: config.json field by field (`read_config`), an
NPZ member's header against the bytes the member holds, before numpy allocates anything.
"""

from __future__ import annotations

import csv
import ctypes
import functools
import hashlib
import io
import json
import math
import os
import platform
import struct
import subprocess
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from learning.agents import Agent, make_agent
from learning.agents.base import require_array
from learning.board import Board, BoardSpecError
from learning.task import COST_SOURCES, TABLE_FILE
from learning.training import EpisodeRecord, LoopState

CONFIG, EPISODES, AGENT, CHECKPOINT, SUMMARY = (
    "config.json",
    "episodes.csv",
    "agent.npz",
    "checkpoint.npz",
    "summary.json",
)
SYNCED_CHECKPOINT = "checkpoint.synced.npz"  # a recent checkpoint made durable (power loss)
CHECKPOINT_FORMAT = "minarm-checkpoint-1"
# Config fields a resumed run may change; the rest identify the run a checkpoint belongs to.
RESUMABLE_FIELDS = ("actions", "checkpoint_every", "checkpoint_seconds")
# All NPZ members together may claim at most this many bytes (no learner state comes near).
MAX_NPZ_BYTES = 1 << 31
NPY_MAGIC, ZIP_MAGIC = b"\x93NUMPY", b"PK\x03\x04"
Buffer = bytes | memoryview


class RunFolderError(ValueError):
    """A run folder or file that is missing, foreign or damaged."""


def write_atomic(path: Path, data: bytes) -> None:
    """Temp file + rename: a reader, or a process killed mid-write, sees the old file or the
    new one; fsync'd, so the new one also outlives a power loss."""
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


def swap_in(path: Path, parts: Sequence[Buffer]) -> None:
    """Put the bytes of `parts` in place of `path` in one step, like `write_atomic` but
    without its fsync (a SIGKILL cannot lose what the OS holds), for a file replaced after
    every arm episode. They are written over a spare file (SPARE, made when missing), which
    then trades names with `path` (renameat2 RENAME_EXCHANGE), so the old file is the next
    spare: no file is made or removed, and nothing is flushed (a rename over a file of
    unsynced data makes ext4 start writing it back at once, auto_da_alloc). ~0.15 ms, where
    a temp file and a rename took ~0.35 ms, more on a busy disk. Unlike write_atomic's, a
    reader that keeps the file open across the next two swaps sees it overwritten (an NPZ
    then fails its CRC checks, never mixes two versions). Without renameat2, or with no old
    file, the spare is renamed into place."""
    spare = path.with_name(SPARE.format(name=path.name))
    try:
        fd = os.open(spare, os.O_WRONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        fd = os.open(spare, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        os.fchmod(fd, 0o644)  # as write_atomic's, whatever the umask
    try:
        size = os.pwritev(fd, parts, 0)
        if size != sum(memoryview(b).nbytes for b in parts):
            raise OSError(f"{spare}: short write ({size} bytes)")
        if os.fstat(fd).st_size != size:
            os.ftruncate(fd, size)
    finally:
        os.close(fd)
    if not _exchange(spare, path):
        os.replace(spare, path)


SPARE = ".{name}.spare.tmp"  # `swap_in`'s spare file (a temporary: removed when stale)
_AT_FDCWD, _RENAME_EXCHANGE = -100, 2  # <fcntl.h>, <linux/fs.h>


@functools.cache
def _renameat2() -> Any:
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # not Linux with glibc >= 2.28
        return None
    renameat2.argtypes = (
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_uint,
    )
    renameat2.restype = ctypes.c_int
    return renameat2


def _exchange(a: Path, b: Path) -> bool:
    """Trade the names of two files in one step; False where that cannot be done (either is
    missing, no renameat2, a file system without RENAME_EXCHANGE)."""
    renameat2 = _renameat2()
    if renameat2 is None:
        return False
    return renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0


def sync_folder(folder: Path) -> None:
    """fsync a folder, so the renames into it survive a power loss."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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


_LOCAL = struct.Struct("<4s5H3L2H")  # zip local file header (APPNOTE 4.3.7)
_CENTRAL = struct.Struct("<4s6H3L5H2L")  # central directory header (4.3.12)
_END = struct.Struct("<4s4H2LH")  # end of central directory (4.3.16)
_DOS_DATE = 33  # 1980-01-01, as np.savez writes
_ZIP32_LIMIT = 1 << 32


@functools.lru_cache(maxsize=512)
def _npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> tuple[bytes, int]:
    """A C-order .npy header and its CRC-32 (a checkpoint's members keep their shapes)."""
    buf = io.BytesIO()
    descr = np.lib.format.dtype_to_descr(dtype)
    np.lib.format.write_array_header_1_0(
        buf, {"descr": descr, "fortran_order": False, "shape": shape}
    )
    return buf.getvalue(), zlib.crc32(buf.getvalue())


def npz_parts(arrays: Mapping[str, np.ndarray]) -> list[Buffer]:
    """The archive np.savez writes (stored .npy members; np.load and `read_npz` read it), as
    buffers to write one after another, large arrays' own memory among them (not copies).
    Built directly: a checkpoint follows every arm episode and holds ~30 small arrays, on
    each of which np.savez spends ~25 us in Python (zipfile, npy headers); this, ~3 us."""
    out: list[Buffer] = []
    central: list[bytes] = []
    offset = 0
    for key, value in arrays.items():
        a = np.asarray(value)
        if a.dtype.hasobject:
            raise ValueError(f"array {key!r} holds Python objects")
        header, crc = _npy_header(a.dtype, a.shape)
        big = a.nbytes > 4096 and a.flags.c_contiguous
        body: Buffer = a.data.cast("B") if big else a.tobytes()
        name = f"{key}.npy".encode()
        n = len(header) + a.nbytes
        if offset + n >= _ZIP32_LIMIT:
            raise ValueError("arrays too large for one archive")
        # version needed, flags, method (stored), time, date, CRC-32, sizes, name length
        head = (20, 0, 0, 0, _DOS_DATE, zlib.crc32(body, crc), n, n, len(name))
        out += (_LOCAL.pack(b"PK\x03\x04", *head, 0), name, header, body)
        central.append(_CENTRAL.pack(b"PK\x01\x02", 20, *head, 0, 0, 0, 0, 0, offset) + name)
        offset += _LOCAL.size + len(name) + n
    directory = b"".join(central)
    end = _END.pack(b"PK\x05\x06", 0, 0, len(central), len(central), len(directory), offset, 0)
    return [*out, directory, end]


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    return b"".join(npz_parts(arrays))


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    write_atomic(path, npz_bytes(arrays))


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
    "cost": (lambda v: v in COST_SOURCES, f"one of {', '.join(COST_SOURCES)}"),
    "slip": (lambda v: _number(False)(v) and v < 1, "a number in [0, 1)"),
    "cost_table": (lambda v: v is None or v == TABLE_FILE, f"null or {TABLE_FILE!r}"),
    "cost_table_sha256": (
        lambda v: v is None or (isinstance(v, str) and len(v) == 64),
        "null or a SHA-256 digest",
    ),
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
    agent: Agent, loop: LoopState, digest: str, rows: Mapping[str, int]
) -> dict[str, np.ndarray]:
    """What checkpoint.npz holds; `digest` is the run's `config_digest`."""
    arrays: dict[str, np.ndarray] = {
        "format": np.array(CHECKPOINT_FORMAT),
        "config_digest": np.array(digest),
        "agent_name": np.array(agent.name),
    }
    arrays.update({f"agent/{k}": v for k, v in agent.state_arrays().items()})
    arrays.update({f"loop/{k}": v for k, v in loop.to_arrays().items()})
    arrays.update({f"rows/{k}": np.array(n, dtype=np.int64) for k, n in rows.items()})
    return arrays


def load_checkpoint(run_dir: Path, name: str = CHECKPOINT) -> tuple[Checkpoint, dict[str, Any]]:
    """The run folder's last checkpoint (or the file `name`), checked to belong to its
    config."""
    run_dir = Path(run_dir)
    config = read_config(run_dir, RUN_FIELDS)
    path = run_dir / name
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
