"""Dynamixel packets against the ROBOTIS e-Manual's published examples, and against the
vendor SDK's own bytes: the emulator's codec (hw_bridge.dynamixel.packets) and the SDK must
agree byte for byte, since each checks the other in every bus test."""

from __future__ import annotations

import random

import pytest
from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler

from hw_bridge.dynamixel import packets as p

H = bytes.fromhex
# Protocol 2.0 e-Manual examples (instruction, and the status it shows)
PING_1 = H("FF FF FD 00 01 03 00 01 19 4E")
PING_STATUS = H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")  # XM430-W210: 1030, fw 38
READ_132 = H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")  # Present Position, 4 bytes
READ_STATUS = H("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")  # = 166
WRITE_116 = H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")  # Goal Position = 512
EMPTY_STATUS = H("FF FF FD 00 01 04 00 55 00 A1 0C")
REBOOT_1 = H("FF FF FD 00 01 03 00 08 2F 4E")
SYNC_READ = H("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")  # 132, 4 bytes, ids 1, 2
SYNC_WRITE = H("FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87")
# Protocol 1.0 e-Manual examples
PING1_1 = H("FF FF 01 02 01 FB")
STATUS1_OK = H("FF FF 01 02 00 FC")
STATUS1_ONE_BYTE = H("FF FF 01 03 00 20 DB")


def test_crc_and_ping_vector() -> None:
    assert p.crc16(PING_1[:-2]) == 0x4E19
    assert p.packet2(1, p.PING) == PING_1


@pytest.mark.parametrize(
    ("packet", "dxl_id", "inst", "params"),
    [
        (READ_132, 1, p.READ, H("84 00 04 00")),
        (WRITE_116, 1, p.WRITE, H("74 00 00 02 00 00")),
        (REBOOT_1, 1, p.REBOOT, b""),
        (SYNC_READ, p.BROADCAST, p.SYNC_READ, H("84 00 04 00 01 02")),
        (SYNC_WRITE, p.BROADCAST, p.SYNC_WRITE, H("74 00 04 00 01 96 00 00 00 02 AA 00 00 00")),
    ],
)
def test_instruction_vectors(packet: bytes, dxl_id: int, inst: int, params: bytes) -> None:
    assert p.packet2(dxl_id, inst, params) == packet
    assert p.parse2(packet) == p.Instruction(dxl_id, inst, params)


def test_status_vectors() -> None:
    assert p.status2(1, 0, H("06 04 26")) == PING_STATUS
    assert p.status2(1, 0, (166).to_bytes(4, "little")) == READ_STATUS
    assert p.status2(1, 0) == EMPTY_STATUS
    assert p.packet1(1, p.PING) == PING1_1
    assert p.packet1(1, 0) == STATUS1_OK
    assert p.packet1(1, 0, b"\x20") == STATUS1_ONE_BYTE
    assert p.parse1(PING1_1) == p.Instruction(1, p.PING, b"")


class _Wire:
    """What the SDK writes, captured (a stand-in port for byte checks only)."""

    def __init__(self) -> None:
        self.is_using = False
        self.sent = b""
        self.baudrate = 1_000_000

    def clearPort(self) -> None:
        pass

    def writePort(self, packet: list[int]) -> int:
        self.sent += bytes(packet)
        return len(packet)

    def getBaudRate(self) -> int:
        return self.baudrate

    def setPacketTimeout(self, length: int) -> None:
        pass


def test_the_sdk_writes_the_e_manual_packets() -> None:
    ph = PacketHandler(2.0)
    for send, expected in (
        (lambda w: ph.txPacket(w, [0, 0, 0, 0, 1, 3, 0, p.PING, 0, 0]), PING_1),
        (lambda w: ph.readTx(w, 1, 132, 4), READ_132),
        (lambda w: ph.writeTxOnly(w, 1, 116, 4, [0, 2, 0, 0]), WRITE_116),
        (lambda w: ph.syncReadTx(w, 132, 4, [1, 2], 2, False), SYNC_READ),
    ):
        wire = _Wire()
        send(wire)
        assert wire.sent == expected
    wire = _Wire()
    group = GroupSyncWrite(wire, ph, 116, 4)
    group.addParam(1, [0x96, 0, 0, 0])
    group.addParam(2, [0xAA, 0, 0, 0])
    group.txPacket()
    assert wire.sent == SYNC_WRITE
    assert GroupSyncRead(wire, ph, 132, 4).addParam(1)


