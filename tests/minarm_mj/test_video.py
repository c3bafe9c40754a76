"""`minarm render`: the MP4 decodes, has the expected frames, and touched cells turn white."""

import json
import subprocess

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from learning.board import CONFIG_A_SPEC, Board
from minarm_mj.cli import main
from minarm_mj.overlay import draw_text_block
from minarm_mj.scene import CAMERA, build_scene
from minarm_mj.video import HOLD_END, HOLD_START
from tests.minarm_mj.helpers import cell_luma

W, H, FPS = 320, 240, 10


@pytest.fixture
def run(arm_run):
    return arm_run


def render(capsys, run, *args):
    code = main(["render", str(run), "--size", f"{W}x{H}", "--fps", str(FPS), *args, "--json"])
    assert code == 0
    return json.loads(capsys.readouterr().out)


def test_greedy_video_shows_black_cells_turning_white(run, capsys):
    doc = render(capsys, run)
    frames = iio.imread(doc["video"])
    assert frames.shape == (doc["frames"], H, W, 3)
    expected = FPS * (HOLD_START + HOLD_END + doc["arm_s"])
    assert abs(doc["frames"] - expected) <= 2
    assert doc["episodes"][0]["touched"] == [7, 4, 3, 0] and doc["moves_off_target"] == 0
    scene = build_scene()
    first, last = cell_luma(frames[0], scene, CAMERA), cell_luma(frames[-1], scene, CAMERA)
    black = Board.from_spec(CONFIG_A_SPEC).black_cells()
    for cell in range(8):
        if cell in black:  # black at the start, white once touched
            assert first[cell] < 80 < 150 < last[cell], (cell, first[cell], last[cell])
        else:
            assert first[cell] > 150 and last[cell] > 150, cell
    still = iio.imread(doc["png"])
    assert still.shape == (H, W, 3)
    assert np.abs(still.astype(int) - frames[-1]).mean() < 8  # the last frame (after coding)


def test_video_is_h264_yuv420p(run, capsys):
    doc = render(capsys, run, "--out", str(run / "codec.mp4"))
    probe = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", doc["video"]],
        capture_output=True,
        text=True,
    )
    stream = next(line for line in probe.stderr.splitlines() if "Video:" in line)
    assert "h264" in stream and "yuv420p" in stream and f"{W}x{H}" in stream, stream
    assert not list(run.glob(".codec.*"))  # no temporary file left behind


def test_recorded_episodes_replay_as_trained(run, capsys):
    doc = render(capsys, run, "--episodes", "first,last", "--out", str(run / "e.mp4"))
    assert [e["title"] for e in doc["episodes"]] == ["EPISODE 0 OF 6", "EPISODE 5 OF 6"]
    assert doc["replays_differing_from_training"] == 0
    assert len(iio.imread(run / "e.mp4")) == doc["frames"]


def test_bad_render_options_are_one_line_errors(run, capsys):
    for args in (["--size", "12"], ["--episodes", "greedy,sideways"], ["--episodes", "99"]):
        assert main(["render", str(run), *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("minarm render: error:") and err.count("\n") == 1


def test_a_folder_that_is_not_a_run_is_a_one_line_error(run, tmp_path, capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    config = json.loads((run / "config.json").read_text())
    for folder, start in ((tmp_path, None), (tmp_path / "missing", None), (broken, 5)):
        if start is not None:
            (folder / "config.json").write_text(json.dumps({**config, "start": start}))
        assert main(["render", str(folder)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("minarm render: error:") and err.count("\n") == 1, err
        assert "not a run folder" in err or "start must be null" in err, err


def test_overlay_text_draws_into_the_frame():
    image = np.zeros((40, 200, 3), dtype=np.uint8)
    draw_text_block(image, ["EPISODE 3", "n_s 1.00"], x=2, y=2, scale=1)
    assert image.max() == 255 and (image == 255).all(axis=2).sum() > 40
