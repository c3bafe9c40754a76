"""Video frames: the views rendered, the path marks drawn into them, the caption on top.

- `single`: one camera (`overview` unless told otherwise), the caption in its top-right
  corner (the arm enters the overview from the top left).
- `split`: the whole arm (`arm` camera) beside the board seen from above (`board` camera;
  the arm is hidden there, so no cell or number is covered, and the pointer's trail shows
  where it goes), and the run's learning curve along the bottom with a marker at the
  real-action count the clip is at.

Each camera is fitted to the aspect of the panel it fills. Renderers are made here, in the
thread that uses them, with the quality's MSAA and shadow settings. A panel renders again
only the part of its view that changed since its last frame (`minarm_mj.damage`); stills
(`whole=True`) are rendered whole.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from learning.metrics import moving_average
from learning.plots import WINDOW, pyplot
from learning.runs import EpisodeRecord
from minarm_mj import cameras
from minarm_mj.damage import Damage, Rect
from minarm_mj.marks import PathMarks
from minarm_mj.overlay import draw_text_block, text_block_size
from minarm_mj.render import make_renderer, sees_sky
from minarm_mj.scene import Scene

LAYOUTS = ("single", "split")
CURVE_SHARE = 0.25  # of the frame height: the learning curve strip (split)
BOARD_SHARE = 0.3  # of the frame width: the board panel (split)
MARKER_RGB = (220, 30, 30)


def _even(x: float) -> int:
    return max(2, 2 * round(x / 2))


@dataclass(frozen=True)
class Curve:
    """A run's learning curve: n_s and l_t per episode, against real actions so far."""

    real_actions: np.ndarray
    n_s: np.ndarray
    l_t: np.ndarray

    @classmethod
    def from_records(cls, records: Sequence[EpisodeRecord]) -> Curve:
        return cls(
            np.array([r.real_actions for r in records], dtype=float),
            np.array([r.n_s for r in records], dtype=float),
            np.array([r.l_t for r in records], dtype=float),
        )


class _Panel:
    """One camera rendered at one size, with the path marks drawn in; its image is rendered
    again where the view changed."""

    def __init__(
        self,
        scene: Scene,
        camera: str,
        width: int,
        height: int,
        quality: str,
        option: mujoco.MjvOption | None = None,
    ) -> None:
        self.scene, self.camera, self.option = scene, camera, option or mujoco.MjvOption()
        scene.frame_camera(camera, width / height)
        self.renderer = make_renderer(scene, width, height, quality)
        cam = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0:
            raise ValueError(f"the scene has no camera named {camera!r}")
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = sees_sky(
            scene.model, scene.data, cam, width / height
        )
        self.right = scene.data.cam_xmat[cam].reshape(3, 3)[:, 0].copy()
        self.damage = Damage(width, height, self.renderer.shadows)
        self.image = np.zeros((height, width, 3), dtype=np.uint8)
        self.rendered: Rect | None = None  # what the last `render` rendered again

    def render(self, marks: PathMarks, whole: bool = False) -> np.ndarray:
        """The view now (the panel's own buffer, overwritten by the next call); `whole`
        renders all of it, else only what changed since the last call."""
        self.renderer.update_scene(self.scene.data, camera=self.camera, scene_option=self.option)
        marks.draw(self.renderer.scene, self.right)
        rect = self.damage.rect(self.renderer.scene)
        self.rendered = self.damage.whole if whole else rect
        if self.rendered is not None:
            self.renderer.render_rect(self.image, self.rendered)
        return self.image

    def close(self) -> None:
        self.renderer.close()


