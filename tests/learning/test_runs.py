"""Run folders: round trip, and damaged or foreign files refused in one line."""

import zipfile
from pathlib import Path

import numpy as np
import pytest

from learning.agents import make_agent
from learning.board import CONFIG_A_SPEC, Board
from learning.lifecycle import RecordLog
from learning.runs import (
    AGENT,
    CONFIG,
    RunFolderError,
    episode_row,
    load_agent,
    read_episodes,
    read_npz,
    save_agent,
    write_json,
)
from learning.training import EPISODE_FIELDS, EpisodeRecord

BOARD = Board.from_spec(CONFIG_A_SPEC)


def make_run(tmp_path: Path, name: str = "sarsa_lambda") -> Path:
    agent = make_agent(name, BOARD, 4, lam=0.7)
    agent.q.update(1700, 3, -2.5)  # type: ignore[attr-defined]
    config = {"agent": name, "agent_params": agent.params, "rows": 4, "cols": 2, "seed": 4}
    write_json(tmp_path / CONFIG, config)
    save_agent(tmp_path / AGENT, agent)
    return tmp_path


def test_agent_round_trip(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    agent, _ = load_agent(run)
    assert agent.name == "sarsa_lambda" and agent.params["lam"] == 0.7
    original = make_agent("sarsa_lambda", BOARD, 4)
    assert agent.q.q[1700, 3] == pytest.approx(original.q.q[1700, 3] - 2.5)  # type: ignore[attr-defined]
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporaries


def test_episodes_round_trip(tmp_path: Path) -> None:
    records = [
        EpisodeRecord(0, 5, 5, -17.0, 1.25, 1.5, 6, 153, True),
        EpisodeRecord(1, 7, 2, -3.0, 0.5, 0.25, 6, 153, False),
    ]
    log = RecordLog(tmp_path / "e.csv", EPISODE_FIELDS)
    for record in records:
        log.append(episode_row(record))
    log.close()
    assert read_episodes(tmp_path / "e.csv") == records


def test_corrupt_npz_is_refused(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    data = (run / AGENT).read_bytes()
    (run / AGENT).write_bytes(data[: len(data) // 2])
    with pytest.raises(RunFolderError, match="not a valid NPZ") as info:
        load_agent(run)
    assert "\n" not in str(info.value)


def test_pickled_object_array_is_refused(tmp_path: Path) -> None:
    np.savez(tmp_path / "evil.npz", q=np.array([{"a": 1}], dtype=object))
    with pytest.raises(RunFolderError, match="not a valid NPZ"):
        read_npz(tmp_path / "evil.npz")


def test_foreign_or_mismatched_state_is_refused(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    np.savez(run / AGENT, q=np.zeros((3, 3)), agent_name=np.array("sarsa_lambda"))
    with pytest.raises(RunFolderError, match=r"lacks array|shape"):
        load_agent(run)
    np.savez(run / AGENT, q=np.zeros((2048, 8)), agent_name=np.array("factored"))
    with pytest.raises(RunFolderError, match="not the state of"):
        load_agent(run)
    with zipfile.ZipFile(run / AGENT, "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(RunFolderError):
        load_agent(run)
    (run / CONFIG).write_text("{not json")
    with pytest.raises(RunFolderError, match="JSON"):
        load_agent(run)


def test_bare_npy_or_non_array_member_is_refused_in_one_line(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    with open(run / AGENT, "wb") as f:  # a bare .npy under the NPZ's name
        np.save(f, np.zeros(3))
    with pytest.raises(RunFolderError, match="single array") as info:
        load_agent(run)
    assert "\n" not in str(info.value)
    with zipfile.ZipFile(run / AGENT, "w") as z:  # np.load returns such members as bytes
        z.writestr("agent_name", "sarsa_lambda")
    with pytest.raises(RunFolderError, match="'agent_name' is no array"):
        load_agent(run)
