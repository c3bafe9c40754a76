"""ArmEnv: transitions from what the arm touched; the Gymnasium wrapper."""

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from learning.board import CONFIG_A_SPEC, Board, State
from learning.environment import Environment, LogicBoard
from learning.gym_env import CheckerboardEnv
from minarm_mj.arm_env import ENV_ID, ArmCheckerboardEnv, ArmEnv
from minarm_mj.scene import build_scene
from tests.minarm_mj.helpers import angles_for

A = Board.from_spec(CONFIG_A_SPEC)


def test_arm_env_follows_the_logic_board_when_every_touch_hits():
    arm, logic = ArmEnv(A), LogicBoard(A)
    assert isinstance(arm, Environment)
    start = A.reset(6)
    arm.reset(start), logic.reset(start)
    for action in (7, 5, 4, 3, 0):
        assert arm.step(action) == logic.step(action)
        assert arm.last_move is not None and arm.last_move.hit
    assert arm.sim_time > 5.0


def test_wrong_cell_and_miss_are_what_the_state_reports():
    """A miscalibrated cell table: 'cell 3' is pressed on cell 1, 'cell 5' off the board."""
    scene = build_scene()
    table = scene.cell_table
    hover, touch = table.hover.copy(), table.touch.copy()
    hover[3], touch[3] = table.hover[1], table.touch[1]
    hover[5], touch[5] = angles_for(scene, (0.2, -0.09), 5)
    scene.cell_table = dataclasses.replace(table, hover=hover, touch=touch)
    env = ArmEnv(A, scene=scene)
    start = State(6, A.black)  # black: 0, 3, 4, 7
    env.reset(start)
    s, r, done = env.step(3)  # lands on cell 1 (white): -v_b, cell 3 stays black
    assert s == State(1, A.black) and r == -env.v_b and not done
    assert env.last_move.touched == 1 and env.last_move.commanded == 3
    s, r, done = env.step(5)  # a miss: nothing changes, the move costs -v_b
    assert s == State(1, A.black) and r == -env.v_b and not done
    assert env.last_move.touched is None
    s, r, _ = env.step(0)  # from cell 1 to black cell 0: one column
    assert s == State(0, A.black & ~1) and r == -1.0


def test_gymnasium_env_passes_check_env_and_renders():
    env = gym.make(ENV_ID, render_mode="rgb_array", width=160, height=120)
    base = env.unwrapped
    assert isinstance(base, ArmCheckerboardEnv) and isinstance(base, CheckerboardEnv)
    check_env(base, skip_render_check=False)
    assert base.observation_space == CheckerboardEnv(CONFIG_A_SPEC, "3,0").observation_space
    obs, info = env.reset(seed=0)
    assert obs["position"] == 6 and info["state_index"] == A.state_index(A.reset(6))
    total, done = 0.0, False
    for a in (7, 4, 3, 0):
        obs, r, done, truncated, info = env.step(a)
        total += r
    assert done and not truncated and total == -7.0 and info["n_s"] == 1.0
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.close()
