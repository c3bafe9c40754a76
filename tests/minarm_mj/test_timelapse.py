"""Training as a time-lapse: --speed K plays moves K times faster (frames dropped), and `all`
samples episodes evenly to stay under --max-seconds, saying so in the caption."""

import json

import imageio.v3 as iio
import numpy as np
import pytest

from minarm_mj.cli import main
from minarm_mj.commands.render import sample_evenly
from minarm_mj.moves import read_moves
from minarm_mj.video import HOLD_END, HOLD_START

FPS = 10


def render(capsys, run, *args):
    argv = ["render", str(run), "--size", "160x90", "--fps", str(FPS), *args, "--json"]
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("speed", [1, 4])
def test_speed_k_makes_the_video_k_times_shorter(arm_run, capsys, speed):
    doc = render(capsys, arm_run, "--episodes", "first", "--speed", str(speed))
    holds = np.ceil(HOLD_START / speed * FPS) + np.ceil(HOLD_END / speed * FPS)
    expected = holds + doc["arm_s"] / speed * FPS
    assert abs(doc["frames"] - expected) <= 1 + len(doc["episodes"][0]["touched"])
    assert len(iio.imread(doc["video"])) == doc["frames"]
    assert doc["replays_differing_from_training"] == 0  # same physics, fewer frames


def test_all_defaults_to_a_time_lapse_of_every_episode_when_it_fits(arm_run, capsys):
    doc = render(capsys, arm_run, "--episodes", "all")
    table = read_moves(arm_run / "moves.csv")
    assert doc["speed"] == 8 and len(doc["episodes"]) == len(set(table.episode.tolist()))
    assert doc["banner"] == f"TIME-LAPSE 8X: ALL {len(doc['episodes'])} EPISODES"
    assert doc["video_s"] < doc["arm_s"] / 8 + len(doc["episodes"]) * 0.5  # holds shrink too


def test_all_samples_episodes_evenly_to_fit_max_seconds(arm_run, capsys):
    doc = render(capsys, arm_run, "--episodes", "all", "--max-seconds", "3")
    titles = [e["title"] for e in doc["episodes"]]
    assert doc["video_s"] <= 3.0
    n = int(titles[0].split(" OF ")[1])
    assert titles[0] == f"EPISODE 0 OF {n}" and titles[-1] == f"EPISODE {n - 1} OF {n}"
    assert 2 <= len(titles) < n
    assert doc["banner"] == f"TIME-LAPSE 8X: {len(titles)} OF {n} EPISODES, EVENLY SAMPLED"


def test_sample_evenly_keeps_the_most_episodes_that_fit():
    durations = [5.0] * 10 + [1.0] * 90
    for budget in (10.0, 37.0, 150.0, 1e9):
        chosen = sample_evenly(durations, budget)
        assert chosen[0] == 0 and chosen[-1] == 99 and chosen == sorted(set(chosen))
        total = sum(durations[i] for i in chosen)
        assert total <= budget or len(chosen) == 2
        gaps = np.diff(chosen)
        assert gaps.max() - gaps.min() <= 1  # evenly spread
        if len(chosen) < 100:  # one more episode would not fit
            k = len(chosen) + 1
            more = np.unique(np.round(np.linspace(0, 99, k)).astype(int))
            assert sum(durations[i] for i in more) > budget
    assert sample_evenly(durations, 1e9) == list(range(100))
