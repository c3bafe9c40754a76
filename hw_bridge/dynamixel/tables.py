"""Control tables and servo models of the two Dynamixel generations (ROBOTIS e-Manual;
shared/design/DYNAMIXEL.md): the one source for DynamixelBridge and the bus emulators.

X series (Protocol 2.0): 4096 ticks per turn, time-based profiles, Hardware Error Status.
RX series (Protocol 1.0): 1024 ticks over 300 degrees, a Moving Speed per move instead of a
profile, errors only in the status packet's ERROR byte. Addresses below the first RAM
address are EEPROM (kept over a power cycle; on the X series locked while torque is on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property


@dataclass(frozen=True)
class Register:
    name: str
    addr: int
    size: int
    writable: bool = False
    lo: int = 0
    hi: int = 0
    default: int = 0
    signed: bool = False


@dataclass(frozen=True, eq=False)
class ControlTable:
    protocol: int
    registers: tuple[Register, ...]
    ram_start: int  # first RAM address: everything below is EEPROM

    @cached_property
    def by_name(self) -> dict[str, Register]:
        return {r.name: r for r in self.registers}

    @cached_property
    def size(self) -> int:
        last = max(self.registers, key=lambda r: r.addr)
        return last.addr + last.size

    def __getitem__(self, name: str) -> Register:
        return self.by_name[name]

    def span(self, first: str, last: str) -> tuple[int, int]:
        """(address, length) of the registers from `first` through `last`."""
        a, b = self[first], self[last]
        return a.addr, b.addr + b.size - a.addr


def _r(name: str, addr: int, size: int, *rest: int, signed: bool = False) -> Register:
    """A read-only register, or (writable) with its range and default: _r(n, a, s, lo, hi, d)."""
    if not rest:
        return Register(name, addr, size, signed=signed)
    lo, hi, default = rest
    return Register(name, addr, size, True, lo, hi, default, signed)


X_TABLE = ControlTable(
    2,
    (
        _r("model_number", 0, 2),
        _r("model_information", 2, 4),
        _r("firmware_version", 6, 1),
        _r("id", 7, 1, 0, 252, 1),
        _r("baud_rate", 8, 1, 0, 7, 1),
        _r("return_delay_time", 9, 1, 0, 254, 250),
        _r("drive_mode", 10, 1, 0, 13, 0),
        _r("operating_mode", 11, 1, 0, 16, 3),
        _r("secondary_id", 12, 1, 0, 255, 255),
        _r("protocol_type", 13, 1, 1, 2, 2),
        _r("homing_offset", 20, 4, -1044479, 1044479, 0, signed=True),
        _r("moving_threshold", 24, 4, 0, 1023, 10),
        _r("temperature_limit", 31, 1, 0, 100, 80),
        _r("max_voltage_limit", 32, 2, 60, 160, 160),
        _r("min_voltage_limit", 34, 2, 60, 160, 95),
        _r("pwm_limit", 36, 2, 0, 885, 885),
        _r("current_limit", 38, 2, 0, 1193, 1193),
        _r("velocity_limit", 44, 4, 0, 1023, 200),
        _r("max_position_limit", 48, 4, 0, 4095, 4095),
        _r("min_position_limit", 52, 4, 0, 4095, 0),
        _r("shutdown", 63, 1, 0, 255, 52),
        _r("torque_enable", 64, 1, 0, 1, 0),
        _r("led", 65, 1, 0, 1, 0),
        _r("status_return_level", 68, 1, 0, 2, 2),
        _r("registered_instruction", 69, 1),
        _r("hardware_error_status", 70, 1),
        _r("velocity_i_gain", 76, 2, 0, 16383, 1920),
        _r("velocity_p_gain", 78, 2, 0, 16383, 100),
        _r("position_d_gain", 80, 2, 0, 16383, 0),
        _r("position_i_gain", 82, 2, 0, 16383, 0),
        _r("position_p_gain", 84, 2, 0, 16383, 800),
        _r("bus_watchdog", 98, 1, 0, 127, 0),
        _r("goal_pwm", 100, 2, -885, 885, 0, signed=True),
        _r("goal_current", 102, 2, -1193, 1193, 0, signed=True),
        _r("goal_velocity", 104, 4, -1023, 1023, 0, signed=True),
        _r("profile_acceleration", 108, 4, 0, 32767, 0),
        _r("profile_velocity", 112, 4, 0, 32767, 0),
        _r("goal_position", 116, 4, 0, 4095, 0),
        _r("realtime_tick", 120, 2),
        _r("moving", 122, 1),
        _r("moving_status", 123, 1),
        _r("present_pwm", 124, 2, signed=True),
        _r("present_current", 126, 2, signed=True),
        _r("present_velocity", 128, 4, signed=True),
        _r("present_position", 132, 4, signed=True),
        _r("velocity_trajectory", 136, 4, signed=True),
        _r("position_trajectory", 140, 4, signed=True),
        _r("present_input_voltage", 144, 2),
        _r("present_temperature", 146, 1),
    ),
    ram_start=64,
)

RX_TABLE = ControlTable(
    1,
    (
        _r("model_number", 0, 2),
        _r("firmware_version", 2, 1),
        _r("id", 3, 1, 0, 253, 1),
        _r("baud_rate", 4, 1, 0, 254, 34),
        _r("return_delay_time", 5, 1, 0, 254, 250),
        _r("cw_angle_limit", 6, 2, 0, 1023, 0),
        _r("ccw_angle_limit", 8, 2, 0, 1023, 1023),
        _r("temperature_limit", 11, 1, 0, 150, 80),
        _r("min_voltage_limit", 12, 1, 50, 250, 60),
        _r("max_voltage_limit", 13, 1, 50, 250, 240),
        _r("max_torque", 14, 2, 0, 1023, 1023),
        _r("status_return_level", 16, 1, 0, 2, 2),
        _r("alarm_led", 17, 1, 0, 127, 36),
        _r("alarm_shutdown", 18, 1, 0, 127, 36),
        _r("torque_enable", 24, 1, 0, 1, 0),
        _r("led", 25, 1, 0, 1, 0),
        _r("cw_compliance_margin", 26, 1, 0, 255, 1),
        _r("ccw_compliance_margin", 27, 1, 0, 255, 1),
        _r("cw_compliance_slope", 28, 1, 0, 254, 32),
        _r("ccw_compliance_slope", 29, 1, 0, 254, 32),
        _r("goal_position", 30, 2, 0, 1023, 0),
        _r("moving_speed", 32, 2, 0, 1023, 0),
        _r("torque_limit", 34, 2, 0, 1023, 1023),
        _r("present_position", 36, 2),
        _r("present_speed", 38, 2),
        _r("present_load", 40, 2),
        _r("present_voltage", 42, 1),
        _r("present_temperature", 43, 1),
        _r("registered", 44, 1),
        _r("moving", 46, 1),
        _r("lock", 47, 1, 0, 1, 0),
        _r("punch", 48, 2, 0, 1023, 32),
    ),
    ram_start=24,
)

LIMIT_SLACK_TICKS = 2  # a model limit may lie this far beyond a servo's range (bridge, emulator)

# Protocol 2.0 status ERROR: a number in bits 0-6 and the alert flag in bit 7
ERR2_RESULT_FAIL, ERR2_INSTRUCTION, ERR2_CRC, ERR2_DATA_RANGE = 1, 2, 3, 4
ERR2_DATA_LENGTH, ERR2_DATA_LIMIT, ERR2_ACCESS, ERR2_ALERT = 5, 6, 7, 0x80
ERR2_NAMES = {
    1: "result fail",
    2: "instruction error",
    3: "CRC error",
    4: "data range error",
    5: "data length error",
    6: "data limit error",
    7: "access error",
}
# Hardware Error Status (70) bits
HW_VOLTAGE, HW_HALL, HW_OVERHEAT, HW_ENCODER, HW_SHOCK, HW_OVERLOAD = (
    0x01,
    0x02,
    0x04,
    0x08,
    0x10,
    0x20,
)
HW_NAMES = {
    HW_VOLTAGE: "input voltage",
    HW_HALL: "motor hall sensor",
    HW_OVERHEAT: "overheating",
    HW_ENCODER: "motor encoder",
    HW_SHOCK: "electrical shock",
    HW_OVERLOAD: "overload",
}
# Moving Status (123) bits
IN_POSITION, PROFILE_ONGOING, FOLLOWING_ERROR = 0x01, 0x02, 0x08
PROFILE_TRAPEZOID = 0x30
# Protocol 1.0 status ERROR bits
ERR1_VOLTAGE, ERR1_ANGLE, ERR1_OVERHEAT, ERR1_RANGE = 0x01, 0x02, 0x04, 0x08
ERR1_CHECKSUM, ERR1_OVERLOAD, ERR1_INSTRUCTION = 0x10, 0x20, 0x40
ERR1_NAMES = {
    ERR1_VOLTAGE: "input voltage",
    ERR1_ANGLE: "angle limit",
    ERR1_OVERHEAT: "overheating",
    ERR1_RANGE: "range",
    ERR1_CHECKSUM: "checksum",
    ERR1_OVERLOAD: "overload",
    ERR1_INSTRUCTION: "instruction",
}
ERR1_HARDWARE = ERR1_VOLTAGE | ERR1_OVERHEAT | ERR1_OVERLOAD  # the servo itself is in trouble
RX_SPEED_UNIT = 0.111 * 2 * math.pi / 60  # rad/s per Moving Speed unit (0.111 rpm)
X_BAUD = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000}


@dataclass(frozen=True, eq=False)
class ServoModel:
    name: str
    number: int
    table: ControlTable
    ticks: int  # encoder ticks over `span`
    span: float  # rad covered by ticks 0 .. ticks (X: one turn; RX: 300 degrees)
    stall_torque: float  # Nm, for the docs and the choice of model per joint

    @property
    def protocol(self) -> int:
        return self.table.protocol

    @property
    def max_tick(self) -> int:
        return self.ticks - 1

    @property
    def ticks_per_rad(self) -> float:
        return self.ticks / self.span

    @property
    def resolution(self) -> float:
        """One encoder tick, rad."""
        return self.span / self.ticks


MODELS = {
    m.name: m
    for m in (
        ServoModel("XM430-W350", 1020, X_TABLE, 4096, 2 * math.pi, 4.1),
        ServoModel("XL430-W250", 1060, X_TABLE, 4096, 2 * math.pi, 1.5),
        ServoModel("RX-64", 64, RX_TABLE, 1024, math.radians(300), 6.4),
        ServoModel("RX-28", 28, RX_TABLE, 1024, math.radians(300), 3.7),
    )
}
MODEL_BY_NUMBER = {(m.protocol, m.number): m for m in MODELS.values()}


def baud_register(model: ServoModel, baud: int) -> int | None:
    """The Baud Rate register value for `baud`, or None if the model cannot run at it."""
    if model.protocol == 2:
        return next((k for k, v in X_BAUD.items() if v == baud), None)
    value = round(2_000_000 / baud) - 1
    ok = 0 <= value <= 254 and abs(2_000_000 / (value + 1) - baud) / baud < 0.03
    return value if ok else None


def error_names(names: dict[int, str], bits: int) -> str:
    return ", ".join(name for bit, name in names.items() if bits & bit) or f"0x{bits:02x}"
