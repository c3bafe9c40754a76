"""Frames on the wire: `0x00 | COBS(header | payload | CRC16) | 0x00` (docs/protocol.md §1-3).

The leading delimiter isolates line noise from the next frame; COBS guarantees that 0x00
appears only as a delimiter, so a receiver resynchronises at the next zero after any error.
Nothing here raises on bad input from the wire: the decoder counts and drops it.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field
from typing import NamedTuple

PROTOCOL_VERSION = 1
HEADER = struct.Struct("<BBBBBB")  # version, type, seq, ack, flags, len
HEADER_SIZE = HEADER.size
CRC_SIZE = 2
MAX_PAYLOAD = 255
MAX_BODY = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE
# COBS adds one code byte per 254 data bytes (and one at the start).
MAX_ENCODED = MAX_BODY + MAX_BODY // 254 + 1

DEVICE_BIT = 0x80  # type bit 7: the frame was sent by the device
FLAG_RETRY = 0x01  # host: this request is a retransmission (informational)
FLAG_EVENT = 0x02  # device: unsolicited frame, resent until the host acknowledges it


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xorout)."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent-overhead byte stuffing: the result contains no 0x00."""
    out = bytearray()
    for block in data.split(b"\x00"):
        while len(block) >= 254:
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


class CobsError(ValueError):
    """A byte run that no COBS encoder could have produced."""


def cobs_decode(data: bytes) -> bytes:
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            raise CobsError("zero code byte" if code == 0 else "block runs past the frame")
        block = data[i + 1 : end]
        if 0 in block:
            raise CobsError("zero byte inside a block")
        out += block
        if code != 0xFF and end < n:
            out.append(0)
        i = end
    return bytes(out)


class Frame(NamedTuple):
    version: int
    type: int
    seq: int
    ack: int
    flags: int
    payload: bytes

    @property
    def from_device(self) -> bool:
        return bool(self.type & DEVICE_BIT)


def encode_frame(
    msg_type: int,
    seq: int,
    ack: int,
    flags: int,
    payload: bytes = b"",
    version: int = PROTOCOL_VERSION,
) -> bytes:
    """The complete wire bytes of one frame, both delimiters included."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = HEADER.pack(version, msg_type, seq & 0xFF, ack & 0xFF, flags, len(payload)) + payload
    body += crc16(body).to_bytes(2, "big")
    return b"\x00" + cobs_encode(body) + b"\x00"


class FrameError(ValueError):
    """A COBS-decoded body that is not a valid frame (reason in the message)."""


def decode_body(body: bytes) -> Frame:
    """Check length and CRC of one COBS-decoded body; never trusts the length field."""
    if len(body) < HEADER_SIZE + CRC_SIZE:
        raise FrameError("short")
    if crc16(body[:-CRC_SIZE]) != int.from_bytes(body[-CRC_SIZE:], "big"):
        raise FrameError("crc")
    version, msg_type, seq, ack, flags, length = HEADER.unpack_from(body)
    if length != len(body) - HEADER_SIZE - CRC_SIZE:
        raise FrameError("length")
    return Frame(version, msg_type, seq, ack, flags, body[HEADER_SIZE:-CRC_SIZE])


@dataclass
class DecoderCounters:
    bytes: int = 0
    frames: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    short: int = 0
    bad_length: int = 0
    overlong: int = 0
    damaged: int = 0  # CRC failures that still carry our version and a device type: noise

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class FrameDecoder:
    """Streaming decoder: feed it any chunk, get back every complete frame in it.

    Memory is bounded by `MAX_ENCODED`: a run without a delimiter that grows past it is
    discarded up to the next 0x00 and counted once as over-long.
    """

    counters: DecoderCounters = field(default_factory=DecoderCounters)
    _buf: bytearray = field(default_factory=bytearray)
    _discarding: bool = False

    def feed_bodies(self, chunk: bytes) -> list[bytes]:
        """COBS stage only: the decoded bodies, not yet checked (the emulator corrupts them)."""
        self.counters.bytes += len(chunk)
        parts = chunk.split(b"\x00")
        bodies: list[bytes] = []
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if not self._discarding:
                if len(self._buf) + len(part) > MAX_ENCODED:
                    self._discarding = True
                    self._buf.clear()
                    self.counters.overlong += 1
                elif last:
                    self._buf += part
                else:
                    segment = bytes(self._buf) + part if self._buf else part
                    self._buf.clear()
                    if segment:
                        try:
                            bodies.append(cobs_decode(segment))
                        except CobsError:
                            self.counters.cobs_errors += 1
            if not last:
                self._discarding = False
        return bodies

    def check(self, body: bytes) -> Frame | None:
        """A frame, or None with the reason counted."""
        try:
            frame = decode_body(body)
        except FrameError as exc:
            reason = str(exc)
            if reason == "crc":
                self.counters.crc_errors += 1
                if body[0] == PROTOCOL_VERSION and body[1] & DEVICE_BIT:
                    self.counters.damaged += 1
            elif reason == "short":
                self.counters.short += 1
            else:
                self.counters.bad_length += 1
            return None
        self.counters.frames += 1
        return frame

    def feed(self, chunk: bytes) -> list[Frame]:
        frames = []
        for body in self.feed_bodies(chunk):
            frame = self.check(body)
            if frame is not None:
                frames.append(frame)
        return frames
