"""The simulated MiniARM as the arm behind hw_bridge's stand-ins (`hw_bridge.emulator.arm`).

One physics for every stand-in: SimBridge, the board emulator and the servo-bus emulators
all drive this class, so a replay through any of them steps the same MJCF scene with the
same setpoints at the same control rate, and a touch is the cell contact sensors' verdict
(`Simulator.contacts`), never a height threshold. hw_bridge defines the interface and never
imports this module; the CLI plugs it in.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hw_bridge.bridge import ArmConfig, arm_config_from_kinematics
from hw_bridge.emulator.arm import SETTLE_TIMEOUT, ServoArm
from ik.kinematics import Kinematics
from minarm_mj.assets import ARM_XML
from minarm_mj.scene import CELL_THICKNESS, TIP_GEOM, Scene
from minarm_mj.simulator import DEFAULT_CONTROL_HZ, Simulator


def model_arm_config() -> ArmConfig:
    """The arm from the MJCF alone (no board): joints via ik.kinematics, the touch radius
    from the tip geom; what calibration and the emulator CLI need without a scene."""
    model = mujoco.MjModel.from_xml_path(str(ARM_XML))
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TIP_GEOM)
    radius = float(model.geom_size[tip][0]) if tip >= 0 else 1e-3
    return arm_config_from_kinematics(
        Kinematics.from_model(model), board_z=CELL_THICKNESS, touch_tolerance=radius
    )


def scene_arm_config(scene: Scene) -> ArmConfig:
    """The arm as the model states it; the touch rule (tip at the cells' top surface) is
    what a host without touch sensing falls back on (DynamixelBridge, replay recovery)."""
    return arm_config_from_kinematics(
        scene.kin, board_z=CELL_THICKNESS, touch_tolerance=scene.tip_radius
    )


class PhysicsArm(ServoArm):
    """The scene's position actuators as servos; `mujoco.mj_step` between setpoints."""

    def __init__(
        self,
        scene: Scene,
        *,
        control_hz: float = DEFAULT_CONTROL_HZ,
        settle_timeout: float = SETTLE_TIMEOUT,
    ) -> None:
        self.scene = scene
        self.sim = Simulator(scene, control_hz=control_hz, settle_timeout=settle_timeout)
        self._act = scene.actuator_ids
        self._dof = scene.kin.dof_adr
        self._qadr = scene.kin.qpos_adr
        lo, hi = scene.model.actuator_forcerange[self._act].T
        self._force_limit = np.maximum(np.abs(lo), np.abs(hi))
        super().__init__(
            scene_arm_config(scene), self.sim.control_period, settle_timeout=settle_timeout
        )
        self.power_on()

    def _reset_physics(self) -> None:
        self.sim.reset()

    def _drive(self, joints: np.ndarray, setpoint: np.ndarray) -> None:
        self.sim.data.ctrl[self._act[joints]] = setpoint[joints]

    def _advance(self) -> None:
        mujoco.mj_step(self.sim.model, self.sim.data, nstep=self.sim.substeps)

    @property
    def q(self) -> np.ndarray:
        return self.sim.q

    def _speed(self) -> float:
        return float(np.abs(self.sim.data.qvel[self._dof]).max())

    def _contact(self) -> bool:
        return bool(self.sim.contacts()[0].any())

    def place(self, q: np.ndarray) -> None:
        data = self.sim.data
        data.qpos[self._qadr] = np.asarray(q, dtype=float)
        data.qvel[self._dof] = 0.0
        data.ctrl[self._act] = data.qpos[self._qadr]
        mujoco.mj_forward(self.sim.model, data)
        self._goal = self.q
        self._ctrl = self._goal.copy()
        self._touching = self._contact()

    def effort(self) -> np.ndarray:
        force = self.sim.data.actuator_force[self._act]
        return np.clip(force / self._force_limit, -1.0, 1.0)