def test_stuffing_agrees_with_the_sdk_and_round_trips() -> None:
    """`FF FF FD` inside a body goes out as `FF FF FD FD` and the length counts it: our
    stuffing is the SDK's `addStuffing`, and undone exactly."""
    ph = PacketHandler(2.0)
    rng = random.Random(3)
    stuffed = 0
    for _ in range(300):
        params = bytes(rng.choice((0xFF, 0xFD, 0x00, rng.randrange(256))) for _ in range(12))
        body = bytes([p.WRITE]) + params
        ours = p.packet2(7, p.WRITE, params)
        unstuffed = [*p.HEADER2, 7, (len(body) + 2) & 0xFF, 0, *body, 0, 0]
        sdk = ph.addStuffing(list(unstuffed))
        assert bytes(sdk[: len(ours) - 2]) == ours[:-2]
        assert p.parse2(ours) == p.Instruction(7, p.WRITE, params)
        stuffed += len(ours) != len(unstuffed)
    assert stuffed > 20  # the draw did exercise stuffing
    body = H("FF FF FD 00 FF FF FD")
    assert p.stuff(body) == H("FF FF FD FD 00 FF FF FD FD")
    assert p.unstuff(p.stuff(body)) == body


def test_what_the_sdk_sends_parses_whether_or_not_it_stuffed() -> None:
    """SDK 4.1.0's txPacket drops addStuffing's result when a packet needs stuffing (the
    function returns a new list that txPacket ignores), so such packets go out unstuffed
    with their unstuffed length. The emulator reads them as a servo would: by the length
    field, removing only an FD that follows `FF FF FD`."""
    ph = PacketHandler(2.0)
    for params in (H("74 00 FF FF FD 00"), H("74 00 01 02 03 04")):
        wire = _Wire()
        ph.writeTxOnly(wire, 3, params[0], 4, list(params[2:]))
        assert p.parse2(wire.sent) == p.Instruction(3, p.WRITE, params)
        assert p.Splitter(2).feed(wire.sent, now=0.0) == [wire.sent]


@pytest.mark.parametrize("protocol", [2, 1])
def test_splitter_finds_packets_in_any_chunking_and_noise(protocol: int) -> None:
    rng = random.Random(protocol)
    make = p.packet2 if protocol == 2 else p.packet1
    parse = p.parse2 if protocol == 2 else p.parse1
    sent = [
        make(rng.randrange(1, 8), p.READ, rng.randbytes(rng.randrange(0, 9))) for _ in range(50)
    ]
    stream = b"".join(rng.randbytes(rng.randrange(0, 6)).replace(b"\xff", b"") + s for s in sent)
    splitter = p.Splitter(protocol)
    got: list[bytes] = []
    i = 0
    while i < len(stream):
        n = rng.randrange(1, 20)
        got += splitter.feed(stream[i : i + n], now=0.0)
        i += n
    assert [parse(g) for g in got if parse(g)] == [parse(s) for s in sent]


def test_splitter_never_trusts_a_length_field() -> None:
    """A header claiming 60000 bytes is noise: the next real packet still comes through."""
    splitter = p.Splitter(2)
    bogus = H("FF FF FD 00 01 60 EA")
    assert splitter.feed(bogus + PING_1, now=0.0) == [PING_1]
    # an incomplete packet whose tail never comes is dropped after STALE_S
    assert splitter.feed(PING_1[:5], now=1.0) == []
    assert splitter.feed(READ_132, now=1.0 + 2 * p.STALE_S) == [READ_132]
