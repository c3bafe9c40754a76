"""A bus of Dynamixel servos as an emulator front end: the part both protocol generations
share (`dxl2.py` and `dxl1.py` add their packets and instructions).

One servo per arm joint, IDs 1..n, each with its control table in a bytearray (EEPROM kept
over a reboot), a zero offset and a direction drawn from the seed (how the horn was mounted:
raw ticks = zero + direction * q * ticks_per_rad), so that a host must calibrate. A goal
written to a servo with its torque on starts that servo's profile on the arm; the goals of
one SYNC_WRITE start together. Moving and Present Position follow the arm.

What the emulator assumes where the e-Manual leaves it open (docs/hardware.md):
- a profile is the shared minimum-jerk curve over the time span (Protocol 2.0, time-based
  profile: Profile Velocity in ms) or over distance / Moving Speed (Protocol 1.0);
- a servo is "moving" (Moving = 1) until the arm's settle rule has decided (REACHED, STALL,
  TIMEOUT); Moving Status reports In-Position (within 500 urad of the goal) and, after a
  TIMEOUT, Following Error; Protocol 1.0 has no Moving Status, and a servo that timed out
  keeps Moving = 1 (its goal command never completed);
- enabling torque drives to the Goal Position register, which holds the pose of power-on:
  a host that moved the arm by hand must write the present pose first (as a careful host
  does anyway);
- with torque off the arm stays where it stopped (the model's links are gravity-compensated).
"""

from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hw_bridge import messages as m
from hw_bridge.dynamixel.packets import PING, Instruction, Splitter
from hw_bridge.dynamixel.tables import (
    FOLLOWING_ERROR,
    IN_POSITION,
    LIMIT_SLACK_TICKS,
    MODELS,
    PROFILE_ONGOING,
    PROFILE_TRAPEZOID,
    RX_SPEED_UNIT,
    Register,
    ServoModel,
    baud_register,
)
from hw_bridge.emulator.arm import ServoArm
from hw_bridge.emulator.host import PtyDevice
from hw_bridge.faults import BUS, FaultPlan

PROTOCOLS = {"dynamixel": 2, "dynamixel-1": 1}
# shoulder and elbow joints carry the arm, the wrist only the pointer (MJCF servo classes)
DEFAULT_MODELS = {
    2: ("XM430-W350",) * 4 + ("XL430-W250",) * 3,
    1: ("RX-64",) * 4 + ("RX-28",) * 3,
}
OVERLOAD = 0x20  # Hardware Error Status (2.0) and status ERROR (1.0) agree on this bit
VELOCITY_UNIT = 0.229 * 2 * math.pi / 60  # rad/s per Profile Velocity unit (velocity-based)


@dataclass(frozen=True)
class GoalChange:
    """One servo's goal register changed: the bus's own record of what was commanded."""

    servo_id: int
    joint: int
    goal: int  # ticks as written (Protocol 2.0: before Homing Offset)
    profile: int  # Profile Velocity (ms) or Moving Speed (units) in force
    packet: int  # received-packet number that carried it
    torque: bool  # the servo was driving (a goal with torque off moves nothing)


