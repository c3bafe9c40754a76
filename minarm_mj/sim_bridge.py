"""`SimBridge`: the `hw_bridge.bridge.Bridge` over the MuJoCo simulator, so that a replay (or
anything else written against a Bridge) runs unchanged on the simulated arm and the board.

It is the board's firmware with MuJoCo in place of the servos: the same checks and limit and
velocity rules (`gate_move`, `plan_move`, `move_ack`: one copy for every implementation), the
same minimum-jerk setpoints by control period, MOVE_DONE when the joints settle within the
protocol's 500 urad (or STALL when the tip is held by a contact, TIMEOUT after 0.5 s), and
touch events from the cells' contact sensors. Measured joints are reported in wire units.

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

import mujoco
import numpy as np

from hw_bridge import messages as m
from hw_bridge.bridge import (
    SETTLE_TOLERANCE_URAD,
    ArmConfig,
    BridgeEvent,
    BridgeStatus,
    DeviceInfo,
    MoveAck,
    MoveDone,
    arm_config_from_kinematics,
    gate_move,
    move_ack,
    move_request,
    plan_move,
)
from hw_bridge.errors import MoveTimeout
from hw_bridge.framing import PROTOCOL_VERSION
from ik.trajectory import Trajectory
from minarm_mj.scene import CELL_THICKNESS, Scene
from minarm_mj.simulator import DEFAULT_CONTROL_HZ, SETTLE_HOLD, SETTLE_TIMEOUT, Simulator

STALL_SPEED = 0.01  # rad/s: a joint slower than this while the tip is held counts as stalled
SIM_FIRMWARE = (0, 0, 0)  # no firmware: DeviceInfo says so


def scene_arm_config(scene: Scene) -> ArmConfig:
    """The arm as the model states it, touch at the cells' top surface (as the emulator)."""
    return arm_config_from_kinematics(
        scene.kin, board_z=CELL_THICKNESS, touch_tolerance=scene.tip_radius
    )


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
        self._sim = Simulator(scene, control_hz=control_hz, settle_timeout=settle_timeout)
        self._config = scene_arm_config(scene)
        self.realtime = realtime
        self.port = "sim"
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._act = scene.actuator_ids
        self._dof = scene.kin.dof_adr
        self._hold_ticks = max(1, math.ceil(SETTLE_HOLD / self._sim.control_period - 1e-9))
        self._settle_ticks = math.ceil(settle_timeout / self._sim.control_period - 1e-9)
        self._info: DeviceInfo | None = None
        self.log: list[dict[str, Any]] = []  # the replay log's link events (none here)
        self._power_on()

    def _power_on(self) -> None:
        self._sim.reset()
        self._boot_id = self._rng.getrandbits(32) | 1
        self._setpoint = self._sim.q
        self._last_target = self._done_target = 0
        self._done_result = m.DoneResult.REACHED
        self._faults = 0
        self._setpoints: np.ndarray | None = None  # the running move's remaining setpoints
        self._next = 0
        self._moving_tid = 0
        self._target_urad = np.zeros(0, dtype=np.int64)
        self._settled_for = 0  # ticks since the trajectory ended
        self._still_for = 0
        self._done: dict[int, MoveDone] = {}
        self._events: list[BridgeEvent] = []
        self._touching = self._contact()
        self._ticks = 0
        self._clock = (time.monotonic(), self._sim.data.time)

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
            refused = gate_move(target_id, self._last_target, self._faults, self._busy)
            if refused is not None:
                return move_ack(target_id, refused, m.Adjust.NONE, q_urad, duration_ms)
            plan = plan_move(self._config, m.to_urad(self._setpoint), q_urad, duration_ms, clamp)
            if plan.accepted:
                self._start(target_id, plan.q_urad, plan.duration_ms)
            return move_ack(
                target_id, plan.result, plan.adjust, plan.q_urad, plan.duration_ms, plan.reason
            )

    def wait_done(self, target_id: int, timeout: float | None = None) -> MoveDone:
        with self._lock:
            if target_id not in self._done and not (self._busy and target_id == self._moving_tid):
                raise MoveTimeout(f"target {target_id}: no such move is running or finished")
            if not self.realtime:
                while self._busy:
                    self._tick()
                self._clock = (time.monotonic(), self._sim.data.time)
        deadline = time.monotonic() + (math.inf if timeout is None else timeout)
        while True:
            with self._lock:
                self._catch_up()
                done = self._done.pop(target_id, None)
            if done is not None:
                return done
            if time.monotonic() > deadline:
                raise MoveTimeout(f"target {target_id}: no MOVE_DONE within {timeout:.1f} s")
            time.sleep(self._sim.control_period)

    def status(self) -> BridgeStatus:
        with self._lock:
            self._catch_up()
            idle = m.State.HOLD if self._faults else m.State.IDLE
            state = m.State.MOVING if self._busy else idle
            return BridgeStatus(
                state,
                m.Fault(self._faults),
                self._boot_id,
                self._last_target,
                self._done_target,
                self._done_result,
                self._measured(),
                self._sim.data.time,
                {"control_ticks": self._ticks},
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
            self._abort()

    def estop(self) -> None:
        with self._lock:
            self._catch_up()
            self._faults |= int(m.Fault.ESTOP)
            self._abort()

    def clear_estop(self) -> None:
        with self._lock:
            self._faults &= ~int(m.Fault.ESTOP)

    def clear_fault(self) -> None:
        with self._lock:
            self._faults &= ~int(m.Fault.WATCHDOG | m.Fault.SERVO)

    # ---- the simulated device -----------------------------------------------------------------

    @property
    def _busy(self) -> bool:
        return self._setpoints is not None

    def _measured(self) -> np.ndarray:
        return m.from_urad(m.to_urad(self._sim.q))

    def _contact(self) -> bool:
        return bool(self._sim.contacts()[0].any())

    def _start(self, target_id: int, q_urad: np.ndarray, duration_ms: int) -> None:
        """Sample the whole setpoint stream now; each setpoint is where the arm should be at
        the end of its control period (as Simulator.follow does)."""
        period = self._sim.control_period
        target = m.from_urad(q_urad)
        segment = Trajectory(np.stack([self._setpoint, target]), np.array([duration_ms / 1e3]))
        n = math.ceil(segment.duration / period - 1e-9)
        self._setpoints = segment.sample(np.arange(1, n + 1) * period)
        self._next = 0
        self._settled_for = self._still_for = 0
        self._moving_tid = self._last_target = target_id
        self._target_urad = np.asarray(q_urad, dtype=np.int64)
        self._setpoint = target
        self._clock = (time.monotonic(), self._sim.data.time)

    def _catch_up(self) -> None:
        """Step until simulated time reaches the wall clock (while a move runs)."""
        wall0, sim0 = self._clock
        until = sim0 + (time.monotonic() - wall0)
        half = self._sim.control_period / 2
        while self._busy and self._sim.data.time + half <= until:
            self._tick()
        if not self._busy:
            self._clock = (time.monotonic(), self._sim.data.time)

    def _tick(self) -> None:
        assert self._setpoints is not None
        data = self._sim.data
        if self._next < len(self._setpoints):
            data.ctrl[self._act] = self._setpoints[self._next]
            self._next += 1
        mujoco.mj_step(self._sim.model, data, nstep=self._sim.substeps)
        self._ticks += 1
        touching = self._contact()
        if touching != self._touching:
            self._touching = touching
            kind = m.EventKind.TOUCH_DOWN if touching else m.EventKind.TOUCH_UP
            self._events.append(BridgeEvent(kind, data.time, self._measured()))
        if self._next < len(self._setpoints):
            return
        self._settled_for += 1
        error = np.abs(m.to_urad(self._sim.q).astype(np.int64) - self._target_urad).max()
        speed = float(np.abs(data.qvel[self._dof]).max())
        self._still_for = self._still_for + 1 if touching and speed < STALL_SPEED else 0
        if error <= SETTLE_TOLERANCE_URAD:
            self._finish(m.DoneResult.REACHED)
        elif self._still_for >= self._hold_ticks:
            self._finish(m.DoneResult.STALL)
        elif self._settled_for >= self._settle_ticks:
            self._finish(m.DoneResult.TIMEOUT)

    def _finish(self, result: m.DoneResult) -> None:
        tid = self._moving_tid
        self._setpoints = None
        self._done_target, self._done_result = tid, result
        self._done[tid] = MoveDone(tid, result, self._measured(), self._sim.data.time)

    def _abort(self) -> None:
        if not self._busy:
            return
        self._setpoint = self._sim.q
        self._sim.data.ctrl[self._act] = self._setpoint
        self._finish(m.DoneResult.ABORTED)
