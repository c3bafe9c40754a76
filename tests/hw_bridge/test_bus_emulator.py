"""The Dynamixel bus emulators with the vendor's SDK as their client, over a real pty: the
control-table rules of the e-Manual, the motion registers following the arm, the faults.
(DynamixelBridge on top of them is in test_dynamixel_bridge.py and the contract suite.)"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
    port_handler,
)

from hw_bridge.dynamixel import packets as p
from hw_bridge.dynamixel.tables import (
    ERR1_ANGLE,
    ERR1_CHECKSUM,
    ERR1_OVERLOAD,
    ERR1_RANGE,
    ERR2_ACCESS,
    ERR2_ALERT,
    ERR2_DATA_LENGTH,
    ERR2_DATA_LIMIT,
    ERR2_DATA_RANGE,
    ERR2_RESULT_FAIL,
    HW_OVERLOAD,
    IN_POSITION,
    PROFILE_ONGOING,
)
from hw_bridge.emulator.bus import BusEmulator

IDS = range(1, 8)
# The SDK waits for a status bytes x byte time + 2 x its adapter latency timer + 2 ms (16 ms:
# 34 ms). A pty's bytes pass through a kernel worker that a loaded 2-core machine can hold
# back for a few hundred ms; the SDK's rule with a latency timer to match keeps one late
# delivery from failing a test that checks what the emulator answers, not how fast.
LOADED_LATENCY_MS = 150


@pytest.fixture
def sdk(make_bus, monkeypatch) -> Iterator[tuple[BusEmulator, PortHandler, PacketHandler]]:
    monkeypatch.setattr(port_handler, "LATENCY_TIMER", LOADED_LATENCY_MS)
    ports = []

    def factory(protocol: str = "dynamixel", **kwargs: object):
        emu = make_bus(protocol, seed=7, **kwargs)
        port = PortHandler(emu.port)
        assert port.openPort()
        ports.append(port)
        return emu, port, PacketHandler(2.0 if protocol == "dynamixel" else 1.0)

    yield factory
    for port in ports:
        port.closePort()


def _raw_home(emu: BusEmulator) -> list[int]:
    return [round(s.raw(float(emu.config.home[s.joint]))) for s in emu.servos]


def test_sdk_pings_and_sync_reads_the_drawn_mounting(sdk) -> None:
    emu, port, ph = sdk()
    assert [ph.ping(port, i)[:2] for i in IDS] == [(1020, 0)] * 4 + [(1060, 0)] * 3
    assert ph.ping(port, 9)[1] == COMM_RX_TIMEOUT
    found, result = ph.broadcastPing(port)
    assert result == COMM_SUCCESS and sorted(found) == list(IDS)
    group = GroupSyncRead(port, ph, 132, 4)
    for i in IDS:
        group.addParam(i)
    assert group.txRxPacket() == COMM_SUCCESS
    assert [group.getData(i, 132, 4) for i in IDS] == _raw_home(emu)
    # the drawn mounting is not the default one: calibration has something to find
    assert {s.zero for s in emu.servos} != {2048} and {s.direction for s in emu.servos} == {1, -1}


def test_control_table_rules_of_protocol_2(sdk) -> None:
    emu, port, ph = sdk()
    assert ph.write1ByteTxRx(port, 1, 9, 0) == (COMM_SUCCESS, 0)  # EEPROM, torque off: fine
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 11, 3)[1] == ERR2_ACCESS  # EEPROM with torque on
    assert ph.write4ByteTxRx(port, 1, 132, 5)[1] == ERR2_ACCESS  # read-only
    assert ph.write1ByteTxRx(port, 2, 11, 9)[1] == ERR2_DATA_RANGE  # no such mode
    assert ph.write2ByteTxRx(port, 2, 117, 1)[1] == ERR2_DATA_LENGTH  # half of Goal Position
    limit = ph.read4ByteTxRx(port, 2, 48)[0]
    assert ph.write4ByteTxRx(port, 2, 52, 100) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 2, 116, 50)[1] == ERR2_DATA_LIMIT  # below Min Position
    assert ph.read4ByteTxRx(port, 2, 116)[0] != 50 and ph.read4ByteTxRx(port, 2, 48)[0] == limit
    assert ph.read1ByteTxRx(port, 2, 11)[0] == 3  # nothing of a refused write applied
    assert emu.record == []


def test_moving_status_and_position_follow_a_time_based_profile(sdk) -> None:
    emu, port, ph = sdk()
    start = _raw_home(emu)
    for i in (1, 2):
        assert ph.write1ByteTxRx(port, i, 10, 4) == (COMM_SUCCESS, 0)  # time-based profile
        assert ph.write1ByteTxRx(port, i, 64, 1) == (COMM_SUCCESS, 0)
    group = GroupSyncWrite(port, ph, 108, 12)
    goals = {1: start[0] + 150, 2: start[1] - 100}
    span_ms = 600
    for i, goal in goals.items():
        group.addParam(
            i,
            list(
                (span_ms // 4).to_bytes(4, "little")
                + span_ms.to_bytes(4, "little")
                + goal.to_bytes(4, "little")
            ),
        )
    assert group.txPacket() == COMM_SUCCESS
    # Moving (122), Moving Status (123) ... Present Position (132) of servo 1, in one read each,
    # until it stops: every look consistent with the profile, and one of them on its way
    looks = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        data, result, error = ph.readTxRx(port, 1, 122, 14)
        assert (result, error) == (COMM_SUCCESS, 0)
        looks.append((data[0], data[1], int.from_bytes(bytes(data[10:14]), "little")))
        if not data[0]:
            break
        time.sleep(0.01)
    assert all(start[0] <= q <= goals[1] for moving, _, q in looks if moving)
    assert any(moving and status & PROFILE_ONGOING and start[0] < q < goals[1]
               for moving, status, q in looks)  # fmt: skip
    assert not looks[-1][0] and looks[-1][1] & IN_POSITION
    for i, goal in goals.items():
        value, result, _ = ph.read4ByteTxRx(port, i, 132)
        assert result == COMM_SUCCESS and abs(value - goal) <= 1
    assert [(c.servo_id, c.goal, c.profile) for c in emu.record] == [
        (1, goals[1], span_ms),
        (2, goals[2], span_ms),
    ]
    assert emu.moves_executed == 1  # one SYNC_WRITE: the two profiles started together


def test_overload_alerts_until_a_reboot(sdk) -> None:
    emu, port, ph = sdk()
    emu.overload(3)  # joint 3: servo 4
    assert ph.ping(port, 4)[2] & ERR2_ALERT and not ph.ping(port, 3)[2]
    value, _, error = ph.read1ByteTxRx(port, 4, 70)
    assert value == HW_OVERLOAD and error & ERR2_ALERT
    assert ph.write1ByteTxRx(port, 4, 64, 1)[1] & 0x7F == ERR2_RESULT_FAIL  # reboot first
    assert ph.reboot(port, 4) == (COMM_SUCCESS, ERR2_ALERT)
    assert ph.read1ByteTxRx(port, 4, 70) == (0, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 4, 64, 1) == (COMM_SUCCESS, 0)


def test_bulk_read_serves_each_servo_its_own_range(sdk) -> None:
    emu, port, ph = sdk()
    group = GroupBulkRead(port, ph)
    assert group.addParam(1, 132, 4) and group.addParam(5, 0, 2)
    assert group.txRxPacket() == COMM_SUCCESS
    assert group.getData(1, 132, 4) == _raw_home(emu)[0]
    assert group.getData(5, 0, 2) == 1060


def test_protocol_1_rx_servos(sdk) -> None:
    emu, port, ph = sdk("dynamixel-1")
    assert [ph.ping(port, i)[:2] for i in IDS] == [(64, 0)] * 4 + [(28, 0)] * 3
    assert [ph.read2ByteTxRx(port, i, 36)[0] for i in IDS] == _raw_home(emu)
    assert ph.write2ByteTxRx(port, 1, 30, 2000)[1] == ERR1_RANGE  # past 1023
    assert ph.write2ByteTxRx(port, 1, 6, 300) == (COMM_SUCCESS, 0)  # CW angle limit
    assert ph.write2ByteTxRx(port, 1, 30, 200)[1] == ERR1_ANGLE
    # an instruction whose checksum fails: the servo it names answers with the checksum bit
    bad = bytearray(p.packet1(2, p.READ, bytes([36, 2])))
    bad[-1] ^= 0xFF
    port.clearPort()
    port.writePort(list(bad))
    port.setPacketTimeout(6)
    status, result = ph.rxPacket(port)
    assert result == COMM_SUCCESS and status[4] == ERR1_CHECKSUM
    # SYNC_WRITE goal + speed; the joint moves at that speed
    start = _raw_home(emu)[2]
    assert ph.write1ByteTxRx(port, 3, 24, 1) == (COMM_SUCCESS, 0)
    group = GroupSyncWrite(port, ph, 30, 4)
    group.addParam(3, list((start + 20).to_bytes(2, "little") + (200).to_bytes(2, "little")))
    assert group.txPacket() == COMM_SUCCESS
    deadline = time.monotonic() + 2.0
    while ph.read1ByteTxRx(port, 3, 46) != (0, COMM_SUCCESS, 0) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert abs(ph.read2ByteTxRx(port, 3, 36)[0] - (start + 20)) <= 1
    emu.overload(0)
    assert ph.read1ByteTxRx(port, 1, 24) == (0, COMM_SUCCESS, ERR1_OVERLOAD)  # torque off


def test_a_muted_servo_misses_its_status_packets_then_answers(sdk) -> None:
    emu, port, ph = sdk(faults="mute@1:3")  # from packet 1, one servo silent for 3 packets
    first = ph.ping(port, 1)[1]
    muted = emu.bus.muted
    assert first == (COMM_RX_TIMEOUT if muted == 1 else COMM_SUCCESS)
    assert [ph.ping(port, muted)[1] for _ in range(3)] == [COMM_RX_TIMEOUT] * 2 + [COMM_SUCCESS]
    assert all(ph.ping(port, i)[1] == COMM_SUCCESS for i in IDS)


def test_a_mute_lasts_k_requests_however_the_bytes_arrive(sdk) -> None:
    """Faults are reproducible by packet count: four pings in one write are four requests
    (a loaded host's kernel hands several packets over in one read)."""
    emu, port, ph = sdk(faults="mute@1:4")
    ph.ping(port, 1)
    muted = emu.bus.muted
    port.ser.write(p.packet2(muted, p.PING) * 4)  # requests 2..5: silent for 2, 3 and 4
    port.setPacketTimeoutMillis(200)
    answers = []
    while True:
        packet, result = ph.rxPacket(port, False)
        if result != COMM_SUCCESS:
            break
        answers.append(packet[4])
    assert answers == [muted]


def test_a_lost_status_packet_of_a_sync_read_is_one_servo_only(sdk) -> None:
    emu, port, ph = sdk(faults="drop_tx@1")
    ph.syncReadTx(port, 132, 4, list(IDS), 7, False)
    answered = []  # every status packet that came (the SDK's readRx would skip the next
    while True:  # servo's while it looks for the lost one)
        packet, result = ph.rxPacket(port, False)
        if result != COMM_SUCCESS:
            break
        answered.append(packet[4])
    assert len(answered) == len(IDS) - 1 and set(answered) < set(IDS), answered
    group = GroupSyncRead(port, ph, 132, 4)
    for i in IDS:
        group.addParam(i)
    assert group.txRxPacket() == COMM_SUCCESS  # the next one is whole
    assert emu.counters.by_fault == {"drop_tx": 1}
    assert np.array_equal([group.getData(i, 132, 4) for i in IDS], _raw_home(emu))
