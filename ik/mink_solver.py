"""Differential IK with mink: the independent check on the MMC solver.

A position-only frame task on the tip site, an axis-align task that holds the pointer
straight down with its roll free, a low-cost posture task (cost <= 1e-3, or it biases the
tip by millimetres) and the configuration limits, solved as a QP by daqp. Plain mink gets
stuck at joint limits from bad seeds, so a failed attempt restarts once from home.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from ik.kinematics import Kinematics
from ik.result import DEFAULT_MAX_TILT_DEG, DEFAULT_TOL_M, IKResult, score


@dataclass(frozen=True)
class MinkConfig:
    pointer_down: bool = True
    posture_cost: float = 1e-3
    tol_m: float = DEFAULT_TOL_M
    tilt_tol_deg: float = 0.5  # the axis task is met once the pointer is this close
    max_iterations: int = 100  # per attempt
    dt: float = 1.0  # full Newton-like steps; ConfigurationLimit keeps them inside limits
    damping: float = 1e-4
    max_tilt_deg: float = DEFAULT_MAX_TILT_DEG


class MinkSolver:
    """mink IK on the model the `Kinematics` came from; `solve` returns an `IKResult`."""

    def __init__(
        self, model: mujoco.MjModel, kin: Kinematics, config: MinkConfig | None = None
    ) -> None:
        self.config = cfg = config or MinkConfig()
        if not 0.0 <= cfg.posture_cost <= 1e-3:
            raise ValueError(f"posture cost must be in [0, 1e-3], got {cfg.posture_cost}")
        if model.nq != kin.n_joints:
            raise ValueError("mink solver needs a model whose only joints are the arm's")
        self.kin = kin
        self.model = model
        self.configuration = mink.Configuration(model)
        self.frame_task = mink.FrameTask(
            kin.tip_site, "site", position_cost=1.0, orientation_cost=0.0, lm_damping=1e-6
        )
        self.posture_task = mink.PostureTask(model, cost=cfg.posture_cost)
        self.posture_task.set_target(kin.home)
        self.tasks: list[mink.Task] = [self.frame_task, self.posture_task]
        if cfg.pointer_down:
            self.axis_task = mink.AxisAlignTask(kin.tip_site, "site", axis=(0, 0, 1), cost=1.0)
            self.axis_task.set_target(np.array([0.0, 0.0, -1.0]))
            self.tasks.append(self.axis_task)
        self.limits = [mink.ConfigurationLimit(model)]
        self._site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, kin.tip_site)
        self._cos_tilt = float(np.cos(np.radians(cfg.tilt_tol_deg)))

    @property
    def pointer_down(self) -> bool:
        return self.config.pointer_down

    def solve(self, target: np.ndarray, seed: np.ndarray | None = None) -> IKResult:
        """Joint angles that put the tip site at world `target`; seed defaults to home."""
        started = time.perf_counter()
        target = np.asarray(target, dtype=float)
        kin = self.kin
        self.frame_task.set_target(mink.SE3.from_translation(target))
        q0 = kin.home if seed is None else kin.clip(np.asarray(seed, dtype=float))
        q, iterations, done = self._attempt(q0, target)
        if not done and not np.array_equal(q0, kin.home):
            q_restart, more, _ = self._attempt(kin.home, target)
            iterations += more
            if np.linalg.norm(kin.fk(q_restart) - target) < np.linalg.norm(kin.fk(q) - target):
                q = q_restart
        return score(
            kin,
            kin.clip(q),
            target,
            iterations=iterations,
            started=started,
            tol_m=self.config.tol_m,
            pointer_down=self.pointer_down,
            max_tilt_deg=self.config.max_tilt_deg,
        )

    def _attempt(self, seed: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, int, bool]:
        cfg, conf = self.config, self.configuration
        conf.update(seed)
        data = conf.data
        for it in range(1, cfg.max_iterations + 1):
            velocity = mink.solve_ik(
                conf, self.tasks, cfg.dt, "daqp", damping=cfg.damping, limits=self.limits
            )
            conf.integrate_inplace(velocity, cfg.dt)
            err = np.linalg.norm(data.site_xpos[self._site] - target)
            down = -data.site_xmat[self._site][8] >= self._cos_tilt
            if err < cfg.tol_m and (down or not cfg.pointer_down):
                return conf.q.copy(), it, True
        return conf.q.copy(), cfg.max_iterations, False
