"""The `Bridge` protocol shared by the simulator and the serial hardware, its result types,
and the one copy of the limit and velocity rules that SimBridge, the emulator and the
firmware spec (docs/protocol.md §7) all apply.

Rules operate on the wire quantisation (int32 micro-radians, whole milliseconds) so that
every implementation executes bit-identical poses and durations.
"""

from __future__ import annotations

import enum
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from hw_bridge.messages import (
    URAD,
    Adjust,
    DoneResult,
    EventKind,
    Fault,
    Result,
    State,
    from_urad,
    to_urad,
)
from ik.trajectory import stretched_duration

if TYPE_CHECKING:
    from ik.kinematics import Kinematics

MAX_DURATION_MS = 60_000
SETTLE_TOLERANCE_URAD = 500  # measured within 0.5 mrad of the target counts as reached


@dataclass(frozen=True, eq=False)
class ArmConfig:
    """Joint layout and limits as the model states them; `fk` maps q to the tip position."""

    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    home: np.ndarray
    fk: Callable[[np.ndarray], np.ndarray] | None = None
    board_z: float = 0.0  # touch when the tip is at or below this height (+ tolerance)
    touch_tolerance: float = 1e-3

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        for name in ("lower", "upper", "velocity_limit", "home"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (n,):
                raise ValueError(f"ArmConfig.{name} has shape {arr.shape}, expected ({n},)")
            object.__setattr__(self, name, arr)
        if np.any(self.lower >= self.upper):
            raise ValueError("ArmConfig: every lower limit must be below its upper limit")
        if np.any(self.velocity_limit <= 0):
            raise ValueError("ArmConfig: velocity limits must be positive")

    @property
    def n(self) -> int:
        return len(self.joint_names)

    @cached_property
    def wire(self) -> np.ndarray:
        """(n, 4) int32: lower, upper, velocity limit (urad/s), home — GET_CONFIG's table."""
        cols = [self.lower, self.upper, self.velocity_limit, self.home]
        return np.stack([to_urad(c) for c in cols], axis=1).astype("<i4")

    @cached_property
    def limits_hash(self) -> int:
        """CRC-32 of the wire table: equal on host and device iff they enforce the same limits."""
        return zlib.crc32(np.ascontiguousarray(self.wire).tobytes())

    def touching(self, q: np.ndarray) -> bool:
        if self.fk is None:
            return False
        return float(self.fk(q)[2]) <= self.board_z + self.touch_tolerance

    @classmethod
    def from_wire(cls, joints: np.ndarray, names: tuple[str, ...] | None = None) -> ArmConfig:
        table = from_urad(np.asarray(joints).reshape(-1, 4))
        labels = names or tuple(f"joint{i + 1}" for i in range(len(table)))
        return cls(labels, table[:, 0], table[:, 1], table[:, 2], table[:, 3])


def arm_config_from_kinematics(
    kin: Kinematics, board_z: float = 0.0, touch_tolerance: float = 1e-3
) -> ArmConfig:
    """The arm's config as its MJCF states it (through ik.kinematics, the one geometry source)."""
    return ArmConfig(
        kin.joint_names,
        kin.lower,
        kin.upper,
        kin.velocity_limit,
        kin.home,
        fk=kin.fk,
        board_z=board_z,
        touch_tolerance=touch_tolerance,
    )


@dataclass(frozen=True)
class MovePlan:
    """What a device does with one MOVE request: a result code and, if accepted, the pose."""

    result: Result
    q_urad: np.ndarray
    duration_ms: int
    adjust: Adjust
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == Result.OK


def plan_move(
    config: ArmConfig,
    q_from_urad: np.ndarray,
    q_target_urad: np.ndarray,
    duration_ms: int,
    clamp: bool = False,
) -> MovePlan:
    """Joint limits (reject, or clamp on request) and velocity stretching, in wire units."""
    target = np.asarray(q_target_urad, dtype=np.int64)
    if target.shape != (config.n,) or not 1 <= duration_ms <= MAX_DURATION_MS:
        reason = f"need {config.n} joints and 1..{MAX_DURATION_MS} ms"
        return MovePlan(Result.BAD_REQUEST, target, duration_ms, Adjust.NONE, reason)
    lo = config.wire[:, 0].astype(np.int64)
    hi = config.wire[:, 1].astype(np.int64)
    adjust = Adjust.NONE
    outside = (target < lo) | (target > hi)
    if outside.any():
        if not clamp:
            j = int(np.flatnonzero(outside)[0])
            reason = (
                f"{config.joint_names[j]} target {target[j] * URAD:.6f} rad outside "
                f"[{lo[j] * URAD:.6f}, {hi[j] * URAD:.6f}]"
            )
            return MovePlan(Result.REJECTED_LIMIT, target, duration_ms, adjust, reason)
        target = np.clip(target, lo, hi)
        adjust |= Adjust.CLAMPED
    vmax = from_urad(config.wire[:, 2])
    needed = stretched_duration(from_urad(q_from_urad), from_urad(target), duration_ms / 1e3, vmax)
    needed_ms = max(duration_ms, math.ceil(needed * 1e3 - 1e-9))
    if needed_ms > duration_ms:
        adjust |= Adjust.STRETCHED
    return MovePlan(Result.OK, target.astype(np.int32), needed_ms, adjust)


def duration_to_ms(duration: float) -> int:
    if not math.isfinite(duration) or duration <= 0:
        raise ValueError(f"move duration must be a positive number of seconds, got {duration}")
    return max(1, math.ceil(duration * 1e3 - 1e-9))


def move_request(
    config: ArmConfig, target_id: int, q: np.ndarray, duration: float
) -> tuple[np.ndarray, int]:
    """A move's arguments checked on the host and put in wire units (pose urad, whole ms)."""
    if not isinstance(target_id, int) or not 0 < target_id < 2**32:
        raise ValueError(f"target_id must be an integer in 1..2**32-1, got {target_id!r}")
    q_urad = to_urad(np.asarray(q, dtype=float).reshape(-1))
    if len(q_urad) != config.n:
        raise ValueError(f"need {config.n} joint targets, got {len(q_urad)}")
    return q_urad, duration_to_ms(duration)


def gate_move(target_id: int, last_target: int, faults: int, busy: bool) -> Result | None:
    """The device's checks before the limit rules, in protocol §7 order (None: go on)."""
    if target_id == 0:
        return Result.BAD_TARGET_ID
    if target_id <= last_target:
        return Result.DUPLICATE
    if faults & Fault.ESTOP:
        return Result.ESTOPPED
    if faults:
        return Result.FAULTED
    if busy:
        return Result.BUSY
    return None


def _ack_status_of(result: Result, adjust: Adjust) -> AckStatus:
    if result == Result.OK:
        if adjust & Adjust.CLAMPED:
            return AckStatus.CLAMPED
        return AckStatus.STRETCHED if adjust & Adjust.STRETCHED else AckStatus.OK
    return AckStatus(result.name.lower())


class AckStatus(enum.StrEnum):
    """Immediate answer to a move; a str so logs stay plain JSON."""

    OK = "ok"
    CLAMPED = "clamped"
    STRETCHED = "stretched"
    DUPLICATE = "duplicate"
    REJECTED_LIMIT = "rejected_limit"
    BAD_TARGET_ID = "bad_target_id"
    BUSY = "busy"
    NOT_READY = "not_ready"
    ESTOPPED = "estopped"
    FAULTED = "faulted"
    BAD_REQUEST = "bad_request"

    @property
    def accepted(self) -> bool:
        return self in (AckStatus.OK, AckStatus.CLAMPED, AckStatus.STRETCHED)


@dataclass(frozen=True, eq=False)
class MoveAck:
    target_id: int
    status: AckStatus
    q_exec: np.ndarray  # the pose the arm goes to (after clamping), radians
    duration: float  # the executed duration (after stretching), seconds
    clamped: bool = False
    stretched: bool = False
    reason: str = ""
    retries: int = 0  # retransmissions of the request that got this answer (not recoveries)
    reissued: bool = False  # the same absolute pose was sent again after a cold reset
    recovered: bool = False  # the answer came after a reconnect or reset

    @property
    def accepted(self) -> bool:
        return self.status.accepted


def move_ack(
    target_id: int,
    result: Result,
    adjust: Adjust,
    q_urad: np.ndarray,
    duration_ms: int,
    reason: str = "",
) -> MoveAck:
    """A MoveAck from wire values (shared by SimBridge and SerialBridge)."""
    return MoveAck(
        target_id,
        _ack_status_of(result, adjust),
        from_urad(q_urad),
        duration_ms / 1e3,
        clamped=bool(adjust & Adjust.CLAMPED),
        stretched=bool(adjust & Adjust.STRETCHED),
        reason=reason,
    )


@dataclass(frozen=True, eq=False)
class MoveDone:
    target_id: int
    result: DoneResult
    q_measured: np.ndarray
    device_time: float
    from_status: bool = False  # completion learnt from STATUS because the event was lost
    reissued: bool = False  # the pose was sent again after a cold reset (logged)


@dataclass(frozen=True, eq=False)
class BridgeStatus:
    state: State
    faults: Fault
    boot_id: int
    last_target: int
    done_target: int
    done_result: DoneResult
    q_measured: np.ndarray
    device_time: float
    counters: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class BridgeEvent:
    kind: EventKind
    device_time: float
    q_measured: np.ndarray
    arg: int = 0


@dataclass(frozen=True)
class DeviceInfo:
    kind: str  # "serial" or "sim"
    port: str
    baud: int
    protocol: int
    firmware: tuple[int, int, int]
    schema_hash: int
    boot_id: int
    limits_hash: int
    reset_cause: int
    resolution_rad: float = URAD  # the device's angle quantum (a servo bus: one encoder tick)
    touch: str = "contact"  # "contact": the device senses touches; "pose": inferred by the host


@runtime_checkable
class Bridge(Protocol):
    """One arm behind one interface: the simulator, the board over serial, a servo bus."""

    def connect(self) -> DeviceInfo: ...

    def close(self) -> None: ...

    @property
    def config(self) -> ArmConfig: ...

    def measured_joints(self) -> np.ndarray: ...

    def move(
        self, target_id: int, q: np.ndarray, duration: float, *, clamp: bool = False
    ) -> MoveAck:
        """Absolute joint targets; `target_id` strictly increases; answers at once."""
        ...

    def wait_done(self, target_id: int, timeout: float | None = None) -> MoveDone: ...

    def status(self) -> BridgeStatus: ...

    def stop(self) -> None: ...

    def estop(self) -> None: ...

    def clear_estop(self) -> None: ...

    def clear_fault(self) -> None: ...

    def events(self) -> list[BridgeEvent]:
        """Events since the last call, oldest first, each exactly once."""
        ...
