"""Message types, codes and payload layouts of the link protocol (docs/protocol.md §4-6).

Every payload is a fixed little-endian struct, optionally followed by a joint vector of
`n` rows of int32 (micro-radians); `n` is the last fixed field. The table below is the one
source of both sides' layouts and of the schema hash exchanged in HELLO (like MAVLink's
CRC_EXTRA), so a firmware built from another table is refused.
"""

from __future__ import annotations

import enum
import struct
import zlib
from typing import Any, NamedTuple

import numpy as np

from hw_bridge.framing import DEVICE_BIT

MAX_JOINTS = 16
URAD = 1e-6  # one wire unit of angle, in radians
FIRMWARE_VERSION = (1, 0, 0)


class MsgType(enum.IntEnum):
    HELLO = 0x01
    PING = 0x02
    GET_CONFIG = 0x03
    MOVE = 0x04
    STATUS = 0x05
    STOP = 0x06
    ESTOP = 0x07
    CLEAR_ESTOP = 0x08
    CLEAR_FAULT = 0x09
    EVENT_ACK = 0x0A  # host -> device, no reply
    MOVE_DONE = 0xC0  # device -> host, unsolicited, resent until acknowledged
    EVENT = 0xC1  # device -> host, unsolicited, resent until acknowledged
    ERROR = 0xFF  # device -> host, reply to a request the device could not serve


def reply_type(request: int) -> int:
    return request | DEVICE_BIT


class Result(enum.IntEnum):
    """First byte of every reply payload."""

    OK = 0x00
    DUPLICATE = 0x01  # MOVE: target_id <= last accepted; nothing executed
    REJECTED_LIMIT = 0x10  # MOVE: a target outside the joint limits (clamp not requested)
    BAD_TARGET_ID = 0x11  # MOVE: target_id 0 is reserved
    BUSY = 0x12  # MOVE: a move is still running
    NOT_READY = 0x20  # no session since boot: send HELLO
    ESTOPPED = 0x21  # e-stop latched: CLEAR_ESTOP first
    FAULTED = 0x22  # watchdog or servo fault latched: CLEAR_FAULT first
    BAD_REQUEST = 0x30  # payload malformed or wrong joint count
    UNKNOWN_TYPE = 0x31
    BAD_VERSION = 0x32  # header version not spoken by this firmware


class Adjust(enum.IntFlag):
    NONE = 0
    CLAMPED = 0x01
    STRETCHED = 0x02


class MoveFlag(enum.IntFlag):
    NONE = 0
    CLAMP = 0x01  # clamp out-of-limit targets instead of rejecting them
    REISSUE = 0x02  # host re-sends the same absolute pose after a cold reset (logged)


class State(enum.IntEnum):
    IDLE = 0
    MOVING = 1
    HOLD = 2  # stopped by STOP, e-stop or watchdog; holds the current pose


class Fault(enum.IntFlag):
    NONE = 0
    ESTOP = 0x01
    WATCHDOG = 0x02
    SERVO = 0x04


class DoneResult(enum.IntEnum):
    REACHED = 0
    TIMEOUT = 1
    STALL = 2
    ABORTED = 3


class EventKind(enum.IntEnum):
    TOUCH_DOWN = 1
    TOUCH_UP = 2
    ESTOP_BUTTON = 3
    SERVO_FAULT = 4
    WATCHDOG = 5


class ResetCause(enum.IntEnum):
    POWER_ON = 0
    COLD = 1
    WARM = 2


class MessageError(ValueError):
    """A payload that does not match its layout."""


class HelloReq(NamedTuple):
    protocol: int
    schema_hash: int


class HelloReply(NamedTuple):
    result: int
    protocol: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    schema_hash: int
    boot_id: int  # new at every boot
    epoch: int  # new only when retained memory (target ids) was lost: power-on, cold reset
    reset_cause: int
    n: int


class PingReply(NamedTuple):
    result: int
    device_time_us: int


class ConfigReply(NamedTuple):
    result: int
    limits_hash: int
    n: int
    joints: np.ndarray  # (n, 4): lower, upper, velocity limit (urad/s), home


class MoveReq(NamedTuple):
    target_id: int
    duration_ms: int
    flags: int
    n: int
    q: np.ndarray


class MoveReply(NamedTuple):
    result: int
    adjust: int
    target_id: int
    last_target: int
    duration_ms: int
    n: int
    q: np.ndarray  # the pose the device executes (after clamping)


class StatusReply(NamedTuple):
    result: int
    state: int
    faults: int
    boot_id: int
    device_time_us: int
    last_target: int
    done_target: int
    done_result: int
    rx_frames: int
    rx_errors: int
    tx_frames: int
    cache_hits: int
    n: int
    q: np.ndarray  # measured joints


