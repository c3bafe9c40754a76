"""`minarm view`: a real viewer window on a virtual X screen plays the greedy sequence, and
without a display the command says so in one line."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from minarm_mj import cameras
from minarm_mj.cli import main
from minarm_mj.scene import build_scene
from tests.minarm_mj.helpers import project
from tests.minarm_mj.test_marks import looks_like
from tests.minarm_mj.tools import VirtualScreen

GREEDY = [7, 4, 3, 0]


@pytest.fixture(scope="module")
def screen(tmp_path_factory):
    screen = VirtualScreen(tmp_path_factory.mktemp("xvfb"))
    yield screen
    screen.close()


def test_view_without_a_display_is_a_one_line_error(arm_run, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(arm_run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("minarm view: error: needs a display") and err.count("\n") == 1


def test_view_on_a_display_it_cannot_reach_is_a_one_line_error(arm_run, capsys, monkeypatch):
    monkeypatch.setenv("DISPLAY", ":9999")  # no such X server
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(arm_run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("minarm view: error: cannot open a window") and err.count("\n") == 1


def test_view_plays_the_greedy_sequence_in_a_window(arm_run, screen):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["DISPLAY"] = screen.display
    argv = [sys.executable, "-m", "minarm_mj.cli", "view", str(arm_run), "--speed", "4"]
    proc = subprocess.Popen(
        [*argv, "--hold", "4", "--json"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stderr.readline()  # printed once the whole sequence has played
        assert "played 1 clip" in line, line + proc.stderr.read()
        time.sleep(1.0)  # the viewer draws the last state
        shot = screen.screenshot()
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert json.loads(out)["episodes"][0]["touched"] == GREEDY
    # the window: the part of the (black) root window that is drawn on
    lit = (
        np.flatnonzero(shot.max(axis=2).max(axis=0) > 8),
        np.flatnonzero(shot.max(axis=2).max(axis=1) > 8),
    )
    assert lit[0].min() == 0 and lit[1].min() == 0, "window not at the top left"
    window = shot[: lit[1].max() + 1, : lit[0].max() + 1]
    height, width = window.shape[:2]
    assert width * height > 0.3 * shot.shape[0] * shot.shape[1]
    # the board, as the arm camera sees it: the path's badges, the start, untouched white
    scene = build_scene()
    u, v = project(scene, cameras.ARM, scene.cell_centres, width, height)
    ring = scene.cell_centres + np.array([0.14, 0.0, 0.0]) * scene.layout.pitch
    ru, rv = project(scene, cameras.ARM, ring, width, height)
    for cell in range(8):
        if cell in GREEDY:
            assert looks_like(window[rv[cell], ru[cell]], (0.95, 0.38, 0.0)), cell
        elif cell == 6:
            assert looks_like(window[v[cell], u[cell]], (0.1, 0.55, 0.25)), cell
        else:
            assert window[v[cell], u[cell]].min() > 150, cell
    # the arm: the middle of the upper arm at the final pose is a light grey link
    scene.data.qpos[scene.kin.qpos_adr] = scene.cell_table.touch[GREEDY[-1]]
    anchors = scene.kin.joint_anchors(scene.data.qpos[scene.kin.qpos_adr])
    au, av = project(scene, cameras.ARM, (anchors[2] + anchors[3]) / 2, width, height)
    link = window[av[0], au[0]].astype(int)
    assert link.min() > 120 and link.max() - link.min() < 40, link
