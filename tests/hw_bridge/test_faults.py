"""The fault matrix of HW_LINK.md over a real pty: for each fault, the emulator's own record
shows every target executed exactly once and in order, or the bridge names the cause."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from hw_bridge.bridge import ArmConfig
from hw_bridge.errors import (
    IncompatibleFirmware,
    LimitsMismatch,
    LinkTimeout,
    PortBusy,
    PortMissing,
    WrongBaud,
)
from hw_bridge.framing import encode_frame
from hw_bridge.messages import DoneResult, MsgType
from hw_bridge.serial_bridge import SerialBridge
from hw_bridge.transport import SerialTransport
from tests.hw_bridge.conftest import assert_exactly_once, collect_events, make_config, poses


def run_targets(bridge: SerialBridge, targets: np.ndarray, duration: float = 0.005) -> None:
    for i, q in enumerate(targets, start=1):
        assert bridge.move(i, q, duration).accepted
        assert bridge.wait_done(i).result == DoneResult.REACHED


# Frames 1-3 are the handshake; then MOVE and EVENT_ACK alternate, so each kind hits both.
SINGLE = [
    "corrupt_rx",
    "corrupt_tx",
    "drop_rx",
    "drop_tx",
    "dup_tx",
    "delay_tx",
    "garbage",
    "bogus_len",
    "blackout",
    "reset_cold_before",
    "reset_cold_after",
    "reset_warm_before",
    "reset_warm_after",
    "vanish",
    "hang",
]


@pytest.mark.parametrize("kind", SINGLE)
def test_single_fault_kind_keeps_exactly_once(kind: str, make_emulator, make_bridge) -> None:
    emu = make_emulator(faults=f"{kind}@6,{kind}@9,{kind}@14")
    bridge = make_bridge(emu)
    targets = poses(10, seed=len(kind))
    run_targets(bridge, targets)
    assert emu.counters.by_fault.get(kind, 0) == 3
    reissues = assert_exactly_once(emu.record, targets)
    if kind in ("blackout", "vanish") or kind.startswith("reset"):
        assert bridge.recoveries >= 1, "the fault should have forced a recovery"
    if not kind.startswith("reset_cold"):
        assert reissues == 0


def test_mixed_faults_every_20_frames(make_emulator, make_bridge) -> None:
    emu = make_emulator(faults="every=20,seed=4")
    bridge = make_bridge(emu)
    targets = poses(150, seed=4)
    run_targets(bridge, targets)
    assert emu.counters.faults >= 10
    assert_exactly_once(emu.record, targets)


@pytest.mark.parametrize("cold", [True, False])
def test_reset_in_the_middle_of_a_move(cold: bool, make_emulator, make_bridge) -> None:
    emu = make_emulator()
    bridge = make_bridge(emu)
    q = np.full(7, 0.4)
    bridge.move(1, q, 0.3)
    time.sleep(0.1)
    emu.reset(cold=cold)
    done = bridge.wait_done(1)
    if cold:  # memory lost: one flagged re-issue of the same absolute pose, then it arrives
        assert done.result == DoneResult.REACHED and done.reissued
        assert [(e.target_id, e.reissue) for e in emu.record] == [(1, False), (1, True)]
        assert emu.record[0].q_urad == emu.record[1].q_urad
    else:  # retained memory says the move was cut short; nothing is re-sent
        assert done.result == DoneResult.ABORTED and done.from_status
        assert [e.target_id for e in emu.record] == [1]
    assert bridge.move(2, np.zeros(7), 0.05).accepted  # planned from the measured pose


def test_port_gone_for_good_names_the_cause(make_emulator) -> None:
    emu = make_emulator(faults="gone@6")
    bridge = SerialBridge(emu.port, config=make_config(), reconnect_timeout=0.3, seed=1)
    bridge.connect()
    try:
        with pytest.raises(PortMissing, match="did not come back"):
            run_targets(bridge, poses(5))
    finally:
        bridge.close()
    assert [e.target_id for e in emu.record] == [1]


def test_hung_device_is_a_link_timeout(make_emulator) -> None:
    emu = make_emulator(faults="hang@6:inf")
    bridge = SerialBridge(emu.port, config=make_config(), seed=1, max_recoveries=2)
    bridge.connect()
    try:
        with pytest.raises(LinkTimeout, match=r"gave up after 2 recoveries.*no reply"):
            run_targets(bridge, poses(5))
    finally:
        bridge.close()


def test_write_to_a_device_that_stops_reading_times_out(make_emulator) -> None:
    emu = make_emulator(faults="hang@1:inf")
    transport = SerialTransport(emu.port, 1_000_000, write_timeout=0.2)
    try:
        transport.write(encode_frame(MsgType.PING, 1, 0, 0))  # frame 1: the device hangs
        time.sleep(0.05)
        with pytest.raises(LinkTimeout, match="write timed out"):
            transport.write(b"\x01" * 4_000_000)
    finally:
        transport.close()


def test_half_duplex_echo_is_ignored(make_emulator, make_bridge) -> None:
    emu = make_emulator(echo=True)
    bridge = make_bridge(emu)
    targets = poses(10)
    run_targets(bridge, targets)
    assert bridge.link.counters.echoes >= 20
    assert_exactly_once(emu.record, targets)


def test_stale_bytes_at_open_are_discarded_by_matching(make_emulator, make_bridge) -> None:
    emu = make_emulator(stale_at_open=True)
    bridge = make_bridge(emu)
    targets = poses(5)
    run_targets(bridge, targets)
    assert bridge.link.counters.stale_replies >= 1
    assert_exactly_once(emu.record, targets)


def test_wrong_baud_fails_fast_with_a_hint(make_emulator) -> None:
    emu = make_emulator(baud=115_200)
    bridge = SerialBridge(emu.port, 1_000_000, config=make_config(), heartbeat=None)
    start = time.monotonic()
    with pytest.raises(WrongBaud, match="wrong baud"):
        bridge.connect()
    assert time.monotonic() - start < 1.0
    assert emu.record == []


@pytest.mark.parametrize(
    ("emu_kwargs", "match"),
    [({"protocol": 2}, "protocol version 2"), ({"schema_hash": 0x1234}, "schema 00001234")],
)
def test_protocol_or_schema_mismatch(make_emulator, emu_kwargs: dict, match: str) -> None:
    emu = make_emulator(**emu_kwargs)
    with pytest.raises(IncompatibleFirmware, match=match):
        SerialBridge(emu.port, config=make_config(), heartbeat=None).connect()


def test_limits_hash_mismatch_refuses_to_start(make_emulator) -> None:
    emu = make_emulator()
    base = make_config()
    other = ArmConfig(
        base.joint_names, base.lower, base.upper * 0.9, base.velocity_limit, base.home
    )
    with pytest.raises(LimitsMismatch, match="limits hash"):
        SerialBridge(emu.port, config=other, heartbeat=None).connect()


def test_port_busy(make_emulator, make_bridge) -> None:
    emu = make_emulator()
    make_bridge(emu)
    with pytest.raises(PortBusy, match="in use"):
        SerialBridge(emu.port, config=make_config()).connect()


def test_port_missing() -> None:
    with pytest.raises(PortMissing, match="does not exist"):
        SerialBridge("/dev/does-not-exist-minarm", config=make_config()).connect()


def test_permission_denied_names_the_dialout_group(make_emulator) -> None:
    emu = make_emulator()
    os.chmod(emu.path, 0o600 if os.geteuid() == 0 else 0o000)
    child = textwrap.dedent(
        f"""
        import os
        from hw_bridge.errors import PermissionDenied
        from hw_bridge.transport import SerialTransport
        if os.geteuid() == 0:  # CI runs as root, which no file mode stops
            os.setgid(65534)
            os.setuid(65534)
        try:
            SerialTransport({emu.path!r}, 115200)
        except PermissionDenied as exc:
            print("DENIED", exc)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", child], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.startswith("DENIED") and "dialout" in out.stdout, out.stderr


def test_board_estop_button_and_servo_fault_are_events(make_emulator, make_bridge) -> None:
    emu = make_emulator()
    bridge = make_bridge(emu)
    bridge.move(1, np.full(7, 0.4), 0.3)
    emu.press_estop()
    assert bridge.wait_done(1).result == DoneResult.ABORTED
    emu.servo_fault(3)
    events = [(e.kind.name, e.arg) for e in collect_events(bridge, 2)]
    assert events == [("ESTOP_BUTTON", 0), ("SERVO_FAULT", 3)]
    bridge.clear_estop()
    assert bridge.move(2, np.zeros(7), 0.05).status == "faulted"
    bridge.clear_fault()
    assert bridge.move(3, np.zeros(7), 0.05).accepted
