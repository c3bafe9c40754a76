"""The scene's look: framing, a background that is not black, shadows in high quality, the
top camera's orientation, and physics untouched by any of it."""

import re

import mujoco
import numpy as np
import pytest

from learning.board import CONFIG_A_SPEC, Board
from minarm_mj import cameras
from minarm_mj.arm_env import ArmEnv
from minarm_mj.render import make_renderer, render_rgb
from minarm_mj.scene import build_scene
from tests.minarm_mj.helpers import cell_luma, project


@pytest.fixture(scope="module")
def scene():
    return build_scene()


def board_pixels(scene, camera, width, height):
    """Mask of the board's visible pixels: what changes when every cell turns black."""
    renderer = make_renderer(scene, width, height)
    try:
        scene.set_board(0)
        white = render_rgb(scene, renderer, camera).astype(int)
        scene.set_board(0xFF)
        black = render_rgb(scene, renderer, camera).astype(int)
    finally:
        renderer.close()
        scene.set_board(0)
    return np.abs(white - black).sum(axis=2) > 150


def test_default_camera_frames_the_board_wide_at_16_9(scene):
    mask = board_pixels(scene, cameras.OVERVIEW, 1280, 720)
    cols, rows = np.flatnonzero(mask.any(axis=0)), np.flatnonzero(mask.any(axis=1))
    assert (cols.max() - cols.min() + 1) / 1280 >= 0.45
    assert cols.min() > 0 and cols.max() < 1279 and rows.min() > 0 and rows.max() < 719  # whole


@pytest.mark.parametrize("camera", [cameras.ARM, cameras.BOARD])
def test_other_cameras_show_the_whole_board(scene, camera):
    mask = board_pixels(scene, camera, 640, 360)
    cols, rows = np.flatnonzero(mask.any(axis=0)), np.flatnonzero(mask.any(axis=1))
    assert cols.min() > 0 and cols.max() < 639 and rows.min() > 0 and rows.max() < 359
    assert mask.sum() > 0.01 * mask.size


@pytest.mark.parametrize("camera", [cameras.OVERVIEW, cameras.ARM])
def test_background_is_not_black(scene, camera):
    renderer = make_renderer(scene, 320, 180)
    try:
        image = render_rgb(scene, renderer, camera)
    finally:
        renderer.close()
    board = board_pixels(scene, camera, 320, 180)
    background = image[~board].astype(float)
    assert (background.max(axis=1) < 12).mean() < 0.01  # next to no black void
    assert background.mean() > 60


def test_the_top_camera_has_row_0_at_the_top_and_columns_left_to_right(scene):
    scene.set_board(1 << 1)  # only cell (0, 1) black
    renderer = make_renderer(scene, 240, 320)
    try:
        image = render_rgb(scene, renderer, cameras.BOARD)
    finally:
        renderer.close()
        scene.set_board(0)
    luma = cell_luma(image, scene, cameras.BOARD)
    assert luma[1] < 60 and np.all(np.delete(luma, 1) > 150)
    (u0, u1), (v0, v1) = project(scene, cameras.BOARD, scene.cell_centres[[0, 1]], 240, 320)
    assert u1 > u0 and v0 == v1  # column 1 right of column 0, same row
    (_, _), (va, vb) = project(scene, cameras.BOARD, scene.cell_centres[[0, 6]], 240, 320)
    assert va < vb  # row 0 above row 3


def test_high_quality_casts_the_arms_shadow_and_cells_stay_black_or_white(scene):
    images = {}
    scene.set_board(0b10011001)
    for quality in ("fast", "high"):
        renderer = make_renderer(scene, 320, 180, quality)
        try:
            images[quality] = render_rgb(scene, renderer, cameras.ARM)
        finally:
            renderer.close()
    scene.set_board(0)
    luma = {q: image.astype(float).mean(axis=2) for q, image in images.items()}
    assert (luma["fast"] - luma["high"] > 40).mean() > 0.01  # shade where the key light is blocked
    for image in images.values():  # matte cells: no highlight greys a black one
        cells = cell_luma(image, scene, cameras.ARM)
        black = np.array([bool(0b10011001 >> i & 1) for i in range(8)])
        assert cells[black].max() < 60 and cells[~black].min() > 150, cells


def _physics_only(xml: str) -> str:
    """The scene's MJCF without what only a viewer sees: sky and floor textures, materials,
    lights, cameras, the floor and the <visual> settings."""
    for tag in ("texture", "material", "light", "camera"):
        xml = re.sub(rf"<{tag}\b[^>]*/>", "", xml)
    xml = re.sub(r"<geom name=\"floor_\d\"[^>]*/>", "", xml)
    xml = re.sub(r"<visual>.*?</visual>", "", xml, flags=re.S)
    return re.sub(r' material="[^"]*"', "", xml)


def test_the_look_leaves_the_physics_bit_for_bit_alone(scene):
    """Replay the servo setpoints of five cell moves on the scene and on its physics-only
    twin: every qpos and every contact sensor reading must agree bit for bit."""
    bare = mujoco.MjModel.from_xml_string(_physics_only(scene.to_xml()))
    assert bare.ncam == 0 and bare.nlight == 0 and bare.nmat == 0 and bare.ngeom < scene.model.ngeom
    env = ArmEnv(Board.from_spec(CONFIG_A_SPEC), scene=scene)
    env.reset(env.board.reset(6))
    q0 = scene.data.qpos.copy()
    setpoints = []
    env.on_tick = lambda: setpoints.append(scene.data.ctrl.copy())
    for cell in (7, 4, 3, 0, 1):
        env.step(cell)
    env.on_tick = None
    runs = []
    for model in (scene.model, bare):
        data = mujoco.MjData(model)
        data.qpos[:] = data.ctrl[:] = q0
        mujoco.mj_forward(model, data)
        trace = []
        for ctrl in setpoints:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, nstep=env.sim.substeps)
            trace.append(np.concatenate([data.qpos, data.sensordata]))
        runs.append(np.array(trace))
    assert len(setpoints) > 300 and runs[0][:, len(q0) :].any()  # moves that pressed cells
    assert np.array_equal(runs[0], runs[1])
