"""Dynamixel Protocol 1.0 (RX series) as an emulator front end: PING, READ, WRITE and
SYNC_WRITE over the shared servo bus (`bus.py`); no SYNC_READ, so a host reads servo by
servo.

Errors are the status packet's bit field: a value out of range sets the range bit, a goal
outside the CW/CCW angle limits the angle-limit bit, an unknown instruction or a write
across a register's boundary the instruction bit, an instruction packet with a bad checksum
(addressed to this servo) the checksum bit; a refused write applies nothing. An overload
sets its bit in every status packet and turns the torque off (Alarm Shutdown's default).
"""

from __future__ import annotations

from typing import ClassVar

from hw_bridge.dynamixel import packets as p
from hw_bridge.dynamixel.tables import (
    ERR1_ANGLE,
    ERR1_CHECKSUM,
    ERR1_INSTRUCTION,
    ERR1_RANGE,
)
from hw_bridge.emulator.bus import Servo, ServoBus


class Protocol1Bus(ServoBus):
    protocol = 1
    read_instructions = frozenset({p.READ})
    errors: ClassVar[dict[str, int]] = {
        "access": ERR1_RANGE,
        "length": ERR1_INSTRUCTION,
        "range": ERR1_RANGE,
        "limit": ERR1_ANGLE,
        "fail": ERR1_RANGE,
    }

    def parse(self, packet: bytes) -> p.Instruction | None:
        ins = p.parse1(packet)
        if ins is None and packet[2] != p.BROADCAST:
            # the header and ID survived: that servo answers with the checksum bit
            return p.Instruction(packet[2], -1, b"")
        return ins

    def _status(self, servo: Servo, error: int = 0, params: bytes = b"") -> tuple[Servo, bytes]:
        return servo, p.packet1(servo["id"], error | servo.hardware_error, params)

    def _dispatch(self, ins: p.Instruction, now: float, packet: int) -> list[tuple[Servo, bytes]]:
        broadcast = ins.dxl_id == p.BROADCAST
        targets = list(self.servos) if broadcast else [s for s in [self.by_id(ins.dxl_id)] if s]
        args = ins.params
        if ins.inst == -1:
            return [self._status(s, ERR1_CHECKSUM) for s in targets]
        if ins.inst == p.SYNC_WRITE:
            if len(args) >= 2:
                self.sync_write(args[0], args[1], args[2:], packet)
            return []
        if ins.inst == p.PING:
            return [] if broadcast else [self._status(s) for s in targets]
        if ins.inst == p.READ and not broadcast and len(args) == 2:
            addr, length = args
            out = []
            for servo in targets:
                if length < 1 or addr + length > servo.table.size:
                    out.append(self._status(servo, ERR1_RANGE))
                    continue
                self.refresh(servo, now)
                out.append(self._status(servo, 0, bytes(servo.mem[addr : addr + length])))
            return out
        if ins.inst == p.WRITE and len(args) >= 2:
            moving, out = [], []
            for servo in targets:
                error, move = self.write(servo, args[0], args[1:], packet)
                out.append(self._status(servo, error))
                if move:
                    moving.append(servo)
            self.drive(moving, packet)
            return [] if broadcast else out
        return [] if broadcast else [self._status(s, ERR1_INSTRUCTION) for s in targets]

    def goal_limits(self, servo: Servo) -> tuple[int, int]:
        return servo["cw_angle_limit"], servo["ccw_angle_limit"]
