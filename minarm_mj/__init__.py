"""Everything that touches MuJoCo: scene, simulator, rendering, environments and the CLI."""

import os

# MuJoCo picks its OpenGL back end when it is first imported, so this must run before any
# `import mujoco`. Headless machines get EGL (Mesa's llvmpipe renders on the CPU); a user's
# own MUJOCO_GL always wins.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from gymnasium.envs.registration import register, registry

# By entry-point string: `gymnasium.make("minarm/ArmCheckerboard-v0")` works after
# `import minarm_mj` without loading MuJoCo until the environment is made.
if "minarm/ArmCheckerboard-v0" not in registry:
    register(id="minarm/ArmCheckerboard-v0", entry_point="minarm_mj.arm_env:ArmCheckerboardEnv")
