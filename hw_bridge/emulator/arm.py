"""The arm behind every emulator front end, and behind SimBridge: position servos on a
control-tick clock.

`ServoArm` holds what all stand-ins share: one minimum-jerk profile per joint (a goal
written to one servo starts that servo's profile, a move starts all of them at once), the
setpoint of each control period sampled exactly as `Simulator.follow` samples it, and the
settle rule of the protocol (REACHED within 500 urad of the goal; STALL when the tip is held
by a contact and the joints are still for 20 ms; TIMEOUT 0.5 s after the profiles ended).
A settled arm is not stepped: servos holding a settled pose change nothing, so a device that
answers late or a host that waits longer never changes what the arm did.

Subclasses supply the physics: `minarm_mj.physics_arm.PhysicsArm` steps the simulator's
MuJoCo scene and senses touches by contact (what `minarm emulator` and SimBridge use);
`KinematicArm` here is the link tests' arm, whose joints follow their setpoints exactly or
with a first-order lag and whose tip touches by height, so that link tests do not depend on
the MJCF or on MuJoCo's speed.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from hw_bridge import messages as m
from hw_bridge.bridge import SETTLE_TOLERANCE_URAD, ArmConfig
from ik.trajectory import min_jerk

SETTLE_HOLD = 0.02  # s the stall condition must hold
SETTLE_TIMEOUT = 0.5  # s after the profiles end before a move gives up
STALL_SPEED = 0.01  # rad/s: a joint slower than this while the tip is held counts as stalled


@dataclass(frozen=True, eq=False)
class ArmEvent:
    """Something the arm did on one control tick: a touch change or the end of a motion."""

    kind: str  # "touch_down", "touch_up" or "done"
    time: float  # arm time, s since power-on
    q: np.ndarray  # measured joints then, rad
    result: m.DoneResult | None = None  # for "done"


class ServoArm(ABC):
    """The arm interface of every front end: per-joint minimum-jerk profiles and the settle
    rule here, the physics in a subclass (the abstract methods)."""

    def __init__(
        self,
        config: ArmConfig,
        control_period: float,
        *,
        settle_timeout: float = SETTLE_TIMEOUT,
        stall_speed: float = STALL_SPEED,
    ) -> None:
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError(f"control period must be positive, got {control_period}")
        self.config = config
        self.control_period = control_period
        self.stall_speed = stall_speed
        self._hold_ticks = max(1, math.ceil(SETTLE_HOLD / control_period - 1e-9))
        self._settle_ticks = math.ceil(settle_timeout / control_period - 1e-9)
        self.ticks = 0  # control periods stepped since power-on, all motions together
        n = config.n
        self._q0 = np.zeros(n)
        self._goal = np.zeros(n)
        self._ctrl = np.zeros(n)  # the setpoint each servo was last sent
        self._start = np.zeros(n, dtype=np.int64)  # tick at which each joint's profile began
        self._steps = np.zeros(n, dtype=np.int64)  # setpoints in each joint's profile
        self._length = np.ones(n)  # each joint's profile time span, s
        self._busy = False
        self._settled_for = 0
        self._still_for = 0
        self.outcome: m.DoneResult | None = m.DoneResult.REACHED
        self._touching = False
        self._clock = (time.monotonic(), 0.0)

    # ---- physics hooks --------------------------------------------------------------------

    @abstractmethod
    def _reset_physics(self) -> None:
        """The arm at its home pose, at rest (the servos' power-on)."""

    @abstractmethod
    def _drive(self, joints: np.ndarray, setpoint: np.ndarray) -> None:
        """Send `setpoint` to the servos of `joints` (a boolean mask)."""

    @abstractmethod
    def _advance(self) -> None:
        """One control period of physics."""

    @property
    @abstractmethod
    def q(self) -> np.ndarray:
        """Present joint angles, rad."""

    @abstractmethod
    def _speed(self) -> float:
        """Fastest joint, rad/s."""

    @abstractmethod
    def _contact(self) -> bool:
        """The tip touches something (the board's cells)."""

    @abstractmethod
    def place(self, q: np.ndarray) -> None:
        """Moved by hand with the torque off: the arm is at `q`, at rest, holding there."""

    @abstractmethod
    def effort(self) -> np.ndarray:
        """Each servo's effort as a signed fraction of its limit (a servo's Present Load)."""

    # ---- the state every front end reads ---------------------------------------------------

    @property
    def time(self) -> float:
        return self.ticks * self.control_period

    @property
    def busy(self) -> bool:
        return self._busy

    @property
    def goal(self) -> np.ndarray:
        """Each joint's latest goal (its present pose after power-on or a hold), rad."""
        return self._goal.copy()

    @property
    def touching(self) -> bool:
        return self._touching

    def measured(self) -> np.ndarray:
        """What the joint encoders read, rad."""
        return self.q

    def profiling(self) -> np.ndarray:
        """Per joint: its profile still runs (the next tick sends it a new setpoint)."""
        return self._busy & (self.ticks - self._start < self._steps)

    def in_position(self) -> np.ndarray:
        """Per joint: within the protocol's 500 urad of its goal."""
        error = np.abs(m.to_urad(self.q).astype(np.int64) - m.to_urad(self._goal))
        return error <= SETTLE_TOLERANCE_URAD

    def power_on(self) -> None:
        """The arm at its home pose, at rest, the servos holding it."""
        self._reset_physics()
        self.ticks = 0
        self._goal = self.q
        self._q0 = self._goal.copy()
        self._ctrl = self._goal.copy()
        self._steps[:] = 0
        self._busy = False
        self.outcome = m.DoneResult.REACHED
        self._touching = self._contact()
        self._clock = (time.monotonic(), 0.0)

    # ---- motion ----------------------------------------------------------------------------

    def command(
        self, q: np.ndarray, durations: np.ndarray, joints: np.ndarray | None = None
    ) -> None:
        """Start minimum-jerk profiles now, from each joint's current goal to `q` over
        `durations` seconds (joints outside the `joints` mask keep theirs)."""
        mask = np.ones(self.config.n, bool) if joints is None else np.asarray(joints, bool)
        q = np.asarray(q, dtype=float)
        length = np.broadcast_to(np.asarray(durations, dtype=float), q.shape)
        if np.any(length[mask] <= 0):
            raise ValueError("profile durations must be positive")
        # a profile interrupted by a new goal starts from where its setpoint is now
        running = mask & (self.ticks - self._start < self._steps)
        self._q0[mask] = np.where(running, self._ctrl, self._goal)[mask]
        self._goal[mask] = q[mask]
        self._length[mask] = length[mask]
        self._start[mask] = self.ticks
        self._steps[mask] = np.ceil(length[mask] / self.control_period - 1e-9).astype(np.int64)
        self._busy = True
        self.outcome = None
        self._settled_for = self._still_for = 0
        self._clock = (time.monotonic(), self.time)

    def hold(self, joints: np.ndarray | None = None) -> list[ArmEvent]:
        """Stop where the arm is (STOP, e-stop, torque off): a running motion ends ABORTED.
        With a `joints` mask only those stop (one servo's torque off); the rest go on."""
        if not self._busy:
            return []
        if joints is not None and not np.all(joints):
            mask = np.asarray(joints, bool)
            q = self.q
            self._goal[mask] = self._ctrl[mask] = q[mask]
            self._drive(mask, q)
            self._steps[mask] = 0
            return []
        self._goal = self.q
        self._ctrl = self._goal.copy()
        self._drive(np.ones(self.config.n, bool), self._goal)
        return [self._finish(m.DoneResult.ABORTED)]

    def step(self) -> list[ArmEvent]:
        """One control period: new setpoints, physics, touch sensing, the settle rule."""
        events: list[ArmEvent] = []
        if not self._busy:
            return events
        k = self.ticks - self._start + 1  # the setpoint at the end of this period
        live = k <= self._steps
        if live.any():
            t = np.minimum(k * self.control_period, self._length)
            s = min_jerk(t / self._length)
            setpoint = self._q0 + (self._goal - self._q0) * s
            self._ctrl[live] = setpoint[live]
            self._drive(live, setpoint)
        self._advance()
        self.ticks += 1
        touching = self._contact()
        if touching != self._touching:
            self._touching = touching
            kind = "touch_down" if touching else "touch_up"
            events.append(ArmEvent(kind, self.time, self.measured()))
        if np.any(self.ticks - self._start < self._steps):
            return events
        self._settled_for += 1
        slow = touching and self._speed() < self.stall_speed
        self._still_for = self._still_for + 1 if slow else 0
        if self.in_position().all():
            events.append(self._finish(m.DoneResult.REACHED))
        elif self._still_for >= self._hold_ticks:
            events.append(self._finish(m.DoneResult.STALL))
        elif self._settled_for >= self._settle_ticks:
            events.append(self._finish(m.DoneResult.TIMEOUT))
        return events

    def _finish(self, result: m.DoneResult) -> ArmEvent:
        self._busy = False
        self.outcome = result
        self._steps[:] = 0
        return ArmEvent("done", self.time, self.measured(), result)

    def catch_up(self, now: float) -> list[ArmEvent]:
        """Step until arm time reaches the wall clock `now` (while a motion runs)."""
        wall0, arm0 = self._clock
        until = arm0 + (now - wall0)
        half = self.control_period / 2
        events: list[ArmEvent] = []
        while self._busy and self.time + half <= until:
            events += self.step()
        if not self._busy:
            self._clock = (now, self.time)
        return events

    def finish_now(self) -> list[ArmEvent]:
        """Step until the motion has settled, without waiting for the clock."""
        events: list[ArmEvent] = []
        while self._busy:
            events += self.step()
        self._clock = (time.monotonic(), self.time)
        return events

    def pause(self, seconds: float) -> None:
        """The controller stood still for `seconds` (a hung device): no ticks were missed."""
        wall0, arm0 = self._clock
        self._clock = (wall0 + seconds, arm0)

    def next_tick_at(self) -> float | None:
        """Wall time of the next control tick while busy (None when settled)."""
        if not self._busy:
            return None
        wall0, arm0 = self._clock
        return wall0 + (self.time + self.control_period - arm0)


class KinematicArm(ServoArm):
    """Joints that follow their setpoints exactly, or with a first-order lag; encoders with
    optional Gaussian noise; the tip touches when `config.fk` puts it on the board."""

    def __init__(
        self,
        config: ArmConfig,
        *,
        control_period: float = 0.002,
        lag_s: float = 0.0,
        noise_urad: float = 0.0,
        seed: int = 0,
        settle_timeout: float = SETTLE_TIMEOUT,
    ) -> None:
        self.lag_s = lag_s
        self.noise_urad = noise_urad
        self._noise = np.random.default_rng(seed)
        self._q = np.asarray(config.home, dtype=float).copy()
        self._setpoint = self._q.copy()
        self._velocity = np.zeros(config.n)
        super().__init__(config, control_period, settle_timeout=settle_timeout)
        self.power_on()

    def _reset_physics(self) -> None:
        self._q = np.asarray(self.config.home, dtype=float).copy()
        self._setpoint = self._q.copy()
        self._velocity[:] = 0.0

    def _drive(self, joints: np.ndarray, setpoint: np.ndarray) -> None:
        self._setpoint[joints] = setpoint[joints]

    def _advance(self) -> None:
        before = self._q.copy()
        if self.lag_s > 0:
            gain = 1.0 - math.exp(-self.control_period / self.lag_s)
            self._q = self._q + gain * (self._setpoint - self._q)
        else:
            self._q = self._setpoint.copy()
        self._velocity = (self._q - before) / self.control_period

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    def _speed(self) -> float:
        return float(np.abs(self._velocity).max(initial=0.0))

    def _contact(self) -> bool:
        return self.config.touching(self._q)

    def place(self, q: np.ndarray) -> None:
        self._q = np.asarray(q, dtype=float).copy()
        self._setpoint = self._q.copy()
        self._goal = self._q.copy()
        self._ctrl = self._goal.copy()
        self._touching = self._contact()

    def effort(self) -> np.ndarray:
        return np.clip((self._setpoint - self._q) * 10.0, -1.0, 1.0)

    def measured(self) -> np.ndarray:
        if not self.noise_urad:
            return self.q
        noise = np.round(self._noise.normal(0.0, self.noise_urad, self.config.n))
        return m.from_urad(m.to_urad(self._q) + noise.astype(np.int64))
