"""`minarm emulator` as a separate process, driven by SerialBridge with the model's config."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hw_bridge.messages import DoneResult
from hw_bridge.serial_bridge import SerialBridge
from minarm_mj.cli import main
from minarm_mj.commands.emulator import model_arm_config


def test_emulator_command_serves_the_model_arm(tmp_path: Path) -> None:
    link = tmp_path / "ttyMINARM"
    proc = subprocess.Popen(
        [sys.executable, "-m", "minarm_mj.cli", "emulator", "--link", str(link)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == str(link)
        config = model_arm_config()
        with SerialBridge(str(link), config=config) as bridge:
            assert bridge.info is not None and bridge.info.limits_hash == config.limits_hash
            q = config.home + 0.1
            assert bridge.move(1, q, 0.05).accepted
            done = bridge.wait_done(1)
            assert done.result == DoneResult.REACHED and np.allclose(done.q_measured, q, atol=5e-4)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0 and "1 moves executed" in err
        assert not link.exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_bad_fault_spec_is_one_line_usage_error() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "minarm_mj.cli", "emulator", "--faults", "nonsense@x"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert out.stderr.startswith("minarm emulator: error: ") and len(out.stderr.splitlines()) == 1


@pytest.mark.parametrize(
    "option",
    [
        ["--watchdog-ms", "-5"],
        ["--watchdog-ms", "nan"],
        ["--latency-ms", "-1"],
        ["--watchdog-ms", "inf"],
        ["--latency-ms", "nan"],
        ["--baud", "0"],
    ],
)
def test_bad_timing_option_is_one_line_usage_error(
    option: list[str], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    code = main(["emulator", "--link", str(tmp_path / "tty"), *option])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f"minarm emulator: error: {option[0]}")
    assert len(err.splitlines()) == 1 and not (tmp_path / "tty").exists()
