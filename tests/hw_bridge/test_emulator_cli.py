"""`minarm emulator` as a separate process, driven by SerialBridge with the model's config."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hw_bridge.messages import DoneResult
from hw_bridge.serial_bridge import SerialBridge
from minarm_mj.cli import main
from minarm_mj.physics_arm import model_arm_config
from tests.hw_bridge.conftest import MOVE_TIME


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


def test_bus_emulator_command_calibrate_and_replay_on_the_bus(
    tmp_path: Path, short_run_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """The user's path: `minarm emulator --protocol dynamixel` in one terminal (the person's
    hands typed into it), `minarm calibrate`, then `minarm replay --bus` against it."""
    link = tmp_path / "ttyBUS"
    proc = subprocess.Popen(
        [sys.executable, "-m", "minarm_mj.cli", "emulator", "--protocol", "dynamixel",
         "--link", str(link), "--seed", "9"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdin is not None and proc.stderr is not None
        assert proc.stdout.readline().strip() == str(link)
        proc.stderr.readline()  # the banner

        def hands(prompt: str = "") -> str:
            prompt += capsys.readouterr().err  # the prompt goes to stderr, not stdout
            if "support it" in prompt:  # before the torque goes off: nothing to type
                return ""
            words = next(
                (n for n in model_arm_config().joint_names if f"Move {n} " in prompt), None
            )
            proc.stdin.write("home\n" if words is None else f"jog {words} 8\n")
            proc.stdin.flush()
            assert proc.stderr.readline().strip().endswith("done")
            return ""

        monkeypatch.setattr("builtins.input", hands)
        bus = tmp_path / "bus.toml"
        assert main(["calibrate", "--port", str(link), "--out", str(bus)]) == 0
        assert capsys.readouterr().out.strip() == str(bus)
        log = tmp_path / "bus.jsonl"
        replay = ["replay", str(short_run_dir), "--move-time", str(MOVE_TIME)]
        code = main([*replay, "--bus", str(bus), "--log", str(log), "--json"])
        assert code == 0 and json.loads(capsys.readouterr().out)["final_board"] == "WW/WW/WW/WW"
        sim = tmp_path / "sim.jsonl"
        assert main([*replay, "--port", "sim", "--log", str(sim)]) == 0
        assert main(["compare", str(log), str(sim)]) == 0
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0 and "moves executed" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_ctrl_c_stops_the_replay_and_returns_the_arm_to_rest(run_dir: Path, tmp_path: Path) -> None:
    log = tmp_path / "interrupted.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "minarm_mj.cli", "replay", str(run_dir), "--port", "sim",
         "--realtime", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (
            log.exists() and log.read_text().count("\n") >= 3
        ):
            time.sleep(0.05)  # the header and the ease-in are written: the replay runs
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "back to rest" in err and "Traceback" not in err
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    assert lines[-1]["type"] == "end" and lines[-1]["status"] == "interrupted"
    assert lines[-2]["phase"] == "rest" and lines[-2]["done"] == "reached"
