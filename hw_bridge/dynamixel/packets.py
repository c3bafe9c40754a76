"""Dynamixel packets from the device's side (the emulators'): Protocol 2.0 with CRC-16 and
byte stuffing, Protocol 1.0 with its one-byte checksum, and streaming splitters that find
packets in whatever chunks the pty delivers. DynamixelBridge does not use this module: the
host side is the vendor's SDK, so each side checks the other.

Protocol 2.0: `FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS | CRC_L CRC_H`, LEN counting
INST + PARAMS + CRC after stuffing (`FF FF FD` in the body goes out as `FF FF FD FD`), the
CRC (polynomial 0x8005, initial 0, no reflection) over everything before it, stuffed bytes
included. Protocol 1.0: `FF FF | ID | LEN | INST | PARAMS | CHK`, LEN = params + 2,
CHK = ~(ID + LEN + INST + sum(params)) & 0xFF.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER2 = b"\xff\xff\xfd\x00"
HEADER1 = b"\xff\xff"
BROADCAST = 0xFE
STATUS = 0x55
PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
REBOOT, CLEAR, SYNC_READ, SYNC_WRITE = 0x08, 0x10, 0x82, 0x83
FAST_SYNC_READ, BULK_READ, BULK_WRITE = 0x8A, 0x92, 0x93
MAX_LENGTH = 1024  # the SDK's packet buffer: a longer length field is noise
STALE_S = 0.02  # a packet still incomplete after this long is dropped (the servo's timeout)


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


_CRC = _crc_table()


def crc16(data: bytes) -> int:
    crc = 0
    for byte in data:
        crc = ((crc << 8) ^ _CRC[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """`FF FF FD` in a packet body becomes `FF FF FD FD`."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and out[-3:-1] == b"\xff\xff":
            out.append(0xFD)  # a stuffed FD is preceded by FD, never by FF FF: no cascade
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and out[-3:-1] == b"\xff\xff" and body[i + 1 : i + 2] == b"\xfd":
            i += 1  # drop the stuffed FD
        i += 1
    return bytes(out)


def packet2(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet (instruction, or status with inst=STATUS)."""
    body = stuff(bytes([inst]) + params)
    length = len(body) + 2
    head = HEADER2 + bytes([dxl_id, length & 0xFF, length >> 8])
    crc = crc16(head + body)
    return head + body + bytes([crc & 0xFF, crc >> 8])


def status2(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return packet2(dxl_id, STATUS, bytes([error]) + params)


def checksum1(data: bytes) -> int:
    return ~sum(data) & 0xFF


def packet1(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """A complete Protocol 1.0 packet; for a status packet `inst` is the ERROR byte."""
    body = bytes([dxl_id, len(params) + 2, inst]) + params
    return HEADER1 + body + bytes([checksum1(body)])


@dataclass(frozen=True)
class Instruction:
    """A checked instruction packet, unstuffed."""

    dxl_id: int
    inst: int
    params: bytes


def parse2(packet: bytes) -> Instruction | None:
    """A Protocol 2.0 packet whose CRC holds (None otherwise)."""
    if len(packet) < 10 or crc16(packet[:-2]) != packet[-2] | packet[-1] << 8:
        return None
    body = unstuff(packet[7:-2])
    return Instruction(packet[4], body[0], body[1:])


def parse1(packet: bytes) -> Instruction | None:
    """A Protocol 1.0 packet whose checksum holds (None otherwise)."""
    if len(packet) < 6 or checksum1(packet[2:-1]) != packet[-1]:
        return None
    return Instruction(packet[2], packet[4], packet[5:-1])


class Splitter:
    """Finds packets in a byte stream: resynchronises on noise, never trusts a length field
    beyond MAX_LENGTH, and drops a packet that stays incomplete for STALE_S."""

    def __init__(self, protocol: int) -> None:
        self.protocol = protocol
        self._header = HEADER2 if protocol == 2 else HEADER1
        self._buf = bytearray()
        self._since = 0.0
        self.dropped = 0  # bytes skipped while resynchronising

    def feed(self, data: bytes, now: float) -> list[bytes]:
        if self._buf and now - self._since > STALE_S:
            self._skip(1)  # an old partial packet: its tail never came
        if not self._buf:
            self._since = now
        self._buf += data
        packets = []
        while True:
            start = self._buf.find(self._header)
            if start < 0:
                keep = len(self._header) - 1
                self._skip(max(0, len(self._buf) - keep))
                return packets
            self._skip(start)
            total = self._length()
            if total is None:
                return packets
            if total < 0:
                self._skip(1)
                continue
            if len(self._buf) < total:
                return packets
            packets.append(bytes(self._buf[:total]))
            del self._buf[:total]
            self._since = now

    def _length(self) -> int | None:
        """Total packet length from the header (None: not yet known; -1: impossible)."""
        buf = self._buf
        if self.protocol == 2:
            if len(buf) < 7:
                return None
            length = buf[5] | buf[6] << 8
            return 7 + length if 3 <= length <= MAX_LENGTH else -1
        if len(buf) < 4:
            return None
        if buf[2] == 0xFF or buf[3] < 2:
            return -1
        return 4 + buf[3]

    def _skip(self, n: int) -> None:
        if n:
            self.dropped += n
            del self._buf[:n]