class _CurvePanel:
    """The learning curve drawn once with matplotlib; each frame adds the marker."""

    def __init__(self, curve: Curve, width: int, height: int) -> None:
        plt = pyplot()
        dpi = 100 * width / 1280  # the figure's layout is the one of a 1280-wide frame
        fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="#20242a")
        ax = fig.add_axes((0.055, 0.24, 0.93, 0.66), facecolor="#2b3038")
        x = curve.real_actions
        for values, label, colour in (
            (curve.n_s, "n_s", "#ff8a1e"),
            (curve.l_t, "l_t", "#3cc4ff"),
        ):
            ax.plot(x, values, lw=0.6, alpha=0.35, color=colour)
            ax.plot(x, moving_average(values, WINDOW), lw=1.8, color=colour, label=label)
        ax.set_xlim(0, max(1.0, float(x.max(initial=1.0))))
        ax.set_ylim(bottom=0)
        for spine in ax.spines.values():
            spine.set_color("#8a9099")
        ax.tick_params(colors="#c8ccd2", labelsize=8)
        ax.set_xlabel("real actions", color="#c8ccd2", fontsize=8, labelpad=1)
        ax.set_title(
            f"learning curve: n_s and l_t per episode (faint) and mu_{WINDOW}",
            color="#e8eaee",
            fontsize=9,
            loc="left",
            pad=3,
        )
        ax.legend(loc="upper right", fontsize=8, frameon=False, labelcolor="#e8eaee", ncol=2)
        fig.canvas.draw()
        self.image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        # pixel columns of x = 0 and x = xmax, and rows of the axes' top and bottom
        (x0, y0), (x1, _) = ax.transData.transform([(0, 0), (ax.get_xlim()[1], 0)])
        top = ax.transAxes.transform((0, 1))[1]
        self.x0, self.x1, self.xmax = x0, x1, ax.get_xlim()[1]
        self.rows = slice(int(height - top), int(height - y0))
        plt.close(fig)

    def render(self, out: np.ndarray, progress: float | None) -> None:
        out[:] = self.image
        if progress is not None:
            col = round(self.x0 + (self.x1 - self.x0) * min(progress, self.xmax) / self.xmax)
            out[self.rows, max(0, col - 1) : col + 2] = MARKER_RGB


class Frames:
    """Makes the frames of one video: `render(marks, caption, progress)`, then `close`."""

    def __init__(
        self,
        scene: Scene,
        width: int,
        height: int,
        *,
        layout: str = "single",
        quality: str = "fast",
        camera: str = cameras.OVERVIEW,
        curve: Curve | None = None,
    ) -> None:
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
        if layout == "split" and curve is None:
            raise ValueError("the split layout needs the run's learning curve (episodes.csv)")
        self.width, self.height, self.layout = width, height, layout
        # caption text: 2 px per font pixel at 720p, less where a narrow frame needs it
        self.scale = max(1, round(min(height / 300, width / 640)))
        self.panels: list[_Panel] = []
        self.curve: _CurvePanel | None = None
        board_only = mujoco.MjvOption()
        board_only.geomgroup[2] = 0  # the arm's visual geoms: the trail shows the pointer
        if layout == "single":
            option = board_only if camera == cameras.BOARD else None
            self.panels.append(_Panel(scene, camera, width, height, quality, option))
            return
        curve_h = _even(height * CURVE_SHARE)
        board_w = _even(width * BOARD_SHARE)
        top_h = height - curve_h
        self.panels.append(_Panel(scene, cameras.ARM, width - board_w, top_h, quality))
        self.panels.append(_Panel(scene, cameras.BOARD, board_w, top_h, quality, board_only))
        assert curve is not None
        self.curve = _CurvePanel(curve, width, curve_h)

    @property
    def trail_width(self) -> float:
        return float(max(1, round(self.height / 360)))

    def render(
        self,
        marks: PathMarks,
        caption: list[str],
        progress: float | None = None,
        *,
        whole: bool = False,
    ) -> np.ndarray:
        """A new (height, width, 3) uint8 frame (never reused: a writer thread may hold the
        previous one). `whole`: render every pixel (stills), not only what changed."""
        marks.trail_width = self.trail_width
        if self.layout == "single":
            frame = self.panels[0].render(marks, whole).copy()
            width, _ = text_block_size(caption, self.scale)
            x = max(0, self.width - width - 8 * self.scale)
        else:
            frame = np.empty((self.height, self.width, 3), dtype=np.uint8)
            arm, board = (p.render(marks, whole) for p in self.panels)
            frame[: arm.shape[0], : arm.shape[1]] = arm
            frame[: board.shape[0], arm.shape[1] :] = board
            assert self.curve is not None
            self.curve.render(frame[arm.shape[0] :], progress)
            x = 8 * self.scale
        draw_text_block(frame, caption, x=x, y=8 * self.scale, scale=self.scale)
        return frame

    def close(self) -> None:
        for panel in self.panels:
            panel.close()
