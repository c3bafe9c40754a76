import imageio.v3 as iio
import numpy as np

from minarm_mj.render import render_png
from minarm_mj.scene import build_scene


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
