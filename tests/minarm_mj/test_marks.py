"""What the video explains: path arrows and numbers where the path goes, the trail, the
caption (cells as (r, c), n_s and l_t only once an episode is over), the split layout."""

import itertools
import json

import imageio.v3 as iio
import mujoco
import numpy as np
import pytest

from learning.board import CONFIG_A_SPEC, Board
from minarm_mj import cameras
from minarm_mj.arm_env import ArmEnv
from minarm_mj.cli import main
from minarm_mj.marks import (
    DIGIT_RGBA,
    LANE,
    PATH_RGBA,
    START_RGBA,
    WASTED_RGBA,
    PathMarks,
)
from minarm_mj.scene import build_scene
from minarm_mj.video import HOLD_END, HOLD_START, Clip, play_clip
from tests.minarm_mj.helpers import project

GREEDY = [7, 4, 3, 0]  # config A's optimal path from (3, 0): (3, 1) (2, 0) (1, 1) (0, 0)


def hue(rgb):
    """HSV hue in degrees and saturation of an RGB triple (any scale)."""
    r, g, b = (float(x) for x in rgb[:3])
    top, low = max(r, g, b), min(r, g, b)
    if top == low:
        return 0.0, 0.0
    if top == r:
        h = (g - b) / (top - low) % 6
    elif top == g:
        h = (b - r) / (top - low) + 2
    else:
        h = (r - g) / (top - low) + 4
    return 60 * h, (top - low) / top


def looks_like(pixel, rgba, tol=15.0):
    """Saturated and of the same hue as `rgba`, whatever the lighting did to its value."""
    (h, s), (h0, _) = hue(pixel), hue(rgba)
    return s > 0.5 and min(abs(h - h0), 360 - abs(h - h0)) < tol


def badge_ring(scene, cell, width, height):
    """(row, column) of a point on the orange ring of a cell's badge, beside its digit."""
    ring = scene.cell_centres[cell] + np.array([0.14, 0.0, 0.0]) * scene.layout.pitch
    u, v = project(scene, cameras.BOARD, ring, width, height)
    return v[0], u[0]


def test_path_arrows_and_badges_appear_where_the_path_goes(arm_run, capsys):
    width, height = 320, 480
    png = arm_run / "board.png"
    args = ["render", str(arm_run), "--camera", cameras.BOARD, "--size", f"{width}x{height}"]
    assert main([*args, "--fps", "10", "--png", str(png), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"][0]["touched"] == GREEDY
    image = iio.imread(png)
    scene = build_scene()
    u, v = project(scene, cameras.BOARD, scene.cell_centres, width, height)
    for cell in range(8):
        pixel = image[v[cell], u[cell]]
        if cell in GREEDY:  # a numbered badge: orange around its dark digit
            ring = badge_ring(scene, cell, width, height)
            assert looks_like(image[ring], PATH_RGBA), (cell, image[ring])
        elif cell == 6:  # the start
            assert looks_like(pixel, START_RGBA), pixel
        else:  # never visited: plain white
            assert pixel.min() > 200, (cell, pixel)
    # arrows: orange halfway along every step, nothing between cells the path never joined
    path = [6, *GREEDY]
    for a, b in itertools.pairwise(path):
        middle = (scene.cell_centres[a] + scene.cell_centres[b]) / 2
        along = scene.cell_centres[b] - scene.cell_centres[a]
        side = np.cross(along / np.linalg.norm(along), [0, 0, 1]) * 0.08 * scene.layout.pitch
        mu, mv = project(scene, cameras.BOARD, middle + side, width, height)
        assert looks_like(image[mv[0], mu[0]], PATH_RGBA), (a, b, image[mv[0], mu[0]])
    for a, b in ((1, 2), (2, 5)):  # diagonals no step took
        middle = (scene.cell_centres[a] + scene.cell_centres[b]) / 2
        mu, mv = project(scene, cameras.BOARD, middle, width, height)
        assert not looks_like(image[mv[0], mu[0]], PATH_RGBA)


def _boxes(marks, right, rgba):
    box = mujoco.mjtGeom.mjGEOM_BOX
    return [g for g in marks._build(np.array(right)) if g.kind == box and np.allclose(g.rgba, rgba)]


def test_digits_face_the_view_they_are_drawn_for():
    marks = PathMarks(build_scene())
    marks.reset(6)
    marks.add_step(6, 7, wasted=False)
    for right in ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0)):
        up = np.cross([0.0, 0.0, 1.0], right)
        rows = {round(float(g.pos @ up), 6) for g in _boxes(marks, right, DIGIT_RGBA)}
        assert len(rows) == 7  # the 7 font rows of "1", stacked along the view's up


def test_revisits_get_their_own_badges_and_arrows_back_run_beside_arrows_there():
    scene = build_scene()
    marks = PathMarks(scene)
    marks.reset(6)
    for a, b in ((6, 7), (7, 6), (6, 7)):
        marks.add_step(a, b, wasted=True)
    centres = [c for c, _, _ in marks.badges()]
    assert len({tuple(np.round(c, 6)) for c in centres}) == 4  # no two badges on one spot
    # each arrow runs LANE to the right of the line between its badges: a move back along
    # the same cells is drawn beside the move there, not on top of it
    shafts = [g.pos for g in _boxes(marks, (1.0, 0.0, 0.0), WASTED_RGBA)][:3]
    for (a, b), shaft in zip(itertools.pairwise(centres), shafts, strict=True):
        along = (b - a)[:2] / np.linalg.norm((b - a)[:2])
        right = np.array([along[1], -along[0]])
        assert abs((shaft - a)[:2] @ right - LANE * scene.layout.pitch) < 1e-9


