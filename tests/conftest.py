"""Shared test set-up: headless rendering must be chosen before anything imports mujoco."""

import minarm_mj  # noqa: F401  (sets MUJOCO_GL=egl when there is no display)
