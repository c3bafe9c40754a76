"""`DynamixelBridge`: the Bridge over a Dynamixel servo bus driven straight from the PC
(a USB-RS485 adapter such as U2D2) with the vendor's SDK, Protocol 2.0 (X series) or 1.0
(RX series), chosen by the bus file.

Moves are planned on the host with the one copy of the limit and velocity rules
(`plan_move`), converted to ticks through the calibration, and written to all servos in
one SYNC_WRITE (2.0: Profile Acceleration, Profile Velocity = the duration in ms, Goal
Position; 1.0: Goal Position and a Moving Speed per joint from its distance), so that the
joints start and arrive together. A SYNC_WRITE has no status packet, so the goals are read
back and re-sent to any servo that did not take them. Goals are absolute: re-sending one
never moves a joint twice, which makes a replay exactly-once without sequence numbers
(docs/hardware.md). Target ids are the host's own (the servos know none): strictly
increasing, an old one is DUPLICATE.

How a move ended is read from the servos once they stop moving: Protocol 2.0's Moving
Status (In-Position: REACHED; Following Error: TIMEOUT; neither: STALL, held short of the
goal); Protocol 1.0 has no such register: a press (a goal in the board) that stopped with
a servo still loaded is held by the board (STALL), any move that stopped far short of its
goal is held by something (STALL), one still moving past the settle time TIMEOUT; a free
move that stopped near its goal is REACHED, however loaded (a real arm's servos carry its
weight at rest). A servo bus senses no touch: touch
events come from the measured pose by the model's touch rule (DeviceInfo.touch = "pose").
"""

from __future__ import annotations

import contextlib
import random
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from hw_bridge import messages as m
from hw_bridge.bridge import (
    ArmConfig,
    BridgeEvent,
    BridgeStatus,
    DeviceInfo,
    MoveAck,
    MoveDone,
    gate_move,
    move_ack,
    move_request,
    plan_move,
)
from hw_bridge.dynamixel.access import BusAccess
from hw_bridge.dynamixel.bus_file import BusFile, JointServo, limit_ticks
from hw_bridge.dynamixel.tables import (
    FOLLOWING_ERROR,
    IN_POSITION,
    LIMIT_SLACK_TICKS,
    RX_SPEED_UNIT,
    RX_TABLE,
    X_TABLE,
)
from hw_bridge.errors import (
    BridgeError,
    BusError,
    JointOutsideLimits,
    LimitsMismatch,
    LimitsOutOfRange,
    MoveTimeout,
    ServoFault,
    ServoMissing,
    WrongModel,
)

MAX_PROFILE_MS = 32737  # Profile Velocity's range in time-based mode
POLL_S = (0.02, 0.1)  # between polls after a profile ends: 1/20 of the move, within these
SETTLE_S = 0.5  # the protocol's settle time after the profile, before TIMEOUT
DEADLINE_MARGIN_S = 0.5
STALL_LOAD = 0.006  # Protocol 1.0: a press loaded above this share of the maximum = held
HELD_TICKS = 8  # Protocol 1.0: a servo stopped this far off its goal is held (RX: 41 mrad)
STOP_MS = 100  # a STOP's profile: from where the setpoint is to the present pose
DONE_KEPT = 64  # completed moves remembered for a late wait_done


@dataclass
class _Move:
    target_id: int
    ticks: dict[int, int]  # goal by servo id
    origin: dict[int, int]  # the goals before it (Protocol 1.0 speeds come from the distance)
    q_urad: np.ndarray  # the plan's exact target (the next move plans from it)
    duration_ms: int
    started: float  # monotonic time of the goal write


def _int(data: bytes, signed: bool = False) -> int:
    return int.from_bytes(data, "little", signed=signed)


