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

from hw_bridge.bridge import AckStatus, ArmConfig
from hw_bridge.emulator.arm import KinematicArm
from hw_bridge.emulator.board import BoardFirmware
from hw_bridge.emulator.host import PtyDevice
from hw_bridge.errors import (
    IncompatibleFirmware,
    LimitsMismatch,
    LinkLost,
    LinkTimeout,
    PortBusy,
    PortMissing,
    WrongBaud,
)
from hw_bridge.framing import PROTOCOL_VERSION, encode_frame
from hw_bridge.link import Link, LinkTiming
from hw_bridge.messages import (
    REPLIES,
    REQUESTS,
    SCHEMA_HASH,
    DoneResult,
    Fault,
    HelloReq,
    MsgType,
    reply_type,
)
from hw_bridge.serial_bridge import SerialBridge
from hw_bridge.transport import SerialTransport
from tests.hw_bridge.conftest import (
    FIRMWARE_WATCHDOG_S,
    assert_exactly_once,
    collect_events,
    make_config,
    poses,
)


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
    "stale_tx",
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


def test_a_new_session_cannot_pass_off_an_old_target_id(make_emulator, make_bridge) -> None:
    """DUPLICATE of an id older than the device's last is a refusal, not "accepted earlier"."""
    emu = make_emulator()
    first = make_bridge(emu)
    targets = poses(3)
    run_targets(first, targets)
    first.close()
    second = make_bridge(emu, seed=2)
    for target_id in (1, 2):
        ack = second.move(target_id, np.zeros(7), 0.05)
        assert ack.status == AckStatus.DUPLICATE and not ack.accepted
    assert second.move(4, np.zeros(7), 0.05).accepted
    assert second.wait_done(4).result == DoneResult.REACHED
    assert_exactly_once(emu.record, np.vstack([targets, np.zeros(7)]))


def test_heartbeat_resumes_once_the_port_is_back(make_emulator, make_bridge) -> None:
    emu = make_emulator(watchdog_s=1.0)
    bridge = make_bridge(emu, reconnect_timeout=0.05)
    emu.vanish(0.3)
    deadline = time.monotonic() + 2.0
    while bridge.heartbeat_error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert isinstance(bridge.heartbeat_error, PortMissing)  # it gave up while the port was gone
    time.sleep(0.35)
    assert bridge.status().faults == Fault.NONE  # a foreground call reconnects
    time.sleep(1.5)  # idle past the watchdog: only the heartbeat keeps it fed
    assert bridge.status().faults == Fault.NONE and bridge.heartbeat_error is None


def test_wait_done_allows_for_the_stretched_duration(make_emulator, make_bridge) -> None:
    base = make_config()
    slow = ArmConfig(base.joint_names, base.lower, base.upper, np.full(7, 0.5), base.home)
    bridge = make_bridge(make_emulator(config=slow), config=slow)
    ack = bridge.move(1, np.full(7, 0.1), 0.001)
    assert ack.stretched and ack.duration == 0.375
    assert bridge._done_timeout() == pytest.approx(5.0 + 2 * ack.duration)
    assert bridge.wait_done(1).result == DoneResult.REACHED


class _UnknownState(BoardFirmware):
    def _state(self) -> int:
        return 9  # a state code the protocol does not define


def test_unknown_code_from_the_device_is_incompatible_firmware(tmp_path) -> None:
    firmware = _UnknownState(KinematicArm(make_config()))
    emu = PtyDevice(firmware, str(tmp_path / "tty")).start()
    bridge = SerialBridge(emu.port, config=make_config(), heartbeat=None)
    try:
        bridge.connect()
        with pytest.raises(IncompatibleFirmware, match="state 9"):
            bridge.status()
    finally:
        bridge.close()
        emu.stop()


def test_the_devices_own_frames_do_not_feed_its_watchdog(make_emulator) -> None:
    emu = make_emulator(watchdog_s=FIRMWARE_WATCHDOG_S)
    transport = SerialTransport(emu.port, 1_000_000)
    link = Link(transport, LinkTiming(1_000_000, 0.001), seed=3)
    try:
        hello = REQUESTS[MsgType.HELLO].pack(HelloReq(PROTOCOL_VERSION, SCHEMA_HASH))
        link.request(MsgType.HELLO, hello)
        echo = encode_frame(reply_type(MsgType.PING), 0, 0, 0, bytes(9))  # a device frame
        end = time.monotonic() + 0.8
        while time.monotonic() < end:
            transport.write(echo)
            time.sleep(0.05)
        st = REPLIES[MsgType.STATUS].unpack(link.request(MsgType.STATUS).payload)
        assert st.faults & Fault.WATCHDOG
    finally:
        transport.close()


def test_a_closed_transport_never_writes_to_a_reused_descriptor(make_emulator, tmp_path) -> None:
    transport = SerialTransport(make_emulator().port, 1_000_000)
    old_fd = transport._serial.fileno()
    transport.close()
    victim = tmp_path / "victim"
    fd = os.open(victim, os.O_WRONLY | os.O_CREAT)
    try:
        assert fd == old_fd  # POSIX: the lowest free number
        with pytest.raises(LinkLost):
            transport.write(b"\x00stale\x00")
        with pytest.raises(LinkLost):
            transport.read_some(0.0)
    finally:
        os.close(fd)
    assert victim.read_bytes() == b""


def test_frames_read_at_once_after_one_that_resets_are_served_by_the_new_boot(
    make_emulator,
) -> None:
    """Frames pile up on a loaded host and arrive in one read: those after the one that reset
    the device are served at that instant, device time 0 (a time before the boot once
    stopped the emulator's thread)."""
    emu = make_emulator(faults="reset_cold_before@2")
    transport = SerialTransport(emu.port, 1_000_000)
    link = Link(transport, LinkTiming(1_000_000, 0.001), seed=3)
    try:
        hello = REQUESTS[MsgType.HELLO].pack(HelloReq(PROTOCOL_VERSION, SCHEMA_HASH))
        link.request(MsgType.HELLO, hello)
        again = encode_frame(MsgType.HELLO, 7, 0, 0, hello)
        ping = encode_frame(MsgType.PING, 8, 0, 0, b"")
        transport.write(ping + again + ping)  # the first resets it, a new session, a ping
        time.sleep(0.1)
        assert emu.counters.resets == 1 and emu._thread is not None and emu._thread.is_alive()
        assert link.request(MsgType.HELLO, hello).type == reply_type(MsgType.HELLO)
    finally:
        transport.close()
