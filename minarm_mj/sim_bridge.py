"""`SimBridge`: the `hw_bridge.bridge.Bridge` over the MuJoCo simulator, so that a replay (or
anything else written against a Bridge) runs unchanged on the simulated arm and the board.

It is the board's firmware with MuJoCo in place of the servos: the same checks and limit and
velocity rules (`gate_move`, `plan_move`, `move_ack`: one copy for every implementation) and
the same arm as every emulator (`minarm_mj.physics_arm.PhysicsArm`: minimum-jerk setpoints by
control period, MOVE_DONE by the protocol's settle rule, touch events from the cells' contact
sensors). Measured joints are reported in wire units.

Time: the simulation catches up with the wall clock whenever it is looked at (so a STOP or
an e-stop 0.1 s into a move lands 0.1 s into it), and `wait_done` fast-forwards to the end
of the move instead of sleeping, unless `realtime` is set. An idle arm is not stepped: the
servos hold a settled pose, so nothing would change.
"""

from __future__ import annotations

import math
import random
import threading
import time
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
from hw_bridge.emulator.arm import SETTLE_TIMEOUT, ArmEvent
from hw_bridge.errors import MoveTimeout
from hw_bridge.framing import PROTOCOL_VERSION
from minarm_mj.physics_arm import PhysicsArm
from minarm_mj.scene import Scene
from minarm_mj.simulator import DEFAULT_CONTROL_HZ

SIM_FIRMWARE = (0, 0, 0)  # no firmware: DeviceInfo says so


class SimBridge:
    """The simulated MiniARM behind the Bridge interface. Thread-safe."""

    def __init__(
        self,
        scene: Scene,
        *,
        control_hz: float = DEFAULT_CONTROL_HZ,
        settle_timeout: float = SETTLE_TIMEOUT,
        realtime: bool = False,
        seed: int | None = None,
    ) -> None:
        self.scene = scene
        self.arm = PhysicsArm(scene, control_hz=control_hz, settle_timeout=settle_timeout)
        self._config = self.arm.config
        self.realtime = realtime
        self.port = "sim"
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._info: DeviceInfo | None = None
        self.log: list[dict[str, Any]] = []  # the replay log's link events (none here)
        self._power_on()

    def _power_on(self) -> None:
        self.arm.power_on()
        self._boot_id = self._rng.getrandbits(32) | 1
        self._last_target = self._done_target = 0
        self._done_result = m.DoneResult.REACHED
        self._faults = 0
        self._moving_tid = 0
        self._done: dict[int, MoveDone] = {}
        self._events: list[BridgeEvent] = []

    # ---- the Bridge -------------------------------------------------------------------------

    def __enter__(self) -> SimBridge:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def connect(self) -> DeviceInfo:
        """A fresh power-on: the arm at its home pose, no target executed yet."""
        with self._lock:
            self._power_on()
            self._info = DeviceInfo(
                "sim",
                self.port,
                0,
                PROTOCOL_VERSION,
                SIM_FIRMWARE,
                m.SCHEMA_HASH,
                self._boot_id,
                self._config.limits_hash,
                m.ResetCause.POWER_ON,
            )
            return self._info

    def close(self) -> None:
        with self._lock:
            self._info = None

    @property
    def info(self) -> DeviceInfo | None:
        return self._info

    @property
    def config(self) -> ArmConfig:
        return self._config

    def move(
        self, target_id: int, q: np.ndarray, duration: float, *, clamp: bool = False
    ) -> MoveAck:
        q_urad, duration_ms = move_request(self._config, target_id, q, duration)
        with self._lock:
            self._catch_up()
            refused = gate_move(target_id, self._last_target, self._faults, self.arm.busy)
            if refused is not None:
                return move_ack(target_id, refused, m.Adjust.NONE, q_urad, duration_ms)
            goal = m.to_urad(self.arm.goal)
            plan = plan_move(self._config, goal, q_urad, duration_ms, clamp)
            if plan.accepted:
                self._moving_tid = self._last_target = target_id
                self.arm.command(
                    m.from_urad(plan.q_urad), np.full(self._config.n, plan.duration_ms / 1e3)
                )
            return move_ack(
                target_id, plan.result, plan.adjust, plan.q_urad, plan.duration_ms, plan.reason
            )

    def wait_done(self, target_id: int, timeout: float | None = None) -> MoveDone:
        with self._lock:
            running = self.arm.busy and target_id == self._moving_tid
            if target_id not in self._done and not running:
                raise MoveTimeout(f"target {target_id}: no such move is running or finished")
            if not self.realtime:
                self._take(self.arm.finish_now())
        deadline = time.monotonic() + (math.inf if timeout is None else timeout)
        while True:
            with self._lock:
                self._catch_up()
                done = self._done.pop(target_id, None)
            if done is not None:
                return done
            if time.monotonic() > deadline:
                raise MoveTimeout(f"target {target_id}: no MOVE_DONE within {timeout:.1f} s")
            time.sleep(self.arm.control_period)

    def status(self) -> BridgeStatus:
        with self._lock:
            self._catch_up()
            idle = m.State.HOLD if self._faults else m.State.IDLE
            state = m.State.MOVING if self.arm.busy else idle
            return BridgeStatus(
                state,
                m.Fault(self._faults),
                self._boot_id,
                self._last_target,
                self._done_target,
                self._done_result,
                self._measured(),
                self.arm.time,
                {"control_ticks": self.arm.ticks},
            )

    def measured_joints(self) -> np.ndarray:
        with self._lock:
            self._catch_up()
            return self._measured()

    def events(self) -> list[BridgeEvent]:
        with self._lock:
            self._catch_up()
            out, self._events = self._events, []
            return out

    def stop(self) -> None:
        with self._lock:
            self._catch_up()
            self._take(self.arm.hold())

    def estop(self) -> None:
        with self._lock:
            self._catch_up()
            self._faults |= int(m.Fault.ESTOP)
            self._take(self.arm.hold())

    def clear_estop(self) -> None:
        with self._lock:
            self._faults &= ~int(m.Fault.ESTOP)

    def clear_fault(self) -> None:
        with self._lock:
            self._faults &= ~int(m.Fault.WATCHDOG | m.Fault.SERVO)

    # ---- the simulated device -----------------------------------------------------------------

    def _measured(self) -> np.ndarray:
        return m.from_urad(m.to_urad(self.arm.q))

    def _catch_up(self) -> None:
        self._take(self.arm.catch_up(time.monotonic()))

    def _take(self, events: list[ArmEvent]) -> None:
        """The arm's touch changes become events, its settling the running move's MOVE_DONE."""
        for ev in events:
            q = m.from_urad(m.to_urad(ev.q))
            if ev.kind == "done":
                assert ev.result is not None
                tid = self._moving_tid
                self._done_target, self._done_result = tid, ev.result
                self._done[tid] = MoveDone(tid, ev.result, q, ev.time)
            else:
                kind = m.EventKind.TOUCH_DOWN if ev.kind == "touch_down" else m.EventKind.TOUCH_UP
                self._events.append(BridgeEvent(kind, ev.time, q))
