"""Everything that touches MuJoCo: scene, simulator, rendering, environments and the CLI."""

import os

# MuJoCo picks its OpenGL back end when it is first imported, so this must run before any
# `import mujoco`. Headless machines get EGL (Mesa's llvmpipe renders on the CPU); a user's
# own MUJOCO_GL always wins (mujoco and dm_control then set PYOPENGL_PLATFORM to match).
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from gymnasium.envs.registration import register, registry

# By entry-point string: `gymnasium.make("minarm/ArmCheckerboard-v0")` works after
# `import minarm_mj` without loading MuJoCo until the environment is made.
if "minarm/ArmCheckerboard-v0" not in registry:
    register(id="minarm/ArmCheckerboard-v0", entry_point="minarm_mj.arm_env:ArmCheckerboardEnv")