class SimpleReply(NamedTuple):
    result: int
    faults: int


class MoveDoneMsg(NamedTuple):
    """Self-contained, so a host whose MOVE reply was lost still learns what ran."""

    target_id: int
    result: int
    adjust: int
    duration_ms: int
    device_time_us: int
    n: int
    q: np.ndarray  # (n, 2): executed target (after clamping), measured joints


class EventMsg(NamedTuple):
    kind: int
    device_time_us: int
    arg: int
    n: int
    q: np.ndarray


class ErrorReply(NamedTuple):
    result: int
    boot_id: int


class Empty(NamedTuple):
    pass


class Layout:
    """Fixed struct + optional (n x cols) int32 vector, validated on unpack."""

    def __init__(self, cls: type, fmt: str, cols: int = 0) -> None:
        self.cls = cls
        self.fixed = struct.Struct("<" + fmt)
        self.cols = cols
        self.fmt = fmt

    def pack(self, msg: Any) -> bytes:
        if not self.cols:
            return self.fixed.pack(*msg)
        *head, vec = msg
        rows = np.ascontiguousarray(vec, dtype="<i4").reshape(-1, self.cols)
        head[-1] = len(rows)
        return self.fixed.pack(*head) + rows.tobytes()

    def unpack(self, payload: bytes) -> Any:
        size = self.fixed.size
        if len(payload) < size:
            raise MessageError(f"{self.cls.__name__}: {len(payload)} bytes, need {size}")
        head = self.fixed.unpack_from(payload)
        if not self.cols:
            if len(payload) != size:
                raise MessageError(f"{self.cls.__name__}: {len(payload) - size} extra bytes")
            return self.cls(*head)
        n = head[-1]
        if n > MAX_JOINTS or len(payload) != size + 4 * n * self.cols:
            raise MessageError(f"{self.cls.__name__}: joint vector does not match n={n}")
        vec = np.frombuffer(payload, dtype="<i4", offset=size).reshape(n, self.cols)
        return self.cls(*head, vec if self.cols > 1 else vec[:, 0].copy())


EMPTY = Layout(Empty, "")
REQUESTS: dict[int, Layout] = {
    MsgType.HELLO: Layout(HelloReq, "BI"),
    MsgType.PING: EMPTY,
    MsgType.GET_CONFIG: EMPTY,
    MsgType.MOVE: Layout(MoveReq, "IIBB", cols=1),
    MsgType.STATUS: EMPTY,
    MsgType.STOP: EMPTY,
    MsgType.ESTOP: EMPTY,
    MsgType.CLEAR_ESTOP: EMPTY,
    MsgType.CLEAR_FAULT: EMPTY,
    MsgType.EVENT_ACK: EMPTY,
}
_SIMPLE = Layout(SimpleReply, "BB")
REPLIES: dict[int, Layout] = {
    MsgType.HELLO: Layout(HelloReply, "BBBBBIIIBB"),
    MsgType.PING: Layout(PingReply, "BQ"),
    MsgType.GET_CONFIG: Layout(ConfigReply, "BIB", cols=4),
    MsgType.MOVE: Layout(MoveReply, "BBIIIB", cols=1),
    MsgType.STATUS: Layout(StatusReply, "BBBIQIIBIIIIB", cols=1),
    MsgType.STOP: _SIMPLE,
    MsgType.ESTOP: _SIMPLE,
    MsgType.CLEAR_ESTOP: _SIMPLE,
    MsgType.CLEAR_FAULT: _SIMPLE,
}
UNSOLICITED: dict[int, Layout] = {
    MsgType.MOVE_DONE: Layout(MoveDoneMsg, "IBBIQB", cols=2),
    MsgType.EVENT: Layout(EventMsg, "BQiB", cols=1),
    MsgType.ERROR: Layout(ErrorReply, "BI"),
}


def _schema_text() -> str:
    parts = []
    for group, table in (("req", REQUESTS), ("rep", REPLIES), ("dev", UNSOLICITED)):
        for code, layout in sorted(table.items()):
            fields = ",".join(layout.cls._fields)
            parts.append(f"{group}:{code:02x}:{layout.fmt}:{layout.cols}:{fields}")
    return ";".join(parts)


SCHEMA_HASH = zlib.crc32(_schema_text().encode())


def to_urad(q: np.ndarray) -> np.ndarray:
    """Radians -> int32 micro-radians (round to nearest), rejecting values that do not fit."""
    arr = np.asarray(q, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > 2000.0):
        raise ValueError(f"joint angles not finite or beyond +-2000 rad: {arr}")
    return np.round(arr / URAD).astype(np.int32)


def from_urad(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=np.int64) * URAD
