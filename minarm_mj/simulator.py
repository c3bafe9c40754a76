"""Drive the simulated arm's position servos along joint-space trajectories.

Setpoints change at the control rate (default 100 Hz) and physics runs in between with
`mujoco.mj_step(..., nstep=k)`: the servos see what a real controller would send, and the
inner loop stays in C (dm_control's Physics.step adds several us per call). The whole
setpoint stream of a move is sampled in one vectorised call before the loop.

A cell move is lift (hover above where the tip last pressed) -> transfer (hover above the
target) -> press (touch angles, ~1 mm into the cell), minimum-jerk in joint space through
the scene's cached IK waypoints. It then waits until the tip has settled: within 1 mm of the
target in xy, slower than 5 mm/s and in contact with the target cell, held for 20 ms (or
gives up after `settle_timeout`). What was touched is read from the per-cell contact
sensors, never assumed: a miss and a wrong cell come back as such.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from ik.cell_table import CellTable
from ik.trajectory import Trajectory, cell_move_legs, stretched_duration
from minarm_mj.scene import Scene

DEFAULT_CONTROL_HZ = 100.0
DEFAULT_MOVE_TIME = 1.0  # s, nominal lift + transfer + press (the paper's ~1 s per move)
SETTLE_XY = 1e-3  # m, tip to target in the table plane
SETTLE_SPEED = 5e-3  # m/s, tip speed
SETTLE_HOLD = 0.02  # s the settled condition must hold
SETTLE_TIMEOUT = 0.5  # s after the trajectory ends before the move gives up

Tick = Callable[[], None]


@dataclass(frozen=True, eq=False)
class MoveResult:
    q: np.ndarray  # final joint angles, model joint order
    tip: np.ndarray  # final tip site position, world metres
    sim_time: float  # simulated seconds this move took
    steps: int  # physics steps taken


@dataclass(frozen=True, eq=False)
class CellMove:
    """What one press did: the cell asked for and the cell the contact sensors saw."""

    commanded: int | None  # cell sent to (None for a free target point)
    touched: int | None  # cell in contact with the tip at the end; None = a miss
    q: np.ndarray  # joint angles at touch (end of the move)
    tip: np.ndarray  # tip site position at touch, world metres
    move_time: float  # simulated seconds from the start of the move to settled / given up
    wall_time: float  # seconds of wall time the move took
    settled: bool  # False when it gave up after the settle timeout
    force: float  # normal force on the touched cell, N (0 on a miss)

    @property
    def hit(self) -> bool:
        return self.touched is not None and self.touched == self.commanded


class Simulator:
    """One scene, stepped by position setpoints; time only moves forward."""

    def __init__(
        self,
        scene: Scene,
        control_hz: float = DEFAULT_CONTROL_HZ,
        move_time: float = DEFAULT_MOVE_TIME,
        settle_timeout: float = SETTLE_TIMEOUT,
    ) -> None:
        if not (math.isfinite(control_hz) and control_hz > 0):
            raise ValueError(f"control rate must be positive, got {control_hz}")
        if not (math.isfinite(move_time) and move_time > 0):
            raise ValueError(f"move time must be positive, got {move_time}")
        if not settle_timeout >= 0:
            raise ValueError(f"settle timeout must be >= 0, got {settle_timeout}")
        self.scene = scene
        self.model, self.data = scene.model, scene.data
        self.control_hz = float(control_hz)
        self.move_time = float(move_time)
        self.settle_timeout = float(settle_timeout)
        self.substeps = max(1, round(1.0 / (control_hz * self.model.opt.timestep)))
        self._qadr = scene.kin.qpos_adr
        self._act = scene.actuator_ids
        # Contact sensors hold (found, normal force, 2 tangential) each.
        adr = self.model.sensor_adr[scene.cell_sensor_ids]
        self._found_adr, self._force_adr = adr, adr + 1
        self._cell_xy = scene.cell_centres[:, :2].copy()
        self._cell_half = self.model.geom_size[scene.cell_geom_ids, :2].copy()
        self._lift: np.ndarray | None = None  # hover angles above where the tip last pressed
        self.reset()

    # --- state ----------------------------------------------------------------------------

    def reset(self, q: np.ndarray | None = None) -> None:
        """Home keyframe (or `q`), at rest, with the servos holding that pose.

        A full reset (time, velocities and solver warm start too), so whatever follows is
        bitwise reproducible from here.
        """
        self.scene.reset()
        if q is not None:
            self.data.qpos[self._qadr] = q
        self.data.ctrl[self._act] = self.q
        mujoco.mj_forward(self.model, self.data)
        self._lift = None

    def rest_above(self, cell: int) -> None:
        """Reset to rest at the hover pose of `cell` (where every move from it starts)."""
        table = self._table()
        self.reset(table.hover[cell])
        self._lift = table.hover[cell]

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def tip(self) -> np.ndarray:
        return self.data.site_xpos[self.scene.tip_site_id].copy()

    @property
    def control_period(self) -> float:
        return self.substeps * self.model.opt.timestep

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Per cell: whether it touches the tip, and the normal force, from sensordata."""
        sd = self.data.sensordata
        return sd[self._found_adr] > 0, sd[self._force_adr].copy()

    def touched_cell(self) -> tuple[int | None, float]:
        """The cell in contact with the tip with the largest normal force among those whose
        footprint holds the tip; (None, 0.0) if there is none."""
        found, force = self.contacts()
        if not found.any():
            return None, 0.0
        inside = np.all(np.abs(self.tip[:2] - self._cell_xy) <= self._cell_half, axis=1)
        candidates = np.flatnonzero(found & inside)
        if not len(candidates):
            return None, 0.0
        best = int(candidates[np.argmax(force[candidates])])
        return best, float(force[best])

    # --- moves ----------------------------------------------------------------------------

    def follow(
        self, trajectory: Trajectory, settle: float = 0.0, on_tick: Tick | None = None
    ) -> MoveResult:
        """Track `trajectory` from now, then hold its end point for `settle` seconds.

        `on_tick` runs after every control period (a video recorder grabs frames there).
        """
        if settle < 0:
            raise ValueError("settle time must be >= 0")
        period = self.control_period
        n_controls = math.ceil((trajectory.duration + settle) / period - 1e-9)
        # each setpoint is where the arm should be at the end of its control period
        setpoints = trajectory.sample(np.arange(1, n_controls + 1) * period)
        t0 = self.data.time
        self._run(setpoints, on_tick)
        return MoveResult(self.q, self.tip, self.data.time - t0, n_controls * self.substeps)

    def _run(self, setpoints: np.ndarray, on_tick: Tick | None) -> None:
        model, data, nstep = self.model, self.data, self.substeps
        ctrl = data.ctrl
        act = None if np.array_equal(self._act, np.arange(len(self._act))) else self._act
        for row in setpoints:
            if act is None:
                ctrl[: len(row)] = row
            else:
                ctrl[act] = row
            mujoco.mj_step(model, data, nstep=nstep)
            if on_tick is not None:
                on_tick()

    def move_to(
        self,
        q_target: np.ndarray,
        duration: float = 1.0,
        settle: float = 0.1,
        on_tick: Tick | None = None,
    ) -> MoveResult:
        """One minimum-jerk segment from the current setpoint to absolute joint angles,
        slowed to the servo speeds, then held for `settle` seconds."""
        start = self.data.ctrl[self._act].copy()
        q_target = np.asarray(q_target, dtype=float)
        if q_target.shape != start.shape or not np.all(np.isfinite(q_target)):
            raise ValueError(f"joint target must be {start.shape[0]} finite angles")
        length = stretched_duration(start, q_target, duration, self.scene.kin.velocity_limit)
        self._lift = None
        return self.follow(
            Trajectory(np.stack([start, q_target]), np.array([length])), settle, on_tick
        )

    def press_trajectory(
        self, hover: np.ndarray, touch: np.ndarray, move_time: float | None = None
    ) -> Trajectory:
        """Lift -> transfer -> press from the current setpoint, each phase min-jerk and
        stretched to the servo speeds; phases that would not move are left out and their
        share of the move time goes to the others."""
        move_time = self.move_time if move_time is None else float(move_time)
        start = self.data.ctrl[self._act].copy()
        lift = self._lift if self._lift is not None else start
        points = [start, lift, np.asarray(hover, float), np.asarray(touch, float)]
        legs = cell_move_legs(points, move_time)
        limit = self.scene.kin.velocity_limit
        ends = [start, *(q for _, q, _ in legs)]
        durations = [
            stretched_duration(a, b, d, limit)
            for a, b, (_, _, d) in zip(ends[:-1], ends[1:], legs, strict=True)
        ]
        return Trajectory(np.stack(ends), np.array(durations))

    def press(
        self,
        hover: np.ndarray,
        touch: np.ndarray,
        target_xy: np.ndarray,
        commanded: int | None = None,
        move_time: float | None = None,
        on_tick: Tick | None = None,
    ) -> CellMove:
        """Press at any point given its hover and touch angles; report what was touched."""
        wall0 = time.perf_counter()
        t0 = self.data.time
        trajectory = self.press_trajectory(hover, touch, move_time)
        self.follow(trajectory, 0.0, on_tick)
        settled = self._settle(np.asarray(target_xy, float)[:2], commanded, on_tick)
        self._lift = np.asarray(hover, float)
        touched, force = self.touched_cell()
        return CellMove(
            commanded=commanded,
            touched=touched,
            q=self.q,
            tip=self.tip,
            move_time=self.data.time - t0,
            wall_time=time.perf_counter() - wall0,
            settled=settled,
            force=force,
        )

    def execute_cell(
        self, cell: int, move_time: float | None = None, on_tick: Tick | None = None
    ) -> CellMove:
        """Move the pointer to board cell `cell` through its cached IK waypoints."""
        table = self._table()
        if not 0 <= cell < table.n_cells:
            raise ValueError(f"cell {cell} is not on the {table.n_cells}-cell board")
        return self.press(
            table.hover[cell], table.touch[cell], self._cell_xy[cell], cell, move_time, on_tick
        )

    def _settle(self, target_xy: np.ndarray, cell: int | None, on_tick: Tick | None) -> bool:
        """Hold the last setpoint until the settled condition has held SETTLE_HOLD seconds."""
        model, data, nstep = self.model, self.data, self.substeps
        period = self.control_period
        need = max(1, math.ceil(SETTLE_HOLD / period - 1e-9))
        site = data.site_xpos[self.scene.tip_site_id]
        found_adr = int(self._found_adr[cell]) if cell is not None else -1
        sd = data.sensordata
        held = 0
        last = site.copy()
        for _ in range(math.ceil(self.settle_timeout / period - 1e-9)):
            mujoco.mj_step(model, data, nstep=nstep)
            if on_tick is not None:
                on_tick()
            speed = math.dist(site, last) / period
            last[:] = site
            ok = (
                math.dist(site[:2], target_xy) <= SETTLE_XY
                and speed <= SETTLE_SPEED
                and (found_adr < 0 or sd[found_adr] > 0)
            )
            held = held + 1 if ok else 0
            if held >= need:
                return True
        return False

    def _table(self) -> CellTable:
        table = self.scene.cell_table
        if table is None:
            raise ValueError("the scene was built without a cell table (check_reach=False)")
        return table
