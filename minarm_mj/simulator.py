"""Drive the simulated arm's position servos along joint-space trajectories.

Setpoints change at the control rate (default 100 Hz) and physics runs in between with
`mujoco.mj_step(..., nstep=k)`: the servos see what a real controller would send, and the
inner loop stays in C (dm_control's Physics.step adds several us per call).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from ik.trajectory import Trajectory, stretched_duration
from minarm_mj.scene import Scene

DEFAULT_CONTROL_HZ = 100.0


@dataclass(frozen=True, eq=False)
class MoveResult:
    q: np.ndarray  # final joint angles, model joint order
    tip: np.ndarray  # final tip site position, world metres
    sim_time: float  # simulated seconds this move took
    steps: int  # physics steps taken


class Simulator:
    """One scene, stepped by position setpoints; time only moves forward."""

    def __init__(self, scene: Scene, control_hz: float = DEFAULT_CONTROL_HZ) -> None:
        if not control_hz > 0:
            raise ValueError(f"control rate must be positive, got {control_hz}")
        self.scene = scene
        self.model, self.data = scene.model, scene.data
        self.control_hz = float(control_hz)
        self.substeps = max(1, round(1.0 / (control_hz * self.model.opt.timestep)))
        self._qadr = scene.kin.qpos_adr
        self._act = scene.actuator_ids
        self.reset()

    def reset(self, q: np.ndarray | None = None) -> None:
        """Home keyframe (or `q`), at rest, with the servos holding that pose."""
        self.scene.reset()
        if q is not None:
            self.data.qpos[self._qadr] = q
        self.data.ctrl[self._act] = self.q
        mujoco.mj_forward(self.model, self.data)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def tip(self) -> np.ndarray:
        return self.data.site_xpos[self.scene.tip_site_id].copy()

    @property
    def control_period(self) -> float:
        return self.substeps * self.model.opt.timestep

    def follow(self, trajectory: Trajectory, settle: float = 0.0) -> MoveResult:
        """Track `trajectory` from now, then hold its end point for `settle` seconds."""
        if settle < 0:
            raise ValueError("settle time must be >= 0")
        period = self.control_period
        n_controls = math.ceil((trajectory.duration + settle) / period - 1e-9)
        t0 = self.data.time
        for i in range(n_controls):
            # each setpoint is where the arm should be at the end of its control period
            t_next = min((i + 1) * period, trajectory.duration)
            self.data.ctrl[self._act] = trajectory.position(t_next)
            mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        return MoveResult(self.q, self.tip, self.data.time - t0, n_controls * self.substeps)

    def move_to(
        self, q_target: np.ndarray, duration: float = 1.0, settle: float = 0.1
    ) -> MoveResult:
        """One minimum-jerk segment from the current setpoint, slowed to the servo speeds."""
        start = self.data.ctrl[self._act].copy()
        q_target = np.asarray(q_target, dtype=float)
        length = stretched_duration(start, q_target, duration, self.scene.kin.velocity_limit)
        return self.follow(Trajectory(np.stack([start, q_target]), np.array([length])), settle)
