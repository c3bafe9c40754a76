"""CheckerboardEnv: Gymnasium API, registration, env checker; the lean logic back end."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import learning  # noqa: F401  (registers the environment)
from learning.board import BoardSpecError, State
from learning.gym_env import ENV_ID, CheckerboardEnv


def test_make_and_check_fixed_start() -> None:
    env = gym.make(ENV_ID, board="BW/WB/BW/WB", start=(3, 0))
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["position"] == 6 and obs["board"].tolist() == [1, 0, 0, 1, 1, 0, 0, 1]
    total, done = 0.0, False
    for a in (7, 4, 3, 0):
        obs, r, done, truncated, info = env.step(a)
        total += r
    assert done and not truncated and total == -7.0
    assert info["n_s"] == 1.0 and info["l_t"] == pytest.approx(3 * np.sqrt(2) / 4)


def test_random_starts_are_valid_and_seeded() -> None:
    env = CheckerboardEnv(random_starts=True, rows=4, cols=2)
    check_env(env, skip_render_check=True)
    starts = []
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        p, bits = int(obs["position"]), obs["board"]
        assert bits.any() and bits[p] == 0
        starts.append(info["state_index"])
    again = [
        CheckerboardEnv(random_starts=True, rows=4, cols=2).reset(seed=s)[1]["state_index"]
        for s in range(20)
    ]
    assert starts == again and len(set(starts)) > 10


def test_reset_options_and_bad_input() -> None:
    env = CheckerboardEnv("BW/WB/BW/WB", "3,0")
    _, info = env.reset(options={"state": (0, 0b10)})
    assert env.geometry.state_from_index(info["state_index"]) == State(0, 0b10)
    for bad in ((-1, 0b10), (8, 0b10), (0, 1 << 8), (0, -1)):
        with pytest.raises(ValueError, match=r"the position must be a cell 0\.\.7"):
            env.reset(options={"state": bad})
    with pytest.raises(ValueError):
        env.step(8)
    with pytest.raises(BoardSpecError):
        CheckerboardEnv("WW/WW", "0,0")
    with pytest.raises(BoardSpecError):
        CheckerboardEnv("BW", "2,0")
