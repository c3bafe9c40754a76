import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from minarm_mj.render import render_png
from minarm_mj.scene import build_scene

GL_VARS = ("DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")


def test_png_of_the_scene_shows_the_board_colours(tmp_path):
    scene = build_scene()
    scene.set_board(0)
    white = iio.imread(render_png(scene, tmp_path / "white.png", 320, 180))
    scene.set_board(0xFF)
    black = iio.imread(render_png(scene, tmp_path / "black.png", 320, 180))
    assert white.shape == (180, 320, 3)
    assert white.std() > 10  # not a blank frame
    assert white.mean() > black.mean() + 1  # recolouring shows at the next render
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temp files
    assert np.any(white != black)


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({}, "egl None"),  # headless: EGL, PyOpenGL's platform left to mujoco
        ({"MUJOCO_GL": "osmesa"}, "osmesa None"),  # the user's choice wins
        ({"MUJOCO_GL": "glfw", "PYOPENGL_PLATFORM": "glx"}, "glfw glx"),
        ({"DISPLAY": ":0"}, "None None"),  # a display: MuJoCo's own default
    ],
)
def test_mujoco_gl_is_chosen_only_when_the_user_did_not(env, expected):
    base = {k: v for k, v in os.environ.items() if k not in GL_VARS}
    code = f"import os, minarm_mj; print(*(os.environ.get(k) for k in {GL_VARS[1:]!r}))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**base, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.split() == expected.split()
