"""Offscreen stills of a scene; fast CPU settings by default (no MSAA, no shadows; SIM.md).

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

QUALITIES = ("fast", "high")
HIGH_SAMPLES, HIGH_SHADOW = 4, 1024  # MSAA samples and shadow map size of quality="high"


def make_renderer(
    scene: Scene, width: int = 1280, height: int = 720, quality: str = "fast"
) -> mujoco.Renderer:
    """A renderer of `width` x `height`; quality "high" adds 4x MSAA and shadows."""
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if quality not in QUALITIES:
        raise ValueError(f"quality must be one of {', '.join(QUALITIES)}, got {quality!r}")
    high = quality == "high"
    vis = scene.model.vis
    # read when the GL context is made: the offscreen buffer must hold the image
    vis.quality.offsamples = HIGH_SAMPLES if high else 0
    vis.quality.shadowsize = HIGH_SHADOW if high else 0
    vis.global_.offwidth = max(vis.global_.offwidth, width)
    vis.global_.offheight = max(vis.global_.offheight, height)
    renderer = mujoco.Renderer(scene.model, height=height, width=width)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = high
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    return renderer


def sees_sky(model: mujoco.MjModel, data: mujoco.MjData, camera: int, aspect: float) -> bool:
    """Whether any ray of the camera's frame points above the horizon (the skybox is drawn
    over the whole frame before the scene, so a camera that cannot see it skips it)."""
    if model.cam_projection[camera] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
        return False
    mat = data.cam_xmat[camera].reshape(3, 3)
    ty = np.tan(np.radians(model.cam_fovy[camera]) / 2)
    corners = [mat @ [sx * ty * aspect, sy * ty, -1.0] for sx in (-1, 1) for sy in (-1, 1)]
    return any(c[2] > 0 for c in corners)


def render_rgb(scene: Scene, renderer: mujoco.Renderer, camera: str = CAMERA) -> np.ndarray:
    """The current state as an (height, width, 3) uint8 image, the camera fitted to it."""
    scene.frame_camera(camera, renderer.width / renderer.height)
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