class Servo:
    """One servo's control table and mounting."""

    def __init__(self, model: ServoModel, servo_id: int, joint: int, zero: int, direction: int):
        self.model = model
        self.table = model.table
        self.id = servo_id
        self.joint = joint
        self.zero = zero
        self.direction = direction
        self.mem = bytearray(self.table.size)
        self.hardware_error = 0
        self.mute = 0.0  # received packets left during which this servo stays silent
        for reg in self.table.registers:
            if reg.writable and reg.addr < self.table.ram_start:
                self.put(reg, reg.default)
        self.put(self.table["model_number"], model.number)
        self.put(self.table["firmware_version"], 45 if model.protocol == 2 else 36)
        self.put(self.table["id"], servo_id)
        self.reboot()

    def reboot(self) -> None:
        """RAM back to its defaults; hardware errors cleared; goal = where the servo is."""
        for reg in self.table.registers:
            if reg.addr >= self.table.ram_start:
                self.put(reg, reg.default if reg.writable else 0)
        self.hardware_error = 0

    def get(self, reg: Register) -> int:
        raw = self.mem[reg.addr : reg.addr + reg.size]
        return int.from_bytes(raw, "little", signed=reg.signed)

    def put(self, reg: Register, value: int) -> None:
        self.mem[reg.addr : reg.addr + reg.size] = int(value).to_bytes(
            reg.size, "little", signed=reg.signed
        )

    def __getitem__(self, name: str) -> int:
        return self.get(self.table[name])

    def __setitem__(self, name: str, value: int) -> None:
        self.put(self.table[name], value)

    @property
    def torque(self) -> bool:
        return bool(self["torque_enable"])

    def raw(self, q: float) -> float:
        """Encoder ticks at joint angle q (unrounded)."""
        return self.zero + self.direction * q * self.model.ticks_per_rad

    def angle(self, raw: float) -> float:
        return self.direction * (raw - self.zero) / self.model.ticks_per_rad


def draw_mounting(
    rng: random.Random, model: ServoModel, lower: float, upper: float
) -> tuple[int, int]:
    """A direction and a zero offset that keep the joint's limits on the encoder."""
    direction = rng.choice((1, -1))
    tpr = model.ticks_per_rad
    a, b = (lower * tpr, upper * tpr) if direction > 0 else (-upper * tpr, -lower * tpr)
    first = math.ceil(-LIMIT_SLACK_TICKS - a)
    last = math.floor(model.max_tick + LIMIT_SLACK_TICKS - b)
    if first > last:
        raise ValueError(f"{model.name} cannot cover a joint range of {upper - lower:.3f} rad")
    return direction, rng.randint(first, last)


