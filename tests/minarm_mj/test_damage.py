"""Rendering only what changed: frames rebuilt from damage rectangles look like whole renders
(up to rounding on edges), a still scene renders nothing, and the depth-only buffers render
exactly what MuJoCo's own buffers do."""

import mujoco
import numpy as np
import pytest

from learning.board import CONFIG_A_SPEC, Board
from minarm_mj import cameras
from minarm_mj.arm_env import ArmEnv
from minarm_mj.damage import Damage
from minarm_mj.frames import Curve, Frames
from minarm_mj.marks import PathMarks
from minarm_mj.render import make_renderer, render_rgb
from minarm_mj.scene import build_scene

W, H = 320, 180
CAPTION = ["GREEDY POLICY", "STEP 1: (3, 0) -> (3, 1)"]


@pytest.fixture(scope="module")
def scene():
    return build_scene()


@pytest.fixture(scope="module")
def poses(scene):
    """The arm's joint angles through two cell moves, every third control period."""
    env = ArmEnv(Board.from_spec(CONFIG_A_SPEC), scene=scene)
    env.reset(env.board.reset(6))
    out = []
    env.on_tick = lambda: out.append(scene.data.qpos.copy())
    for cell in (7, 4):
        env.step(cell)
    env.on_tick = None
    return out[::3]


def edges(image: np.ndarray) -> np.ndarray:
    """Pixels within one pixel of a colour step (> 8 levels to a 4-neighbour)."""
    img = image.astype(int)
    step = np.zeros(img.shape[:2], dtype=bool)
    dy = np.abs(img[1:] - img[:-1]).max(axis=2) > 8
    dx = np.abs(img[:, 1:] - img[:, :-1]).max(axis=2) > 8
    step[1:] |= dy
    step[:-1] |= dy
    step[:, 1:] |= dx
    step[:, :-1] |= dx
    near = step.copy()
    near[1:] |= step[:-1]
    near[:-1] |= step[1:]
    near[:, 1:] |= step[:, :-1]
    near[:, :-1] |= step[:, 1:]
    return near


def stale(damaged: np.ndarray, whole: np.ndarray) -> np.ndarray:
    """Pixels that differ other than by rounding: a narrowed camera moves an edge by a
    fraction of a pixel, so an edge both frames have may differ beside itself; a line or a
    region that only one of them has (a stale trail, a shadow left behind) may not."""
    off = np.abs(damaged.astype(int) - whole).max(axis=2) > 8
    return off & ~(edges(damaged) & edges(whole))


@pytest.mark.parametrize(("quality", "layout"), [("fast", "single"), ("high", "split")])
def test_frames_from_what_changed_look_like_whole_renders(scene, poses, quality, layout):
    x = np.arange(1.0, 11.0)
    kw = {"quality": quality, "layout": layout, "curve": Curve(x, x, x)}
    damaged, whole = Frames(scene, W, H, **kw), Frames(scene, W, H, **kw)
    marks = PathMarks(scene)
    marks.reset(6)
    scene.set_board(Board.from_spec(CONFIG_A_SPEC).reset(6).black)
    shares = []
    try:
        for i, q in enumerate([*poses, None]):
            if q is None:  # the arm still, a trail across the board: only the lines changed
                for cell in (0, len(scene.cell_centres) - 1):
                    marks.add_tip(scene.cell_centres[cell] + (0.0, 0.0, 0.005))
            else:
                scene.data.qpos[:] = q
                mujoco.mj_kinematics(scene.model, scene.data)
                marks.add_tip(scene.data.site_xpos[scene.tip_site_id])
            if i == len(poses) // 2:  # the first touch: a cell turns white, an arrow appears
                scene.set_cell_black(7, False)
                marks.add_step(6, 7, wasted=False)
            a = damaged.render(marks, CAPTION, 5.0)
            b = whole.render(marks, CAPTION, 5.0, whole=True)
            bad = stale(a, b)
            assert not bad.any(), f"frame {i}: {bad.sum()} pixels stale, not rounding"
            off = np.abs(a.astype(int) - b).max(axis=2) > 8
            assert off.mean() < 0.002, f"frame {i}: {off.sum()} pixels off"
            for panel in damaged.panels:
                r = panel.rendered
                area = 0 if r is None else (r[2] - r[0]) * (r[3] - r[1])
                shares.append(area / (panel.damage.width * panel.damage.height))
    finally:
        damaged.close()
        whole.close()
        scene.set_board(0)
    assert shares[0] == 1.0  # the first frame is rendered whole
    assert np.mean(shares[1:]) < 0.6  # and the others mostly not


def test_a_still_scene_renders_nothing_a_new_trail_segment_little_a_moved_camera_all(scene):
    renderer = make_renderer(scene, W, H)
    damage = Damage(W, H)
    try:
        renderer.update_scene(scene.data, camera=cameras.OVERVIEW)
        assert damage.rect(renderer.scene) == damage.whole
        renderer.update_scene(scene.data, camera=cameras.OVERVIEW)
        assert damage.rect(renderer.scene) is None
        marks = PathMarks(scene)
        marks.reset(0)
        a, b = scene.cell_centres[[0, 1]]
        for point in (a, b):
            marks.add_tip(point)
        renderer.update_scene(scene.data, camera=cameras.OVERVIEW)
        marks.draw(renderer.scene, np.array([1.0, 0.0, 0.0]))
        x0, y0, x1, y1 = damage.rect(renderer.scene)
        assert (x1 - x0) * (y1 - y0) < 0.05 * W * H
        scene.model.cam_pos[scene.model.camera(cameras.OVERVIEW).id] += 0.01
        mujoco.mj_camlight(scene.model, scene.data)
        renderer.update_scene(scene.data, camera=cameras.OVERVIEW)
        assert damage.rect(renderer.scene) == damage.whole
    finally:
        renderer.close()
        scene.model.cam_pos[scene.model.camera(cameras.OVERVIEW).id] -= 0.01
        mujoco.mj_camlight(scene.model, scene.data)


@pytest.mark.parametrize("quality", ["fast", "high"])
def test_depth_without_stencil_renders_what_mujocos_own_buffers_render(scene, quality):
    ours = make_renderer(scene, W, H, quality)
    try:
        assert ours.stencil_dropped
        image = render_rgb(scene, ours, cameras.ARM)
    finally:
        ours.close()
    plain = mujoco.Renderer(scene.model, height=H, width=W)  # settings as make_renderer left them
    try:
        plain.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = quality == "high"
        plain.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        plain.update_scene(scene.data, camera=cameras.ARM)
        assert np.array_equal(image, plain.render())
    finally:
        plain.close()