class _Captions:
    """A sink that only keeps what the caption said at every still and every tick."""

    def __init__(self, scene):
        self.marks = PathMarks(scene)
        self.caption = []
        self.progress = None
        self.seen = []

    def hold(self, seconds):
        self.seen.append(("hold", seconds, list(self.caption)))

    def tick(self):
        self.seen.append(("tick", 0.0, list(self.caption)))


def test_caption_names_cells_and_gives_n_s_l_t_once_the_episode_is_over():
    board = Board.from_spec(CONFIG_A_SPEC)
    env = ArmEnv(board)
    sink = _Captions(env.scene)
    env.on_tick = sink.tick
    clip = Clip("GREEDY POLICY", board.reset(6), actions=GREEDY, real_actions=1000)
    moves, result = play_clip(env, clip, sink)
    assert [m.touched for m in moves] == GREEDY
    first, last = sink.seen[0], sink.seen[-1]
    assert first[:2] == ("hold", HOLD_START) and last[:2] == ("hold", HOLD_END)
    assert first[2] == ["GREEDY POLICY AFTER 1000 REAL ACTIONS", "START (3, 0)   BLACK CELLS 4"]
    assert last[2][-1] == result == "DONE IN 4 STEPS   N_S 1.00   L_T 1.06"
    during = [c for kind, _, c in sink.seen if kind == "tick"]
    assert during and not any("N_S" in line for c in during for line in c)
    assert ["STEP 2: (3, 1) -> (2, 0)   BLACK LEFT 3" in c for c in during].count(True) > 10
    assert any("STEP 4: (1, 1) -> (0, 0)   BLACK LEFT 1" in c for c in during)


def test_training_episodes_count_real_actions(arm_run):
    board = Board.from_spec(CONFIG_A_SPEC)
    env = ArmEnv(board)
    sink = _Captions(env.scene)
    env.on_tick = sink.tick
    clip = Clip("EPISODE 3 OF 6", board.reset(6), actions=[7, 7], real_actions=20, counting=True)
    play_clip(env, clip, sink)
    titles = {c[0] for _, _, c in sink.seen}
    assert titles == {f"EPISODE 3 OF 6   REAL ACTIONS {n}" for n in (20, 21, 22)}
    assert sink.seen[-1][2][-1] == "STOPPED AFTER 2 STEPS, 3 BLACK LEFT"
    assert any("(3, 1) -> (3, 1)" in line for _, _, c in sink.seen for line in c)


def test_split_layout_composes_arm_board_and_learning_curve(arm_run, capsys):
    width, height = 640, 360
    out = arm_run / "split.mp4"
    args = ["render", str(arm_run), "--layout", "split", "--size", f"{width}x{height}"]
    assert main([*args, "--fps", "10", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    image = iio.imread(doc["png"]).astype(int)
    curve_top = height - 2 * round(height * 0.25 / 2)
    board_left = width - 2 * round(width * 0.3 / 2)
    strip = image[curve_top:]
    # the curve strip: a dark figure with the red marker at the run's end (30 real actions)
    assert np.median(strip) < 80
    red = (strip[..., 0] > 180) & (strip[..., 1] < 80) & (strip[..., 2] < 80)
    columns = np.flatnonzero(red.sum(axis=0) > strip.shape[0] // 3)
    assert len(columns) and columns.min() > 0.9 * width
    # the board panel: the board from above, every cell white after the greedy episode
    scene = build_scene()
    corner = scene.cell_centres + np.array([0.3, 0.3, 0.0]) * scene.layout.pitch
    cu, cv = project(scene, cameras.BOARD, corner, width - board_left, curve_top)
    assert (image[cv, board_left + cu].min(axis=1) > 190).all()
    row, col = badge_ring(scene, 7, width - board_left, curve_top)
    assert looks_like(image[row, board_left + col], PATH_RGBA)
    # the arm panel: sky-less floor and table around the arm, not black
    assert image[:curve_top, :board_left].mean() > 60


def test_a_split_layout_without_a_learning_curve_is_refused(arm_run, capsys):
    (arm_run / "episodes.csv").rename(arm_run / "episodes.bak")
    try:
        assert main(["render", str(arm_run), "--layout", "split", "--size", "320x180"]) == 2
        assert "episodes.csv" in capsys.readouterr().err
    finally:
        (arm_run / "episodes.bak").rename(arm_run / "episodes.csv")


@pytest.mark.parametrize("bad", [["--speed", "0.5"], ["--speed", "nan"], ["--max-seconds", "0"]])
def test_bad_time_lapse_options_are_one_line_errors(arm_run, capsys, bad):
    assert main(["render", str(arm_run), "--episodes", "all", *bad]) == 2
    err = capsys.readouterr().err
    assert err.startswith("minarm render: error:") and err.count("\n") == 1
