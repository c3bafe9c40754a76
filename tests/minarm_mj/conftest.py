"""Fixtures of the MuJoCo room: a small trained run folder on the simulated arm."""

from pathlib import Path

import pytest

from minarm_mj.cli import main


@pytest.fixture(scope="session")
def arm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`minarm train` on the arm: factored learner, 30 real actions (6 episodes), config A."""
    folder = tmp_path_factory.mktemp("arm-run") / "run"
    args = ["train", "--agent", "factored", "--actions", "30", "--out", str(folder), "--no-plots"]
    assert main(args) == 0
    return folder
