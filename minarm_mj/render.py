"""Offscreen stills of a scene with fast CPU settings (no MSAA, no shadows; SIM.md).

A renderer belongs to the thread that created it and must not be mixed with dm_control's
rendering in one process; `import minarm_mj` has already chosen EGL on headless machines.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import mujoco
import numpy as np

from learning.runs import write_atomic
from minarm_mj.scene import CAMERA, Scene


def make_renderer(scene: Scene, width: int = 1280, height: int = 720) -> mujoco.Renderer:
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    renderer = mujoco.Renderer(scene.model, height=height, width=width)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    return renderer


def render_rgb(scene: Scene, renderer: mujoco.Renderer, camera: str = CAMERA) -> np.ndarray:
    """The current state as an (height, width, 3) uint8 image."""
    renderer.update_scene(scene.data, camera=camera)
    return renderer.render()


def save_png(image: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    write_atomic(path, iio.imwrite("<bytes>", image, extension=".png"))
    return path


def render_png(
    scene: Scene, path: str | Path, width: int = 1280, height: int = 720, camera: str = CAMERA
) -> Path:
    """Render the scene's current state to a PNG file (written atomically)."""
    renderer = make_renderer(scene, width, height)
    try:
        return save_png(render_rgb(scene, renderer, camera), path)
    finally:
        renderer.close()
