"""Issue 9, item 6 and part of item 4: the emulator's link path and boot id, SerialBridge's
bookkeeping and messages, and inputs refused with one line before anything connects."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hw_bridge.emulator.board import BoardEmulator
from hw_bridge.errors import LinkError, WrongBaud
from hw_bridge.faults import FaultPlan, FaultSpecError
from hw_bridge.messages import DoneResult
from hw_bridge.serial_bridge import SerialBridge
from minarm_mj.cli import main
from tests.hw_bridge.conftest import make_config


def test_link_never_replaces_a_regular_file(tmp_path: Path, capsys) -> None:
    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    with pytest.raises(ValueError, match="not a link"):
        BoardEmulator(make_config(), str(precious))
    assert main(["emulator", "--link", str(precious)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "not a link" in err
    assert precious.read_text() == "keep me"


def test_link_held_by_a_live_emulator_is_refused(make_emulator, make_bridge) -> None:
    first = make_emulator()
    with pytest.raises(ValueError, match="held by a running emulator"):
        BoardEmulator(make_config(), first.port)
    bridge = make_bridge(first)  # the first one still serves its link
    assert bridge.move(1, np.full(7, 0.1), 0.01).accepted


def test_a_restarted_emulator_is_a_power_cycle(tmp_path: Path) -> None:
    """Same --seed, same link: the new boot id still differs, so the host re-handshakes
    and re-issues the move whose fate the restart left unknown."""
    link = str(tmp_path / "tty")
    first = BoardEmulator(make_config(), link, seed=5).start()
    bridge = SerialBridge(link, config=make_config(), seed=1)
    second = None
    try:
        bridge.connect()
        assert bridge.move(1, np.full(7, 0.4), 0.3).accepted
        time.sleep(0.05)
        first.stop()
        second = BoardEmulator(make_config(), link, seed=5).start()
        assert second.boot_id != first.boot_id
        done = bridge.wait_done(1, timeout=3.0)
        assert done.result == DoneResult.REACHED and done.reissued
        assert [e.target_id for e in second.record] == [1]
    finally:
        bridge.close()
        first.stop()
        if second is not None:
            second.stop()


def test_connect_twice_runs_one_heartbeat(make_emulator) -> None:
    bridge = SerialBridge(make_emulator().port, config=make_config(), seed=1)
    try:
        bridge.connect()
        bridge.connect()
        beats = [t for t in threading.enumerate() if t.name == "heartbeat"]
        assert len(beats) == 1
    finally:
        bridge.close()
    assert not [t for t in threading.enumerate() if t.name == "heartbeat"]


def test_completed_target_table_is_bounded(make_emulator, make_bridge) -> None:
    """Moves nobody waits for must not pile up in the bridge for ever."""
    bridge = make_bridge(make_emulator(), heartbeat=None)
    for target_id in range(1, 151):
        assert bridge.move(target_id, np.full(7, 0.001 * (target_id % 2)), 0.001).accepted
        while bridge.status().done_target != target_id:
            pass
        bridge.events()  # MOVE_DONE events arrive and are kept for a later wait_done
    kept = len(bridge._done) + len(bridge._done_acks)
    assert kept <= 2 * SerialBridge.DONE_KEPT < 150
    assert bridge.wait_done(150).result == DoneResult.REACHED  # the newest is still there


def test_corrupted_replies_are_not_called_a_wrong_baud(make_emulator) -> None:
    emu = make_emulator(faults=",".join(f"corrupt_tx@{n}" for n in range(1, 9)))
    bridge = SerialBridge(emu.port, config=make_config(), heartbeat=None, max_recoveries=0)
    with pytest.raises(LinkError) as caught:
        bridge.connect()
    assert not isinstance(caught.value, WrongBaud)
    assert "baud" not in str(caught.value) and "CRC" in str(caught.value)


@pytest.mark.parametrize(
    "spec",
    [
        "drop_tx@-1",
        "drop_tx@0",
        "vanish@5:-1",
        "hang@5:nan",
        "delay_tx@3:inf",
        "blackout@4:2.5",
        "every=20,seed=x",
    ],
)
def test_fault_specs_that_cannot_work_are_refused(spec: str, tmp_path: Path, capsys) -> None:
    with pytest.raises(FaultSpecError):
        FaultPlan.parse(spec)
    assert main(["emulator", "--link", str(tmp_path / "tty"), "--faults", spec]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith("minarm emulator: error: ")
    assert not (tmp_path / "tty").exists()


def test_hang_for_ever_is_still_a_fault_spec() -> None:
    assert FaultPlan.parse("hang@6:inf").at(6)[0].param == float("inf")