class ServoBus:
    """The shared part of a Dynamixel bus front end; `dxl2.Protocol2Bus` and
    `dxl1.Protocol1Bus` add the protocol."""

    protocol = 0

    def __init__(
        self,
        arm: ServoArm,
        *,
        seed: int = 0,
        baud: int = 1_000_000,
        models: tuple[str, ...] | None = None,
    ) -> None:
        self.arm = arm
        self.config = arm.config
        names = models or DEFAULT_MODELS[self.protocol][: self.config.n]
        if len(names) != self.config.n:
            raise ValueError(f"need {self.config.n} servo models, got {len(names)}")
        rng = random.Random(seed)
        self.servos: list[Servo] = []
        for j, name in enumerate(names):
            model = MODELS[name]
            if model.protocol != self.protocol:
                raise ValueError(f"{name} does not speak Protocol {self.protocol}.0")
            lo, hi = float(self.config.lower[j]), float(self.config.upper[j])
            direction, zero = draw_mounting(rng, model, lo, hi)
            servo = Servo(model, j + 1, j, zero, direction)
            rate = baud_register(model, baud)
            if rate is not None:
                servo["baud_rate"] = rate
            self.servos.append(servo)
        self.record: list[GoalChange] = []
        self.muted = 0  # the last servo a mute fault silenced, and the last overloaded one
        self.overloaded = 0
        self.rewrites = 0  # goal writes that repeated the register's value (moved nothing)
        # a load each servo carries besides its effort (share of the maximum, signed): the
        # weight of a real arm's links, which the model's gravity compensation takes away
        self.weight = np.zeros(self.config.n)
        self._host: PtyDevice | None = None
        self._splitter = Splitter(self.protocol)
        self._t0 = time.monotonic()
        self._sync_goals()

    # ---- what tests and the CLI look at --------------------------------------------------------

    @property
    def host(self) -> PtyDevice:
        assert self._host is not None, "attach the bus to a PtyDevice first"
        return self._host

    def by_id(self, servo_id: int) -> Servo | None:
        return next((s for s in self.servos if s["id"] == servo_id), None)

    def goals(self, joint: int) -> list[int]:
        """The goals written to one joint's servo, in order, each change once."""
        return [c.goal for c in self.record if c.joint == joint]

    @property
    def moves_executed(self) -> int:
        """Distinct goal poses the arm was sent to (a SYNC_WRITE counts once)."""
        return len({c.packet for c in self.record if c.torque})

    def place_by_hand(self, q: np.ndarray) -> None:
        """Someone moves the arm with the torque off (calibration): the goals stay."""
        if any(s.torque for s in self.servos):
            raise ValueError("the servos hold their pose: turn the torque off first")
        self.arm.place(np.asarray(q, dtype=float))

    def overload(self, joint: int) -> None:
        """The servo of `joint` shuts down: overload, torque off, alert on every status."""
        servo = self.servos[joint]
        servo.hardware_error |= OVERLOAD
        self._torque_off(servo)

    # ---- the host's calls ---------------------------------------------------------------------

    def attach(self, host: PtyDevice) -> None:
        self._host = host

    def reopened(self) -> None:
        self._splitter = Splitter(self.protocol)

    def split(self, data: bytes, now: float) -> list[bytes]:
        return self._splitter.feed(data, now)

    read_instructions: ClassVar[frozenset[int]] = frozenset()  # answered at level 1

    def serve(
        self, ins: Instruction, kinds: dict[str, float | None], now: float
    ) -> list[tuple[bytes, float]]:
        """One request: the bus's faults, the registers as the arm is now, the replies."""
        for servo in self.servos:  # a muted servo counts the bus's requests, not its own
            servo.mute = max(0.0, servo.mute - 1)
        self.faults_for(kinds)
        self.arm.catch_up(now)
        self.snapshot()  # registers report the arm as it is now
        replies = self._dispatch(ins, now, self.host.counters.rx_packets)
        return self.answering(replies, ins.inst in self.read_instructions, ins.inst == PING)

    def _dispatch(self, ins: Instruction, now: float, packet: int) -> list[tuple[Servo, bytes]]:
        raise NotImplementedError

    def tick(self, now: float) -> None:
        host = self.host
        if host.hung_since is not None:
            self.arm.pause(now - host.hung_since)
        self.arm.catch_up(now)

    def next_wakeup(self, now: float) -> float:
        tick = self.arm.next_tick_at()
        return now + 0.5 if tick is None else tick

    def faults_for(self, kinds: dict[str, float | None]) -> None:
        """The bus's own fault kinds, on one servo drawn by the host's seeded generator."""
        if "mute" in kinds:
            servo = self.host.rng.choice(self.servos)
            servo.mute = float(kinds["mute"] or 0)
            self.muted = servo.id
        if "overload" in kinds:
            servo = self.host.rng.choice(self.servos)
            self.overload(servo.joint)
            self.overloaded = servo.id

    # ---- registers ----------------------------------------------------------------------------

    def _sync_goals(self) -> None:
        """At power-on each Goal Position is the present position (before Homing Offset)."""
        q = self.arm.measured()
        for servo in self.servos:
            servo["goal_position"] = self._present(servo, q)

    def _present(self, servo: Servo, q: np.ndarray) -> int:
        raw = round(servo.raw(float(q[servo.joint])))
        if self.protocol == 2:
            return raw + servo["homing_offset"]
        return min(max(raw, 0), servo.model.max_tick)

    def snapshot(self) -> None:
        """What the arm is doing now, once per request (every servo's registers read it)."""
        arm = self.arm
        profiling = arm.profiling()
        self._snap = (
            arm.measured(),
            profiling,
            arm.in_position() & ~profiling,
            arm.effort(),
            arm.busy,
            arm.outcome == m.DoneResult.TIMEOUT,
        )

    def refresh(self, servo: Servo, now: float) -> None:
        """Fill the registers that report the arm, before a read (after `snapshot`)."""
        q, profiling_all, in_position_all, effort_all, busy, timeout = self._snap
        j = servo.joint
        profiling, in_position = bool(profiling_all[j]), bool(in_position_all[j])
        timed_out = timeout and not in_position
        effort = float(np.clip(effort_all[j] + self.weight[j], -1.0, 1.0)) * servo.direction
        servo["present_position"] = self._present(servo, q)
        if self.protocol == 2:
            servo["moving"] = int(busy)
            status = (IN_POSITION if in_position else 0) | (PROFILE_ONGOING if profiling else 0)
            status |= (FOLLOWING_ERROR if timed_out else 0) | PROFILE_TRAPEZOID
            servo["moving_status"] = status
            servo["present_current"] = round(effort * 1000)  # 0.1 % of the limit
            servo["realtime_tick"] = int((now - self._t0) * 1000) % 32768
            servo["present_input_voltage"] = 120
            servo["present_temperature"] = 32
            servo.put(servo.table["hardware_error_status"], servo.hardware_error)
        else:
            servo["moving"] = int(busy or timed_out)
            load = min(1023, round(abs(effort) * 1023))
            servo["present_load"] = load | (1024 if effort < 0 else 0)
            servo["present_voltage"] = 120
            servo["present_temperature"] = 32

    # the protocol's error code for each way a write can fail
    errors: ClassVar[dict[str, int]] = {}
    eeprom_locked = False  # X series: EEPROM writes need the torque off

    def write(self, servo: Servo, addr: int, data: bytes, packet: int) -> tuple[int, bool]:
        """Apply a write to one servo, all of it or none: (error, whether a profile starts)."""
        table = servo.table
        end = addr + len(data)
        regs = [r for r in table.registers if r.addr < end and r.addr + r.size > addr]
        if not regs or end > table.size:
            return self.errors["access"], False
        if regs[0].addr < addr or regs[-1].addr + regs[-1].size > end:
            return self.errors["length"], False
        values = {}
        for reg in regs:
            if not reg.writable or (
                self.eeprom_locked and reg.addr < table.ram_start and servo.torque
            ):
                return self.errors["access"], False
            chunk = data[reg.addr - addr : reg.addr - addr + reg.size]
            value = int.from_bytes(chunk, "little", signed=reg.signed)
            if not reg.lo <= value <= reg.hi or not self.supported(reg.name, value):
                return self.errors["range"], False
            values[reg.name] = value
        if "goal_position" in values:
            lo, hi = self.goal_limits(servo)
            if not lo <= values["goal_position"] <= hi:
                return self.errors["limit"], False
        if values.get("torque_enable") and servo.hardware_error:
            return self.errors["fail"], False  # a shut-down servo needs a reboot first
        old_goal, old_torque = servo["goal_position"], servo["torque_enable"]
        for name, value in values.items():
            servo[name] = value
        move = False
        if "torque_enable" in values:
            move = self.torque_written(servo, old_torque)
        if "goal_position" in values:
            move = self.goal_written(servo, old_goal, packet) or move
        return 0, move

    def supported(self, name: str, value: int) -> bool:
        """Values the emulator does not model are refused as out of range."""
        return True

    def goal_limits(self, servo: Servo) -> tuple[int, int]:
        raise NotImplementedError

    def sync_write(self, addr: int, length: int, body: bytes, packet: int) -> None:
        """(ID, data) records of `length` bytes at `addr`: no status, the goals start together;
        a malformed packet is ignored by every servo."""
        if length < 1 or len(body) % (length + 1):
            return
        moving = []
        for i in range(0, len(body), length + 1):
            servo = self.by_id(body[i])
            if servo is not None:
                _, move = self.write(servo, addr, body[i + 1 : i + 1 + length], packet)
                if move:
                    moving.append(servo)
        self.drive(moving, packet)

    def answering(
        self, replies: list[tuple[Servo, bytes]], read: bool, ping: bool
    ) -> list[tuple[bytes, float]]:
        """The status packets that go out (Status Return Level, muted servos), each after
        the Return Delay Time of its servo, in turn."""
        out = []
        delay = 0.0
        for servo, data in replies:
            level = servo["status_return_level"]
            if servo.mute > 0 or not (ping or level >= (1 if read else 2)):
                continue
            delay += servo["return_delay_time"] * 2e-6
            out.append((data, delay))
        return out

    def _torque_off(self, servo: Servo) -> None:
        servo["torque_enable"] = 0
        mask = np.zeros(self.config.n, bool)
        mask[servo.joint] = True
        self.arm.hold(mask)

    def _duration(self, servo: Servo, target: float) -> float:
        """How long a servo's profile to `target` takes, from what its registers say."""
        period = self.arm.control_period
        distance = abs(target - float(self.arm.goal[servo.joint]))
        if self.protocol == 2:
            pv = servo["profile_velocity"]
            if servo["drive_mode"] & 0x04:
                return max(pv / 1e3, period)  # time-based: the span in ms (0: at once)
            speed = pv * VELOCITY_UNIT
        else:
            speed = (servo["moving_speed"] or 1023) * RX_SPEED_UNIT  # 0: the servo's fastest
        return max(distance / speed if speed > 0 else 0.0, period)

    def drive(self, servos: list[Servo], packet: int) -> None:
        """Start the profiles of servos whose goal changed in one packet, together."""
        if not servos:
            return
        mask = np.zeros(self.config.n, bool)
        target = self.arm.goal
        length = np.ones(self.config.n)
        for servo in servos:
            goal = servo["goal_position"]
            raw = goal - servo["homing_offset"] if self.protocol == 2 else goal
            j = servo.joint
            target[j] = servo.angle(raw)
            length[j] = self._duration(servo, target[j])
            mask[j] = True
        self.arm.command(target, length, mask)

    def goal_written(self, servo: Servo, old: int, packet: int) -> bool:
        """Record a goal write; True when the servo must start a profile for it."""
        new = servo["goal_position"]
        profile = servo["profile_velocity"] if self.protocol == 2 else servo["moving_speed"]
        if new == old:
            self.rewrites += 1
            return False
        self.record.append(GoalChange(servo.id, servo.joint, new, profile, packet, servo.torque))
        return servo.torque

    def torque_written(self, servo: Servo, old: int) -> bool:
        """Torque on: drive to the goal register (True if that moves); off: hold."""
        if not servo.torque:
            if old:
                self._torque_off(servo)
            return False
        present = self._present(servo, self.arm.measured())
        return not old and servo["goal_position"] != present


