"""Everything that touches MuJoCo: scene, simulator, rendering, environments and the CLI."""

import os

# MuJoCo picks its OpenGL back end when it is first imported, so this must run before any
# `import mujoco`. Headless machines get EGL (Mesa's llvmpipe renders on the CPU); a user's
# own MUJOCO_GL always wins.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
