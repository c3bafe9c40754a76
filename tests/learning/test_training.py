"""The training loop: counting, cut episodes, optimality record, protocol (b)."""

from learning.agents import make_agent
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, valid_start_states
from learning.environment import LogicBoard
from learning.training import (
    EpisodeRecord,
    LoopState,
    Trainer,
    first_stable,
    fraction_optimal,
    greedy_path,
    optimal_at,
)

BOARD = Board.from_spec(CONFIG_A_SPEC)
START = BOARD.reset(BOARD.index(*CONFIG_A_START))


class CountingBoard(LogicBoard):
    calls = 0

    def step(self, action: int):  # type: ignore[no-untyped-def]
        self.calls += 1
        return super().step(action)


def test_real_actions_are_env_steps_and_the_last_episode_is_cut() -> None:
    env = CountingBoard(BOARD)
    records: list[EpisodeRecord] = []
    agent = make_agent("predictive", BOARD, 0)  # thousands of virtual steps, none counted
    trainer = Trainer(env, agent, start=START, on_episode=[records.append])
    loop = trainer.run(137)
    assert env.calls == loop.real_actions == 137
    assert agent.virtual_steps > 137  # type: ignore[attr-defined]
    assert sum(r.steps for r in records) == 137
    assert [r.complete for r in records].count(False) <= 1
    complete = [r for r in records if r.complete]
    assert len(complete) == loop.episodes
    assert all(r.n_s >= 1 for r in complete)
    if not records[-1].complete:
        assert records[-1].real_actions == 137 and loop.state is not None


def test_flip_record_and_first_optimal() -> None:
    trainer = Trainer(
        LogicBoard(BOARD), make_agent("factored", BOARD, 0), start=START, check_start=START
    )
    trainer.run(60)
    first = trainer.first_optimal
    assert first is not None and first <= 20
    assert optimal_at(trainer.loop.flips, 60) and not optimal_at(trainer.loop.flips, first - 1)
    path = greedy_path(trainer.agent, BOARD, START, 10.0)
    assert path.done and path.ret == -7.0 and path.cells == (7, 4, 3, 0)


def test_first_stable() -> None:
    assert first_stable([10, 20, 100], 50, 1000) == 100
    assert first_stable([10, 200], 50, 1000) == 10
    assert first_stable([900], 500, 1000) is None
    assert first_stable([], 5, 10) is None


def test_greedy_path_of_a_looping_policy_is_not_done() -> None:
    agent = make_agent("sarsa", BOARD, 0)
    agent.q.q[:] = 0.0  # type: ignore[attr-defined]
    agent.q.q[:, 1] = 1.0  # type: ignore[attr-defined]  # always go to white (0, 1)
    agent.q.greedy = agent.q.q.argmax(axis=1).tolist()  # type: ignore[attr-defined]
    path = greedy_path(agent, BOARD, START, 10.0)
    assert not path.done and len(path.cells) <= 4 * BOARD.n_cells


def test_random_starts_fraction_optimal() -> None:
    board = Board(4, 2)
    agent = make_agent("factored", board, 0)
    trainer = Trainer(LogicBoard(board), agent, start=None, seed=0)
    untrained = fraction_optimal(agent, board, 10.0)
    trainer.run(60)
    assert len(valid_start_states(board)) == 1016
    assert untrained < 0.5 and fraction_optimal(agent, board, 10.0) == 1.0


def test_loop_state_round_trip() -> None:
    trainer = Trainer(LogicBoard(BOARD), make_agent("sarsa", BOARD, 0), start=None, seed=5)
    loop = trainer.run(33)
    again = LoopState.from_arrays(loop.to_arrays())
    assert again.to_arrays().keys() == loop.to_arrays().keys()
    for key, value in loop.to_arrays().items():
        assert (value == again.to_arrays()[key]).all(), key
    assert again.rng.random() == loop.rng.random()


class LandsOnStartBoard(LogicBoard):
    """An arm that, on its first move of an episode, presses the cell next to the one it was
    sent to (cell index + 1): the metrics must follow the pointer, not the commands."""

    def reset(self, state):  # type: ignore[no-untyped-def]
        self.first = True
        return super().reset(state)

    def step(self, action: int):  # type: ignore[no-untyped-def]
        if self.first:
            self.first = False
            action = (action + 1) % self.board.n_cells
        return super().step(action)


def test_episode_metrics_follow_the_cells_the_pointer_landed_on() -> None:
    from learning.metrics import episode_metrics

    env = LandsOnStartBoard(BOARD)
    records: list[EpisodeRecord] = []
    landed: list[int] = []
    agent = make_agent("sarsa", BOARD, 0)
    trainer = Trainer(
        env,
        agent,
        start=START,
        on_episode=[records.append],
        on_action=[lambda t: landed.append(env.state.position)],
    )
    trainer.run(60)
    done = [r for r in records if r.complete]
    assert done
    first = done[0]
    cells = landed[: first.steps]
    assert (first.n_s, first.l_t) == episode_metrics(BOARD, START, cells)


class Oracle:
    """An agent that acts by a value-iteration policy (for scoring tests)."""

    version = 0

    def __init__(self, board: Board, policy) -> None:  # type: ignore[no-untyped-def]
        self.board, self.policy = board, policy

    def greedy_action(self, state):  # type: ignore[no-untyped-def]
        return int(self.policy[self.board.state_index(state)])


def test_slipping_task_is_scored_by_the_greedy_policy_s_expected_return() -> None:
    """On slip 0.05 the stochastic optimum scores every start state optimal; the policy
    that is optimal when moves land where sent is not optimal everywhere any more."""
    from learning.task import Task
    from learning.value_iteration import value_iteration

    board = Board(4, 2)
    task = Task.make(board, slip=0.05)
    stochastic = Oracle(board, value_iteration(board, task=task).policy)
    deterministic = Oracle(board, value_iteration(board).policy)
    assert fraction_optimal(stochastic, board, task.v_b, task) == 1.0  # type: ignore[arg-type]
    share = fraction_optimal(deterministic, board, task.v_b, task)  # type: ignore[arg-type]
    assert 0.5 < share < 0.9  # 0.714 measured
    # and the trainer's check uses the same scoring
    env = LogicBoard(BOARD, task=Task.make(BOARD, slip=0.05))
    trainer = Trainer(env, stochastic, start=START, check_start=START)  # type: ignore[arg-type]
    assert trainer.optimal_now and trainer.optimum < -7.0  # slips cost something


def test_all_start_states_of_a_slipping_task_come_from_one_solve(monkeypatch) -> None:
    """Protocol (b) on slip: one solve over the whole board holds every start state's
    optimum (a solve per black mask did the same work 2**(n-1) times over)."""
    import learning.training as training
    from learning.task import Task
    from learning.value_iteration import solve_subsets, value_iteration

    solves = []

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        solves.append(args[3])
        return solve_subsets(*args, **kwargs)

    monkeypatch.setattr(training, "solve_subsets", counted)
    board = Board(4, 2)
    task = Task.make(board, slip=0.05)
    oracle = Oracle(board, value_iteration(board, task=task).policy)
    assert fraction_optimal(oracle, board, task.v_b, task) == 1.0  # type: ignore[arg-type]
    assert len(solves) == 1
