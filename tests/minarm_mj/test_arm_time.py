"""`--cost arm-time`: move times measured on the simulated arm, and slip on the arm."""

import numpy as np
import pytest

from learning.board import CONFIG_A_SPEC, Board, State
from learning.task import Task
from minarm_mj.arm_env import ArmEnv
from minarm_mj.arm_time import arm_time_cost, move_times
from minarm_mj.scene import BoardLayout, build_scene

A = Board.from_spec(CONFIG_A_SPEC)


@pytest.fixture(scope="module")
def times() -> np.ndarray:
    return move_times(build_scene(BoardLayout(4, 2)))


def test_table_is_the_time_the_arm_env_spends_on_each_move(times: np.ndarray) -> None:
    env = ArmEnv(A)
    for i, j in ((6, 7), (7, 0), (0, 5), (3, 2)):
        env.reset(State(i, 0))
        env.step(i)  # press i first, as after any move onto i
        before = env.sim_time
        env.step(j)
        assert env.sim_time - before == pytest.approx(times[i, j], abs=1e-9)
    off = ~np.eye(8, dtype=bool)
    assert np.all(np.diag(times) == 0) and np.all((times[off] > 0.5) & (times[off] < 3.0))


def test_scaled_table_has_eq9_mean_and_keeps_the_order_of_times(times: np.ndarray) -> None:
    cost = arm_time_cost(build_scene(BoardLayout(4, 2)))
    off = ~np.eye(8, dtype=bool)
    assert cost[off].mean() == pytest.approx(A.sq_dist[off].mean())
    ratio = cost[off] / times[off]
    assert np.allclose(ratio, ratio[0])


def test_slip_perturbs_the_commanded_target_like_the_logic_board() -> None:
    task = Task.make(A, slip=0.5)
    env = ArmEnv(A, task=task, seed=3)
    sent_off = 0
    for step in range(16):
        env.reset(State(6, A.black))
        action = (7, 4)[step % 2]
        state, reward, _ = env.step(action)
        move = env.last_move
        assert move is not None and move.touched == move.commanded == state.position
        if move.commanded != action:
            sent_off += 1
            assert move.commanded in task.neighbours[action]
        black = A.black >> state.position & 1
        assert reward == (-A.sq_dist[6, state.position] if black else -env.v_b)
    assert 2 <= sent_off <= 14  # P(outside) < 0.5 % for 16 draws at p = 0.5


def test_gymnasium_arm_env_on_arm_time_costs_with_slip(times: np.ndarray) -> None:
    import gymnasium as gym

    env = gym.make("minarm/ArmCheckerboard-v0", cost="arm-time", slip=0.25)
    core = env.unwrapped.core
    assert core.task.cost_source == "arm-time" and core.task.slip == 0.25
    off = ~np.eye(8, dtype=bool)
    ratio = core.task.cost[off] / times[off]
    assert np.allclose(ratio, ratio[0])  # the same move times, scaled to eq. 9's mean
    env.reset(seed=1)
    _, reward, *_ = env.step(7)
    landed = core.state.position
    assert reward == (-core.task.cost[6, landed] if A.black >> landed & 1 else -core.v_b)
    with pytest.raises(ValueError, match="not both"):
        gym.make("minarm/ArmCheckerboard-v0", cost="arm-time", cost_table=np.ones((8, 8)))
