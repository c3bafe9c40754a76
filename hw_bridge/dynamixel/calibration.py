"""Calibration of a servo bus: which servo drives which joint, which way, from which zero.

A servo measures only its own rotation, so its direction relative to the model's joint
axis and its zero need an outside reference: the person holding the arm. The person first
takes the arm's weight (a real arm whose servos let go falls); then, with the torque off
everywhere, the arm is held at the model's home pose (offsets: the raw ticks there),
then each joint in turn is jogged a little by hand in its positive direction: the one servo
whose reading moved is that joint's servo, and the sign of its change is its direction
(guarded: exactly one unassigned servo moved, by a jog's amount). Last, the arm is held at
home again and every servo must read where the new calibration puts it (confirmed by the
read-back, so a slip in between is caught). Nothing is driven: the torque stays off.

The same EEPROM settings DynamixelBridge uses are written first (Homing Offset 0 and the
normal direction on the X series, Return Delay Time 0), so that the raw ticks read here
are the ones the bridge will read.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from hw_bridge.bridge import ArmConfig
from hw_bridge.dynamixel.access import BusAccess
from hw_bridge.dynamixel.bus_file import BusFile, JointServo
from hw_bridge.dynamixel.tables import MODEL_BY_NUMBER, RX_TABLE, X_TABLE, ServoModel
from hw_bridge.errors import BusError

JOG_MIN_RAD = 0.03  # a jog moves its joint at least this far (about 2 degrees)
JOG_MAX_RAD = 1.0  # and at most this far (a jog, not a swing)
STILL_TICKS = 3  # the other servos may read this much apart (hands shake)
CONFIRM_TICKS = 3  # the second home pose agrees with the first to this
RESCANS = 2  # a count of servos that is not the model's is looked at again this often


class CalibrationError(BusError):
    """A calibration step that cannot be trusted (one line: what to do again)."""


class Operator(Protocol):
    """The person at the arm (a prompt on the CLI; the emulator's hands in tests)."""

    def release(self) -> None:
        """Support the arm: every servo's torque goes off next."""
        ...

    def hold_home(self) -> None:
        """Put the arm at the model's home pose and keep it there."""
        ...

    def jog(self, joint: str) -> None:
        """Move this joint a little in its positive direction, keep the others still."""
        ...


def scan(access: BusAccess, protocol: int, max_id: int) -> dict[int, ServoModel]:
    """Every servo on the bus: a broadcast ping (2.0) or a ping per id up to max_id (1.0)."""
    found: dict[int, int] = {}
    if protocol == 2:
        found = access.broadcast_ping()
    else:
        for servo_id in range(max_id + 1):
            model = access.ping(servo_id)
            if model is not None:
                found[servo_id] = model
    models = {}
    for servo_id, number in sorted(found.items()):
        model = MODEL_BY_NUMBER.get((protocol, number))
        if model is None:
            raise CalibrationError(
                f"servo {servo_id} is model number {number}, which minarm does not know"
            )
        models[servo_id] = model
    return models


def _raw(access: BusAccess, protocol: int, ids: Sequence[int]) -> dict[int, int]:
    """Present positions, read until two reads agree."""
    reg = (X_TABLE if protocol == 2 else RX_TABLE)["present_position"]
    signed = protocol == 2
    last: dict[int, int] = {}
    for _ in range(5):
        data = access.group_read(list(ids), reg.addr, reg.size)
        now = {i: int.from_bytes(d, "little", signed=signed) for i, d in data.items()}
        if now == last:
            return now
        last = now
    raise CalibrationError("the servos' readings do not settle: is the arm held still?")


def _prepare(access: BusAccess, protocol: int, ids: Sequence[int]) -> None:
    """Torque off, and the EEPROM settings the bridge will use (raw ticks as it reads them)."""
    table = X_TABLE if protocol == 2 else RX_TABLE
    for servo_id in ids:
        access.write(servo_id, table["torque_enable"].addr, b"\x00")
        access.write(servo_id, table["return_delay_time"].addr, b"\x00")
        if protocol == 2:
            access.write(servo_id, table["drive_mode"].addr, b"\x04")
            access.write(servo_id, table["homing_offset"].addr, bytes(4))


def calibrate(
    access: BusAccess, config: ArmConfig, operator: Operator, *, max_id: int = 20
) -> BusFile:
    """Find the servos, then home pose + one jog per joint + home again (module doc)."""
    protocol = access.protocol
    models = scan(access, protocol, max_id)
    for _ in range(RESCANS):  # a loaded host can hold statuses back for a while
        if len(models) == config.n:
            break
        models = scan(access, protocol, max_id)
    if len(models) != config.n:
        ids = ", ".join(map(str, models)) or "none"
        raise CalibrationError(
            f"found {len(models)} servos (ids {ids}) on {access.path}, the model has "
            f"{config.n} joints: check power, wiring and ids"
        )
    ids = list(models)
    operator.release()
    _prepare(access, protocol, ids)
    operator.hold_home()
    home = _raw(access, protocol, ids)
    before = dict(home)
    joints: list[JointServo] = []
    taken: set[int] = set()
    for k, name in enumerate(config.joint_names):
        operator.jog(name)
        now = _raw(access, protocol, ids)
        moved = {i: now[i] - before[i] for i in ids if abs(now[i] - before[i]) > STILL_TICKS}
        if len(moved) != 1:
            which = ", ".join(f"servo {i} by {d:+d}" for i, d in moved.items()) or "none"
            raise CalibrationError(
                f"jogging {name}: exactly one servo should move, moved: {which}; hold the "
                "others still and calibrate again"
            )
        ((servo_id, delta),) = moved.items()
        model = models[servo_id]
        size = abs(delta) / model.ticks_per_rad
        if servo_id in taken or not JOG_MIN_RAD <= size <= JOG_MAX_RAD:
            why = "already assigned" if servo_id in taken else f"moved {size:.2f} rad"
            raise CalibrationError(
                f"jogging {name}: servo {servo_id} {why} (a jog is {JOG_MIN_RAD}..{JOG_MAX_RAD}"
                " rad of one joint); calibrate again"
            )
        direction = 1 if delta > 0 else -1
        zero_ticks = round(direction * float(config.home[k]) * model.ticks_per_rad)
        joints.append(JointServo(name, servo_id, model, direction, home[servo_id] - zero_ticks))
        taken.add(servo_id)
        before = now
    operator.hold_home()
    again = _raw(access, protocol, ids)
    expected = {j.servo_id: round(j.raw(float(config.home[k]))) for k, j in enumerate(joints)}
    off = [j for j in joints if abs(again[j.servo_id] - expected[j.servo_id]) > CONFIRM_TICKS]
    if off:
        worst = max(off, key=lambda j: abs(again[j.servo_id] - expected[j.servo_id]))
        gap = again[worst.servo_id] - expected[worst.servo_id]
        raise CalibrationError(
            f"home pose not confirmed: {worst.label} reads {gap:+d} ticks from the first home "
            "reading; hold the arm at home and calibrate again"
        )
    return BusFile(access.path, access.baud, protocol, tuple(joints))
