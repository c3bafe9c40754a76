"""Offscreen stills of a scene; fast CPU settings by default (no MSAA, no shadows; SIM.md).

A renderer belongs to the thread that created it and must not be mixed with dm_control's
rendering in one process; `import minarm_mj` has already chosen EGL on headless machines.

`Renderer` is mujoco.Renderer with two savings for a CPU rasteriser, neither of which changes
a pixel: its offscreen buffer keeps depth without stencil (MuJoCo clears depth but not
stencil every frame, which on a packed depth-stencil buffer is a read-modify-write of every
sample; only reflections use stencil, and they are off), and it can render a rectangle of
the frame alone (`render_rect`, for the parts of a video frame that changed).
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import mujoco
import numpy as np

from learning.runs import write_atomic
from minarm_mj.damage import Rect, Shadows, narrow, widen
from minarm_mj.scene import CAMERA, Scene

QUALITIES = ("fast", "high")
HIGH_SAMPLES, HIGH_SHADOW = 4, 1024  # MSAA samples and shadow map size of quality="high"


class Renderer(mujoco.Renderer):
    """mujoco.Renderer with a depth-only offscreen buffer and `render_rect`."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int) -> None:
        super().__init__(model, height=height, width=width)
        self.stencil_dropped = _drop_stencil(self._mjr_context)
        self.shadows = Shadows.of(self._mjr_context)  # the context's shadow map, if any

    def render_rect(self, image: np.ndarray, rect: Rect) -> None:
        """Render the part of the frame in `rect` (GL pixels, origin bottom left) into the
        same part of `image` (the whole frame, top row first); the rest of `image` is left
        alone. The whole frame's rectangle renders exactly as `render`; a smaller one
        through the camera narrowed to it, which rounds differently in the last bit here
        and there (a colour level, now and then an edge pixel)."""
        x0, y0, x1, y1 = rect
        if self._gl_context:
            self._gl_context.make_current()
        viewport = mujoco.MjrRect(x0, y0, x1 - x0, y1 - y0)
        whole = rect == (0, 0, self.width, self.height)
        saved = None if whole else narrow(self.scene, rect, self.width, self.height)
        try:
            mujoco.mjr_render(viewport, self.scene, self._mjr_context)
        finally:
            if saved is not None:
                widen(self.scene, saved)
        part = np.empty((y1 - y0, x1 - x0, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(part, None, viewport, self._mjr_context)
        image[self.height - y1 : self.height - y0, x0:x1] = part[::-1]


def _drop_stencil(con: mujoco.MjrContext) -> bool:
    """Give the offscreen buffer and the shadow map depth without stencil, at the precision
    MuJoCo chose (32-bit float, 24-bit integer); where the GL refuses, each stays as MuJoCo
    made it. True if both were swapped."""
    from OpenGL import GL
    from OpenGL.error import GLError

    def complete() -> bool:
        return GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER) == GL.GL_FRAMEBUFFER_COMPLETE

    def offscreen(depth_format: int, point: int) -> bool:
        size = (con.offWidth, con.offHeight)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, con.offFBO)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, con.offDepthStencil)
        if con.offSamples:
            GL.glRenderbufferStorageMultisample(
                GL.GL_RENDERBUFFER, con.offSamples, depth_format, *size
            )
        else:
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, depth_format, *size)
        GL.glFramebufferRenderbuffer(
            GL.GL_FRAMEBUFFER, GL.GL_DEPTH_STENCIL_ATTACHMENT, GL.GL_RENDERBUFFER, 0
        )
        GL.glFramebufferRenderbuffer(
            GL.GL_FRAMEBUFFER, point, GL.GL_RENDERBUFFER, con.offDepthStencil
        )
        return complete()

    def shadow_map(internal: int, pixel_format: int, pixel_type: int) -> bool:
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, con.shadowFBO)
        GL.glBindTexture(GL.GL_TEXTURE_2D, con.shadowTex)  # its filtering and compare stay
        size = con.shadowSize
        GL.glTexImage2D(
            GL.GL_TEXTURE_2D, 0, internal, size, size, 0, pixel_format, pixel_type, None
        )
        return complete()

    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, con.offDepthStencil)
    made = int(
        GL.glGetRenderbufferParameteriv(GL.GL_RENDERBUFFER, GL.GL_RENDERBUFFER_INTERNAL_FORMAT)
    )
    unit = GL.glGetIntegerv(GL.GL_ACTIVE_TEXTURE)
    bound = GL.glGetIntegerv(GL.GL_TEXTURE_BINDING_2D)
    swapped = True
    try:
        swapped = offscreen(GL.GL_DEPTH_COMPONENT32F, GL.GL_DEPTH_ATTACHMENT)
    except GLError:
        swapped = False
    if not swapped:
        offscreen(made, GL.GL_DEPTH_STENCIL_ATTACHMENT)
    if con.shadowFBO:
        try:
            ok = shadow_map(GL.GL_DEPTH_COMPONENT24, GL.GL_DEPTH_COMPONENT, GL.GL_UNSIGNED_INT)
        except GLError:
            ok = False
        if not ok:  # MuJoCo's format
            shadow_map(GL.GL_DEPTH24_STENCIL8, GL.GL_DEPTH_STENCIL, GL.GL_UNSIGNED_INT_24_8)
        swapped = swapped and ok
    GL.glActiveTexture(unit)
    GL.glBindTexture(GL.GL_TEXTURE_2D, bound)
    mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
    return swapped


def make_renderer(
    scene: Scene, width: int = 1280, height: int = 720, quality: str = "fast"
) -> Renderer:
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
    renderer = Renderer(scene.model, height=height, width=width)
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