class DynamixelBridge:
    """A Dynamixel bus behind the Bridge interface. Thread-safe; use as a context manager."""

    def __init__(
        self,
        bus: BusFile,
        config: ArmConfig,
        *,
        port: str | None = None,
        baud: int | None = None,
        retries: int = 4,
        reconnect_timeout: float = 2.0,
        release_on_close: bool = False,
        seed: int | None = None,
    ) -> None:
        bus.check_joints(config.joint_names)
        self.bus_file = bus
        self.port = port or bus.port
        self.baud = baud or bus.baud
        self.protocol = bus.protocol
        self._config = config
        self.release_on_close = release_on_close
        self.table = X_TABLE if self.protocol == 2 else RX_TABLE
        self.joints = bus.joints
        self.ids = [j.servo_id for j in bus.joints]
        self.log: list[dict[str, Any]] = []  # link events for the replay log
        self.access = BusAccess(
            self.port,
            self.baud,
            self.protocol,
            {j.servo_id: j.label for j in bus.joints},
            retries=retries,
            reconnect_timeout=reconnect_timeout,
            log=self.log,
        )
        self.resolution = max(j.model.resolution for j in bus.joints)
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._limits: dict[int, tuple[int, int]] = {}
        self._info: DeviceInfo | None = None
        self._t0 = time.monotonic()
        self._reset_state(np.asarray(config.home, dtype=float))

    def _reset_state(self, q: np.ndarray) -> None:
        self._goal_urad = m.to_urad(q)
        self._ticks = self._to_ticks(q)
        self._pending: _Move | None = None
        self._settled: deque[float] = deque(maxlen=8)  # recent moves' time from profile end
        self._last_target = self._done_target = 0
        self._done_result = m.DoneResult.REACHED
        self._done: OrderedDict[int, MoveDone] = OrderedDict()
        self._faults = 0
        self._present: dict[int, int] = {}  # raw ticks of the last pose read
        self._q_fresh = False  # the pose was read during this call
        self._events: list[BridgeEvent] = []
        self._q = q.copy()
        self._touching = self._config.touching(q)

    # ---- registers -------------------------------------------------------------------------

    def _span(self, first: str, last: str) -> tuple[int, int]:
        return self.table.span(first, last)

    def _addr(self, name: str) -> int:
        return self.table[name].addr

    def _read_each(self, name: str, signed: bool = False) -> dict[int, int]:
        reg = self.table[name]
        data = self.access.group_read(self.ids, reg.addr, reg.size)
        return {i: int.from_bytes(d, "little", signed=signed) for i, d in data.items()}

    def _pose(self) -> np.ndarray:
        """Present positions as joint angles (with Fault.SERVO latched, from statuses that
        carry its alert too)."""
        with self._alerts_known():
            self._present = self._read_each("present_position", self.protocol == 2)
        q = np.array([j.angle(self._present[j.servo_id]) for j in self.joints])
        self._q, self._q_fresh = q, True
        return q

    def _alerts_known(self) -> contextlib.AbstractContextManager[None]:
        if self._faults & int(m.Fault.SERVO):
            return self.access.knowing_alerts()
        return contextlib.nullcontext()

    @contextlib.contextmanager
    def _latching(self) -> Iterator[None]:
        """A servo that reports a hardware error latches Fault.SERVO (moves refused until
        clear_fault): the others are held where they are, the move in hand ends ABORTED."""
        try:
            yield
        except ServoFault:
            self._faults |= int(m.Fault.SERVO)
            self._hold_after_failure()
            if self._pending is not None:
                self._finish(m.DoneResult.ABORTED, self._q)
            raise

    def _hold_after_failure(self) -> None:
        """Best effort: after a goal write that failed part-way or a servo fault, servos that
        took a goal are moving; hold them (if the bus still answers and torque is on)."""
        if self._faults & int(m.Fault.ESTOP):
            return
        with contextlib.suppress(BridgeError), self._alerts_known():
            q = self._pose()
            self._hold_here(q)
            self._goal_urad = m.to_urad(q).astype(np.int64)

    # ---- connection ----------------------------------------------------------------------------

    def __enter__(self) -> DynamixelBridge:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open_and_find(self) -> int:
        """Open the port, ping every servo of the bus file, check the models; the first
        servo's firmware version (DeviceInfo carries one)."""
        self.access.close()
        self.access.open()
        found = {i: self.access.ping(i) for i in self.ids}
        for i in [i for i in self.ids if found[i] is None]:
            # the bus file says it is there: look again, patiently (a loaded host can hold
            # statuses back for a while); past one that stays silent, once more each
            found[i] = self.access.ping(i, patient=True)
            if found[i] is None:
                found.update({k: self.access.ping(k) for k in self.ids if found[k] is None})
                break
        missing = [j for j in self.joints if found[j.servo_id] is None]
        if len(missing) == len(self.joints):
            raise ServoMissing(
                f"no servo answered on {self.port} at {self.baud} baud (Protocol "
                f"{self.protocol}.0): power, wiring, baud rate or protocol of the bus file?"
            )
        if missing:
            names = ", ".join(j.label for j in missing)
            raise ServoMissing(f"{names} did not answer a ping: wiring, power or its id?")
        for j in self.joints:
            if found[j.servo_id] != j.model.number:
                raise WrongModel(
                    f"{j.label} is model number {found[j.servo_id]}, the bus file says "
                    f"{j.model.name} ({j.model.number})"
                )
        return self._read_reg(self.ids[0], "firmware_version")

    def inspect(self) -> dict[str, Any]:
        """Read-only: models, errors and present pose, nothing written (replay --dry-run)."""
        with self._lock:
            try:
                self._open_and_find()
                self._check_hardware()
                q = self._pose()
            finally:
                self.access.close()
        return {
            "port": self.port,
            "baud": self.baud,
            "protocol": self.protocol,
            "servos": [
                {"joint": j.name, "id": j.servo_id, "model": j.model.name} for j in self.joints
            ],
            "q_measured": q.tolist(),
        }

    def connect(self) -> DeviceInfo:
        """Find the servos, set them up (torque off only where EEPROM must change), write the
        present pose as the goal, then enable torque: nothing moves."""
        with self._lock:
            try:
                firmware = self._open_and_find()
                self._check_hardware()
                self._limits = self._servo_limits()
                self._configure()
                q = self._pose()
                present = self._present
                self._reset_state(q)
                self._present = present
                self._hold_present(q)
                self._set_torque(True)
            except BaseException:
                self.access.close()
                raise
            self._t0 = time.monotonic()
            self._info = DeviceInfo(
                "dynamixel",
                self.port,
                self.baud,
                self.protocol,
                (firmware, 0, 0),
                0,
                self._rng.getrandbits(32) | 1,
                self._config.limits_hash,
                m.ResetCause.POWER_ON,
                resolution_rad=self.resolution,
                touch="pose",
            )
            return self._info

    def close(self) -> None:
        with self._lock:
            if self._info is not None and self.release_on_close:
                self.access.broadcast_write(self._addr("torque_enable"), b"\x00")
            self.access.close()
            self._info = None

    @property
    def info(self) -> DeviceInfo | None:
        return self._info

    @property
    def config(self) -> ArmConfig:
        return self._config

    def _check_hardware(self) -> None:
        if self.protocol == 2:  # (1.0: any status packet carries the error bits, checked)
            self._read_each("hardware_error_status")  # the alert bit raises, naming the cause

    def _servo_limits(self) -> dict[int, tuple[int, int]]:
        cfg = self._config
        out = {}
        for k, j in enumerate(self.joints):
            try:
                out[j.servo_id] = limit_ticks(
                    j, float(cfg.lower[k]), float(cfg.upper[k]), LIMIT_SLACK_TICKS
                )
            except ValueError as exc:
                raise LimitsOutOfRange(str(exc)) from None
        return out

    def _wanted_eeprom(self, j: JointServo) -> dict[str, int]:
        lo, hi = self._limits[j.servo_id]
        if self.protocol == 2:
            return {
                "return_delay_time": 0,
                "drive_mode": 4,  # time-based profile, normal direction
                "operating_mode": 3,  # position control
                "homing_offset": 0,  # the bus file's offset is the only one
                "max_position_limit": hi,
                "min_position_limit": lo,
            }
        return {"return_delay_time": 0, "cw_angle_limit": lo, "ccw_angle_limit": hi}

    def _configure(self) -> None:
        """Write only the EEPROM values that differ (a servo's torque goes off for it)."""
        names = list(self._wanted_eeprom(self.joints[0]))
        have = self._read_registers(names)
        for j in self.joints:
            wanted = self._wanted_eeprom(j)
            wrong = [n for n in names if have[j.servo_id][n] != wanted[n]]
            if not wrong:
                continue
            if self.protocol == 2:
                self.access.write(j.servo_id, self._addr("torque_enable"), b"\x00")
            for name in wrong:
                reg = self.table[name]
                value = wanted[name].to_bytes(reg.size, "little", signed=reg.signed)
                self.access.write(j.servo_id, reg.addr, value)
            back = {n: self._read_reg(j.servo_id, n) for n in wrong}
            bad = [n for n in wrong if back[n] != wanted[n]]
            if bad:
                raise LimitsMismatch(
                    f"{j.label}: {', '.join(bad)} read back {[back[n] for n in bad]}, wrote "
                    f"{[wanted[n] for n in bad]}: the servo keeps other settings"
                )

    def _read_registers(self, names: list[str]) -> dict[int, dict[str, int]]:
        """Several registers of every servo in one read of the span that holds them."""
        regs = [self.table[n] for n in names]
        first = min(r.addr for r in regs)
        length = max(r.addr + r.size for r in regs) - first
        data = self.access.group_read(self.ids, first, length)
        return {
            i: {
                r.name: int.from_bytes(
                    d[r.addr - first : r.addr - first + r.size], "little", signed=r.signed
                )
                for r in regs
            }
            for i, d in data.items()
        }

    def _read_reg(self, servo_id: int, name: str) -> int:
        reg = self.table[name]
        return self.access.read_int(servo_id, reg.addr, reg.size, reg.signed)

    def _set_torque(self, on: bool) -> None:
        addr = self._addr("torque_enable")
        for i in self.ids:
            self.access.write(i, addr, b"\x01" if on else b"\x00")
        back = self._read_each("torque_enable")
        off = [j.label for j in self.joints if back[j.servo_id] != int(on)]
        if off:
            raise ServoFault(f"{', '.join(off)}: torque did not turn {'on' if on else 'off'}")

    def _hold_present(self, q: np.ndarray) -> None:
        """Goal = the pose just read, before torque goes on; refused for a joint beyond its
        limits (moved there by hand): its goal would be the servo's limit, and torque on
        would drive it there."""
        for k, j in enumerate(self.joints):
            lo, hi = self._limits[j.servo_id]
            if not lo <= self._present[j.servo_id] <= hi:
                lower, upper = float(self._config.lower[k]), float(self._config.upper[k])
                raise JointOutsideLimits(
                    f"{j.label} is at {q[k]:+.3f} rad, outside its limits [{lower:+.3f}, "
                    f"{upper:+.3f}]: torque on would drive it to the limit; move it inside by "
                    "hand and try again"
                )
        self._hold_here(q)

    def _hold_here(self, q: np.ndarray) -> None:
        """Goal = present pose (before torque goes on, or to stop)."""
        ticks = self._to_ticks(q)
        self._write_goals(ticks, STOP_MS, self._ticks)
        self._ticks = ticks

    def _to_ticks(self, q: np.ndarray) -> dict[int, int]:
        """Goal ticks for joint angles, inside each servo's position limits."""
        out = {}
        for j, angle in zip(self.joints, q, strict=True):
            lo, hi = self._limits.get(j.servo_id, (0, j.model.max_tick))
            out[j.servo_id] = min(max(round(j.raw(float(angle))), lo), hi)
        return out

    def _goal_records(
        self, ticks: dict[int, int], duration_ms: int, origin: dict[int, int]
    ) -> tuple[int, int, dict[int, bytes]]:
        if self.protocol == 2:
            addr, length = self._span("profile_acceleration", "goal_position")
            data = {
                i: (duration_ms // 4).to_bytes(4, "little")
                + duration_ms.to_bytes(4, "little")
                + ticks[i].to_bytes(4, "little")
                for i in ticks
            }
            return addr, length, data
        addr, length = self._span("goal_position", "moving_speed")
        data = {}
        for j in self.joints:
            if j.servo_id not in ticks:
                continue
            distance = abs(ticks[j.servo_id] - origin[j.servo_id]) / j.model.ticks_per_rad
            speed = distance / (duration_ms / 1e3) / RX_SPEED_UNIT
            units = min(1023, max(1, round(speed)))
            data[j.servo_id] = ticks[j.servo_id].to_bytes(2, "little") + units.to_bytes(2, "little")
        return addr, length, data

    def _write_goals(self, ticks: dict[int, int], duration_ms: int, origin: dict[int, int]) -> None:
        """One SYNC_WRITE (profile and goal in one packet: one CRC, all or nothing), then the
        goal registers read back; re-sent to the servos that did not take it."""
        addr, length, data = self._goal_records(ticks, duration_ms, origin)
        goal = self.table["goal_position"]
        todo = dict(data)
        for _ in range(self.access.retries + 1):
            self.access.sync_write(addr, length, todo)
            back = self.access.group_read(list(todo), goal.addr, goal.size)
            todo = {i: d for i, d in todo.items() if _int(back[i]) != ticks[i]}
            if not todo:
                return
        names = ", ".join(self.access.label(i) for i in todo)
        raise BusError(f"{names}: the goal did not take after {self.access.retries + 1} writes")

    # ---- moves ---------------------------------------------------------------------------------

    def move(
        self, target_id: int, q: np.ndarray, duration: float, *, clamp: bool = False
    ) -> MoveAck:
        q_urad, duration_ms = move_request(self._config, target_id, q, duration)
        with self._lock, self._latching():
            busy = self._pending is not None and not self._poll_done()
            refused = gate_move(target_id, self._last_target, self._faults, busy)
            if refused is None and duration_ms > MAX_PROFILE_MS:
                reason = f"{duration_ms} ms is longer than a servo profile ({MAX_PROFILE_MS} ms)"
                return move_ack(
                    target_id, m.Result.BAD_REQUEST, m.Adjust.NONE, q_urad, duration_ms, reason
                )
            if refused is not None:
                return move_ack(target_id, refused, m.Adjust.NONE, q_urad, duration_ms)
            plan = plan_move(self._config, self._goal_urad, q_urad, duration_ms, clamp)
            if not plan.accepted or plan.duration_ms > MAX_PROFILE_MS:
                result = plan.result if not plan.accepted else m.Result.BAD_REQUEST
                why = plan.reason or f"stretched to {plan.duration_ms} ms, over {MAX_PROFILE_MS}"
                return move_ack(target_id, result, plan.adjust, plan.q_urad, plan.duration_ms, why)
            target = m.from_urad(plan.q_urad)
            ticks = self._to_ticks(target)
            before = self.access.counters.retries
            origin = self._ticks
            try:
                self._write_goals(ticks, plan.duration_ms, origin)
            except BridgeError:  # some servos may have taken it: none may run untracked
                self._hold_after_failure()
                raise
            self._ticks = ticks
            self._pending = _Move(
                target_id, ticks, origin, plan.q_urad, plan.duration_ms, time.monotonic()
            )
            self._goal_urad = plan.q_urad.astype(np.int64)
            self._last_target = target_id
            executed = np.array([j.angle(ticks[j.servo_id]) for j in self.joints])
            ack = move_ack(
                target_id, m.Result.OK, plan.adjust, m.to_urad(executed), plan.duration_ms
            )
            return MoveAck(**{**ack.__dict__, "retries": self.access.counters.retries - before})

    def _poll_done(self) -> bool:
        """One look at the servos' Moving registers; once none moves, a full read (goal,
        motion, position). A goal found not taken is sent again. True once the move has
        finished. (No status of an earlier request is ever taken for a read's: BusAccess.)"""
        p = self._pending
        assert p is not None
        elapsed = time.monotonic() - p.started
        if elapsed < p.duration_ms / 1e3:
            return False
        late = elapsed > p.duration_ms / 1e3 + SETTLE_S + DEADLINE_MARGIN_S
        moving = self.table["moving"]
        light = self.access.group_read(self.ids, moving.addr, 1)
        if any(d[0] for d in light.values()) and not late:
            return False
        goal, motion, pose, extra = self._full_read()
        lost = {i: t for i, t in p.ticks.items() if goal[i] != t}
        if lost:  # a write that a servo never took: send it again, wait again
            self._write_goals(lost, p.duration_ms, p.origin)
            p.started = time.monotonic()
            return False
        if any(motion.values()):
            if not late:
                return False
            result = m.DoneResult.TIMEOUT
        elif self.protocol == 2:
            if all(s & IN_POSITION for s in extra.values()):
                result = m.DoneResult.REACHED
            elif any(s & FOLLOWING_ERROR for s in extra.values()):
                result = m.DoneResult.TIMEOUT
            else:
                result = m.DoneResult.STALL
        else:  # gravity loads a real arm's servos at rest: load says "held" on a press only
            pressed = self._config.touching(m.from_urad(p.q_urad))
            loaded = max(v & 1023 for v in extra.values()) > STALL_LOAD * 1023
            far = any(abs(pose[i] - t) > HELD_TICKS for i, t in p.ticks.items())
            result = m.DoneResult.STALL if far or (pressed and loaded) else m.DoneResult.REACHED
        q = np.array([j.angle(pose[j.servo_id]) for j in self.joints])
        self._q, self._q_fresh = q, True
        self._finish(result, q)
        return True

    def _full_read(self) -> tuple[dict[int, int], ...]:
        """Goal, Moving, Present Position and (2.0) Moving Status or (1.0) Present Load of
        every servo, in one read per servo (one SYNC_READ on Protocol 2.0)."""
        names = ["goal_position", "moving", "present_position"]
        names += ["moving_status"] if self.protocol == 2 else ["present_load"]
        regs = self._read_registers(names)
        return tuple({i: regs[i][name] for i in regs} for name in names)

    def _finish(self, result: m.DoneResult, q: np.ndarray) -> None:
        p = self._pending
        assert p is not None
        self._pending = None
        if result != m.DoneResult.ABORTED:
            self._settled.append(max(0.0, time.monotonic() - p.started - p.duration_ms / 1e3))
        self._done_target, self._done_result = p.target_id, result
        q_wire = m.from_urad(m.to_urad(q))
        self._done[p.target_id] = MoveDone(p.target_id, result, q_wire, self._device_time())
        while len(self._done) > DONE_KEPT:
            self._done.popitem(last=False)
        # held short of a goal that lies in the board: that is the board holding it
        held = result in (m.DoneResult.STALL, m.DoneResult.TIMEOUT)
        self._sense_touch(q, held and self._config.touching(m.from_urad(p.q_urad)))

    def _sense_touch(self, q: np.ndarray, held: bool = False) -> None:
        """The model's touch rule on the measured pose (a servo bus senses no contact)."""
        touching = held or self._config.touching(q)
        if touching != self._touching:
            self._touching = touching
            kind = m.EventKind.TOUCH_DOWN if touching else m.EventKind.TOUCH_UP
            self._events.append(BridgeEvent(kind, self._device_time(), m.from_urad(m.to_urad(q))))

    def _device_time(self) -> float:
        return time.monotonic() - self._t0

    def wait_done(self, target_id: int, timeout: float | None = None) -> MoveDone:
        with self._lock:
            if target_id in self._done:  # finished already: no wait for a later move's end
                return self._done.pop(target_id)
            p = self._pending
            if p is None or p.target_id != target_id:
                raise MoveTimeout(f"target {target_id}: no such move is running or finished")
            # nothing to learn before the profile ends, and little before the arm has had
            # the settling time recent moves needed (the first look comes just before it)
            settle = 0.8 * min(self._settled, default=0.0)
            wait = p.started + p.duration_ms / 1e3 + settle - time.monotonic()
            poll = min(max(p.duration_ms / 20e3, POLL_S[0]), POLL_S[1])
            limit = p.duration_ms / 1e3 + SETTLE_S + 2 * DEADLINE_MARGIN_S
        deadline = time.monotonic() + (limit if timeout is None else timeout)
        if wait > 0:
            time.sleep(wait)
        while True:
            with self._lock, self._latching():
                done = self._done.get(target_id)
                if done is None and self._pending is not None and self._poll_done():
                    done = self._done.get(target_id)
                if done is not None:
                    return self._done.pop(target_id)
            if time.monotonic() > deadline:
                raise MoveTimeout(
                    f"target {target_id}: the servos did not stop within the deadline"
                )
            time.sleep(poll)

    # ---- the rest of the Bridge ------------------------------------------------------------------

    def status(self) -> BridgeStatus:
        with self._lock, self._latching():
            self._q_fresh = False
            if self._pending is not None:
                self._poll_done()
            q = self._q if self._q_fresh else self._pose()  # a full read has the pose
            if self._pending is None and self._done_result == m.DoneResult.REACHED:
                self._sense_touch(q)
            idle = m.State.HOLD if self._faults else m.State.IDLE
            state = m.State.MOVING if self._pending is not None else idle
            return BridgeStatus(
                state,
                m.Fault(self._faults),
                self._info.boot_id if self._info else 0,
                self._last_target,
                self._done_target,
                self._done_result,
                m.from_urad(m.to_urad(q)),
                self._device_time(),
                dict(self.access.counters.__dict__),
            )

    def measured_joints(self) -> np.ndarray:
        with self._lock, self._latching():
            return m.from_urad(m.to_urad(self._pose()))

    def events(self) -> list[BridgeEvent]:
        with self._lock:
            out, self._events = self._events, []
            return out

    def _abort(self, q: np.ndarray) -> None:
        self._goal_urad = m.to_urad(q).astype(np.int64)
        if self._pending is not None:
            self._finish(m.DoneResult.ABORTED, q)

    def stop(self) -> None:
        """Hold the present pose: every goal becomes where its joint is now."""
        with self._lock, self._latching():
            q = self._pose()
            if self._faults & int(m.Fault.ESTOP) == 0:
                self._hold_here(q)
            self._abort(q)

    def estop(self) -> None:
        """Torque off on the whole bus (broadcast), checked servo by servo."""
        with self._lock:
            addr = self._addr("torque_enable")
            for _ in range(self.access.retries + 1):
                self.access.broadcast_write(addr, b"\x00")
                if not any(self._read_each("torque_enable").values()):
                    break
            else:
                raise ServoFault("torque stayed on after every broadcast: use the power switch")
            self._faults |= int(m.Fault.ESTOP)
            self._abort(self._pose())
            self.log.append({"t": time.time(), "event": "estop"})

    def clear_estop(self) -> None:
        with self._lock:
            if self._faults & int(m.Fault.ESTOP):
                self._hold_present(self._pose())  # torque on moves nothing
                self._set_torque(True)
            self._faults &= ~int(m.Fault.ESTOP)

    def clear_fault(self) -> None:
        """Reboot servos that shut down (Protocol 2.0), then hold and enable torque again."""
        with self._lock:
            if self.protocol == 2:
                for j in self.joints:
                    try:
                        self._read_reg(j.servo_id, "hardware_error_status")
                    except ServoFault:
                        self.access.reboot(j.servo_id)
            self._hold_present(self._pose())
            self._set_torque(True)
            self._faults &= ~int(m.Fault.WATCHDOG | m.Fault.SERVO)