class BusEmulator(PtyDevice):
    """A Dynamixel servo bus on a pty: `PtyDevice` + a protocol front end + an arm."""

    def __init__(
        self,
        arm: ServoArm,
        protocol: str = "dynamixel",
        link: str | None = None,
        *,
        faults: str | FaultPlan | None = None,
        seed: int = 0,
        models: tuple[str, ...] | None = None,
        **host: Any,
    ) -> None:
        """`host`: PtyDevice's options (baud, realistic, latency_ms, echo)."""
        from hw_bridge.emulator.dxl1 import Protocol1Bus
        from hw_bridge.emulator.dxl2 import Protocol2Bus

        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown bus protocol {protocol!r} (known: {', '.join(PROTOCOLS)})")
        front_type = Protocol2Bus if PROTOCOLS[protocol] == 2 else Protocol1Bus
        baud = host.get("baud", 1_000_000)
        self.bus = front_type(arm, seed=seed, baud=baud, models=models)
        self.arm = arm
        self.config = arm.config
        self.protocol = protocol
        plan = faults if isinstance(faults, FaultPlan) else FaultPlan.parse(faults, BUS)
        super().__init__(self.bus, link, faults=plan, seed=seed, **host)

    @property
    def servos(self) -> list[Servo]:
        return self.bus.servos

    @property
    def record(self) -> list[GoalChange]:
        with self.lock:
            return list(self.bus.record)

    @property
    def moves_executed(self) -> int:
        with self.lock:
            return self.bus.moves_executed

    def place_by_hand(self, q: np.ndarray) -> None:
        self.submit(lambda: self.bus.place_by_hand(q))

    def jog_by_hand(self, joint: int, delta: float) -> None:
        """Someone turns one joint by hand from where it is now (read and placed on the
        loop, so no step of the arm comes in between)."""

        def jog() -> None:
            q = self.arm.measured()
            q[joint] += delta
            self.bus.place_by_hand(q)

        self.submit(jog)

    def overload(self, joint: int) -> None:
        self.submit(lambda: self.bus.overload(joint))
