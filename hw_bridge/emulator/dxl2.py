"""Dynamixel Protocol 2.0 (X series) as an emulator front end: PING (broadcast too), READ,
WRITE, SYNC_READ, SYNC_WRITE, BULK_READ and REBOOT over the shared servo bus (`bus.py`).

The control-table rules of the e-Manual: an EEPROM write while torque is on gets the access
error, a read-only address the access error, a value outside a register's range the data
range error, a write that cuts a register in two the data length error, a Goal Position
outside the position limits the data limit error; nothing of a refused write is applied.
Every status packet carries the alert bit while the servo has a hardware error. A packet
whose CRC fails is dropped (a servo cannot trust the ID in it); instructions the emulator
does not serve get the instruction error.
"""

from __future__ import annotations

from typing import ClassVar

from hw_bridge.dynamixel import packets as p
from hw_bridge.dynamixel.tables import (
    ERR2_ACCESS,
    ERR2_ALERT,
    ERR2_DATA_LENGTH,
    ERR2_DATA_LIMIT,
    ERR2_DATA_RANGE,
    ERR2_INSTRUCTION,
    ERR2_RESULT_FAIL,
)
from hw_bridge.emulator.bus import Servo, ServoBus

Reply = tuple[Servo, bytes]


def _word(data: bytes, at: int) -> int:
    return int.from_bytes(data[at : at + 2], "little")


class Protocol2Bus(ServoBus):
    protocol = 2
    read_instructions = frozenset({p.READ, p.SYNC_READ, p.BULK_READ})
    errors: ClassVar[dict[str, int]] = {
        "access": ERR2_ACCESS,
        "length": ERR2_DATA_LENGTH,
        "range": ERR2_DATA_RANGE,
        "limit": ERR2_DATA_LIMIT,
        "fail": ERR2_RESULT_FAIL,
    }
    eeprom_locked = True

    def parse(self, packet: bytes) -> p.Instruction | None:
        return p.parse2(packet)

    def _status(self, servo: Servo, error: int = 0, params: bytes = b"") -> Reply:
        alert = ERR2_ALERT if servo.hardware_error else 0
        return servo, p.status2(servo["id"], error | alert, params)

    def _targets(self, dxl_id: int) -> list[Servo]:
        if dxl_id == p.BROADCAST:
            return list(self.servos)
        servo = self.by_id(dxl_id)
        return [] if servo is None else [servo]

    def _dispatch(self, ins: p.Instruction, now: float, packet: int) -> list[Reply]:
        broadcast = ins.dxl_id == p.BROADCAST
        args = ins.params
        if ins.inst == p.PING:
            return [
                self._status(
                    s, 0, s.model.number.to_bytes(2, "little") + bytes([s["firmware_version"]])
                )
                for s in self._targets(ins.dxl_id)
            ]
        if ins.inst == p.SYNC_WRITE:
            if len(args) >= 4:
                addr, length = _word(args, 0), _word(args, 2)
                self.sync_write(addr, length, args[4:], packet)
            return []
        if ins.inst in (p.SYNC_READ, p.BULK_READ):
            return self._group_read(ins.inst, args, now)
        targets = self._targets(ins.dxl_id)
        if ins.inst == p.READ:
            if broadcast or len(args) != 4:
                return [self._status(s, ERR2_INSTRUCTION) for s in targets if not broadcast]
            return [self._read(s, _word(args, 0), _word(args, 2), now) for s in targets]
        if ins.inst == p.WRITE:
            if len(args) < 3:
                return [self._status(s, ERR2_DATA_LENGTH) for s in targets if not broadcast]
            addr = _word(args, 0)
            moving = []
            replies = []
            for servo in targets:
                error, move = self.write(servo, addr, args[2:], packet)
                replies.append(self._status(servo, error))
                if move:
                    moving.append(servo)
            self.drive(moving, packet)
            return [] if broadcast else replies
        if ins.inst == p.REBOOT:
            replies = [] if broadcast else [self._status(s) for s in targets]
            for servo in targets:
                self._torque_off(servo)
                servo.reboot()
                servo["goal_position"] = self._present(servo, self.arm.measured())
            return replies
        return [] if broadcast else [self._status(s, ERR2_INSTRUCTION) for s in targets]

    def _read(self, servo: Servo, addr: int, length: int, now: float) -> Reply:
        if length < 1 or addr + length > servo.table.size:
            return self._status(servo, ERR2_ACCESS)
        self.refresh(servo, now)
        return self._status(servo, 0, bytes(servo.mem[addr : addr + length]))

    def _group_read(self, inst: int, args: bytes, now: float) -> list[Reply]:
        """SYNC_READ: one address range, listed IDs; BULK_READ: (ID, address, length) each.
        Every listed servo answers in turn, in the order of the list."""
        if inst == p.SYNC_READ:
            if len(args) < 5:
                return []
            wanted = [(dxl_id, _word(args, 0), _word(args, 2)) for dxl_id in args[4:]]
        else:
            if len(args) % 5:
                return []
            wanted = [
                (args[i], _word(args, i + 1), _word(args, i + 3)) for i in range(0, len(args), 5)
            ]
        replies = []
        for dxl_id, addr, length in wanted:
            servo = self.by_id(dxl_id)
            if servo is not None:
                replies.append(self._read(servo, addr, length, now))
        return replies

    def goal_limits(self, servo: Servo) -> tuple[int, int]:
        offset = servo["homing_offset"]
        return servo["min_position_limit"] + offset, servo["max_position_limit"] + offset

    def supported(self, name: str, value: int) -> bool:
        """The emulator runs position mode only, without the reverse direction bit."""
        if name == "operating_mode":
            return value == 3
        if name == "drive_mode":
            return not value & 0x01
        return True
