"""Every learner on config A, the factored model, agent storage and the Q table."""

import random

import numpy as np
import pytest

from learning.agents import AGENTS, AgentStateError, make_agent
from learning.agents.base import QTable, trace_bound
from learning.agents.factored import FactoredAgent
from learning.agents.predictive import PredictiveAgent
from learning.agents.sarsa_lambda import SarsaLambdaAgent
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, BoardSpecError, State
from learning.environment import LogicBoard
from learning.training import Trainer, fraction_optimal, greedy_path, optimal_at

BOARD = Board.from_spec(CONFIG_A_SPEC)
START = BOARD.reset(BOARD.index(*CONFIG_A_START))
# Per learner on config A (seed 0): real actions run, and the real action by which the
# greedy path must first be optimal, set well under the run's length so the bound can fail
# (30 seeds measured the worst first-optimal at: sarsa 413, sarsa_lambda 1807 (seed 0: 649),
# q_learning 398, dyna_q 559, predictive 518, factored 16, structure 8). Tabular learners
# need ~400 pairs tried.
BUDGET = {
    "sarsa": (2000, 600),
    "sarsa_lambda": (2000, 1000),
    "q_learning": (1000, 600),
    "dyna_q": (1500, 800),
    "predictive": (1000, 700),
    "factored": (60, 20),
    "structure": (60, 12),
}
HOLDS = ("q_learning", "dyna_q", "predictive", "factored", "structure")  # on-policy SARSA wavers


def train(name: str, actions: int, seed: int = 0, **params: object) -> Trainer:
    agent = make_agent(name, BOARD, seed, **params)
    trainer = Trainer(LogicBoard(BOARD), agent, start=START, seed=seed, check_start=START)
    trainer.run(actions)
    return trainer


def test_budget_lists_every_agent() -> None:
    assert set(BUDGET) == set(AGENTS)


@pytest.mark.parametrize("name", sorted(BUDGET))
def test_learner_finds_config_a_optimum(name: str) -> None:
    actions, limit = BUDGET[name]
    trainer = train(name, actions)
    assert trainer.first_optimal is not None and trainer.first_optimal <= limit, trainer.loop.flips
    if name in HOLDS:
        assert optimal_at(trainer.loop.flips, actions), trainer.loop.flips


def test_factored_model_matches_observed_transitions() -> None:
    agent = make_agent("factored", BOARD, 0)
    assert isinstance(agent, FactoredAgent)
    env = LogicBoard(BOARD)
    seen: list[tuple[State, int, float, State]] = []
    rng = random.Random(1)
    for _ in range(30):  # random actions: the model must learn from any transitions
        s = env.reset(START)
        done = False
        while not done:
            a = rng.randrange(BOARD.n_cells)
            s_next, r, done = env.step(a)
            agent.observe(s, a, r, s_next, done)
            seen.append((s, a, r, s_next))
            s = s_next
    for s, a, r, s_next in seen:
        assert agent.predict(s, a) == (s_next, r)
    # One step of a kind teaches that kind everywhere: a black (|dx|, |dy|) = (1, 0) step
    # seen once predicts all the others, before any of them is tried.
    fresh = make_agent("factored", BOARD, 0)
    assert isinstance(fresh, FactoredAgent)
    fresh.observe(START, 7, -1.0, State(7, START.black & ~(1 << 7)), False)
    other = State(0, 0b10)
    assert fresh.predict(other, 1) == (State(1, 0), -1.0)


def test_factored_learns_costs_rather_than_assuming_them() -> None:
    """A back end that charges differently is learned as it is (no formula inside): every
    cost key the model has seen holds twice eq. 9's cost, and the optimum (the same path,
    at twice the cost) is still found."""

    class Doubled(LogicBoard):
        def step(self, action: int) -> tuple[State, float, bool]:
            s, r, done = super().step(action)
            return s, 2 * r, done

    agent = make_agent("factored", BOARD, 0)
    assert isinstance(agent, FactoredAgent)
    env = Doubled(BOARD)
    trainer = Trainer(env, agent, start=START, seed=0)
    trainer.run(40)
    seen = np.flatnonzero(agent.cost_count)
    assert len(seen) >= 8  # black and white keys, several displacements
    n = BOARD.n_cells
    for i in range(n):
        for j in range(n):
            for black in (0, 1):
                key = (agent.key_black if black else agent.key_white)[i, j]
                if agent.cost_count[key]:
                    truth = BOARD.sq_dist[i, j] if black else env.v_b
                    assert agent.cost_estimate()[key] == 2 * truth, (i, j, black)
    # doubling every cost keeps the optimal path: scored on eq. 9 it returns -7
    assert greedy_path(agent, BOARD, START, env.v_b).ret == -7.0


def test_factored_scoring_greedy_paths_does_not_change_its_training() -> None:
    """The greedy action is a function of model and state: protocol (b)'s scoring of all
    1016 start states between real actions must leave the run exactly as it was."""
    board = Board(4, 2)

    def episodes(score: bool) -> list[tuple[int, int, int, float]]:
        agent = make_agent("factored", board, 2)
        records: list = []
        trainer = Trainer(LogicBoard(board), agent, start=None, seed=2, on_episode=[records.append])
        for k in range(1, 41):
            trainer.run(k)
            if score:
                fraction_optimal(agent, board, trainer.v_b)
        return [(r.start_position, r.start_black, r.steps, r.ret) for r in records if r.complete]

    assert episodes(score=True) == episodes(score=False)


def test_factored_spends_a_real_action_on_an_untried_step_only_when_its_plan_tries_none() -> None:
    board = Board(4, 2)
    agent = make_agent("factored", board, 0)
    assert isinstance(agent, FactoredAgent)
    env = LogicBoard(board)
    rng = random.Random(0)
    for _ in range(400):  # random steps from random states: every kind of step seen
        s = env.reset(State(rng.randrange(8), rng.randrange(1, 256)))
        a = rng.randrange(8)
        s_next, r, done = env.step(a)
        agent.observe(s, a, r, s_next, done)
    arrays = agent.state_arrays()
    untried = [int(agent.key_white[0, 4]), int(agent.key_white[0, 6])]  # 2 and 3 rows down
    assert all(arrays["cost_count"][untried] > 0)
    arrays["cost_count"][untried] = 0
    arrays["cost_sum"][untried] = 0.0
    agent.load_arrays(arrays)
    # The plan uses an untried hop later ((0,0) -> (3,0) white, free on the model), and an
    # untried step is at hand ((0,1) -> (2,1)): the plan already learns, so no detour.
    busy = State(1, 0b10000001)
    assert agent.greedy_action(busy) == 0 and agent.act(busy) == 0
    lone = State(0, 1 << 1)  # only (0,1) black: the plan steps there and tries nothing new
    assert agent.act(lone, greedy=True) == agent.greedy_action(lone) == 1
    for untried_step in (4, 6):  # the untried kinds available here, one real action each
        assert agent.act(lone) == untried_step
        env.reset(lone)
        s_next, r, done = env.step(untried_step)
        agent.observe(lone, untried_step, r, s_next, done)
    assert agent.act(lone) == 1  # nothing left to try: back to the plan


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_state_arrays_round_trip_continues_identically(name: str) -> None:
    a = make_agent(name, BOARD, 3)
    trainer = Trainer(LogicBoard(BOARD), a, start=START, seed=3)
    trainer.run(150)
    b = make_agent(name, BOARD, 3)
    b.load_arrays({k: v.copy() for k, v in a.state_arrays().items()})
    for s in [START, State(0, 0b10011000), State(3, 0b10010001)]:
        assert a.greedy_action(s) == b.greedy_action(s)
    loop_b = type(trainer.loop).from_arrays(trainer.loop.to_arrays())
    Trainer(LogicBoard(BOARD), b, start=START, loop=loop_b).run(300)
    trainer.run(300)
    assert a.greedy_action(START) == b.greedy_action(START)
    for key, value in a.state_arrays().items():
        np.testing.assert_array_equal(value, b.state_arrays()[key], err_msg=key)


def test_sparse_tables_on_large_boards() -> None:
    board = Board(5, 5)
    rng = random.Random(0)
    mask = sum(1 << c for c in rng.sample(range(1, 25), 10))
    start = State(0, mask)
    for name in ("sarsa", "predictive"):
        agent = make_agent(name, board, 0)
        Trainer(LogicBoard(board), agent, start=start).run(300)
        assert not agent.q.dense and 0 < len(agent.q.rows) <= 301  # type: ignore[attr-defined]
    with pytest.raises(BoardSpecError, match="dense Q table"):
        make_agent("sarsa", board, 0, table="dense")


def test_sarsa_lambda_trace_stays_pruned() -> None:
    agent = make_agent("sarsa_lambda", BOARD, 0, lam=0.5, eps_trace=0.01)
    assert isinstance(agent, SarsaLambdaAgent)
    env = LogicBoard(BOARD)
    longest = 0
    for _ in range(200):
        s = env.reset(START)
        agent.begin_episode(s)
        done = False
        while not done:
            a = agent.act(s)
            s_next, r, done = env.step(a)
            agent.observe(s, a, r, s_next, done)
            longest = max(longest, len(agent.trace))
            assert all(e >= 0.01 for e in agent.trace.values())
            s = s_next
    assert 1 < longest <= int(trace_bound(0.5, 0.01)) + 1


@pytest.mark.parametrize("kind", ["dense", "sparse"])
def test_q_table_greedy_cache_matches_argmax(kind: str) -> None:
    board = Board(2, 2)
    table = QTable(board, 0, 0.01, kind)
    rng = random.Random(0)
    version = table.version
    for _ in range(3000):
        s, a = rng.randrange(board.n_states), rng.randrange(4)
        before = table.best(s)
        table.update(s, a, rng.uniform(-1, 1))
        assert table.best(s) == int(table.row(s).argmax())
        if table.best(s) != before:
            assert table.version > version
        version = table.version


def test_unknown_parameter_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown parameter"):
        make_agent("sarsa", BOARD, 0, lamda=0.3)


@pytest.mark.parametrize(
    ("name", "pair_key"), [("dyna_q", "model_pairs"), ("predictive", "model_sa")]
)
def test_stored_transition_model_off_the_board_is_refused(name: str, pair_key: str) -> None:
    agent = make_agent(name, BOARD, 0)
    Trainer(LogicBoard(BOARD), agent, start=START).run(20)
    for key, bad in (("model_next", BOARD.n_states), (pair_key, -1)):
        arrays = {k: v.copy() for k, v in agent.state_arrays().items()}
        arrays[key].flat[0] = bad
        with pytest.raises(AgentStateError, match="off the board"):
            make_agent(name, BOARD, 0).load_arrays(arrays)


def test_stored_trace_off_the_board_is_refused() -> None:
    agent = make_agent("sarsa_lambda", BOARD, 0)
    env = LogicBoard(BOARD)
    s = env.reset(START)
    agent.begin_episode(s)
    a = agent.act(s)
    s_next, r, done = env.step(a)
    agent.observe(s, a, r, s_next, done)
    arrays = {k: v.copy() for k, v in agent.state_arrays().items()}
    assert len(arrays["trace_pairs"]) == 1
    arrays["trace_pairs"][0, 1] = BOARD.n_cells
    with pytest.raises(AgentStateError, match="off the board"):
        make_agent("sarsa_lambda", BOARD, 0).load_arrays(arrays)


def test_predictive_sarsa_reading_runs_on_policy_trials_in_the_model() -> None:
    """One simulated episode x -a-> y -b-> end is exactly two SARSA(lambda) updates."""
    board = Board.from_spec("BB")
    agent = make_agent(
        "predictive", board, 0, virtual_update="sarsa", virtual_episodes=1, epsilon=0.0
    )
    assert isinstance(agent, PredictiveAgent)
    x, y = agent.index(State(0, 0b10)), agent.index(State(1, 0b10))
    end = agent.index(State(0, 0b00))
    agent.model = {x: {1: (y, -3.0, False)}, y: {0: (end, -2.0, True)}}
    q = agent.q.q  # type: ignore[attr-defined]
    q_xa, q_yb = q[x, 1], q[y, 0]
    agent.simulate_trials(x)
    alpha, lam = agent.alpha, agent.lam
    d1 = -3.0 + q_yb - q_xa
    d2 = -2.0 - q_yb
    assert q[y, 0] == pytest.approx(q_yb + alpha * d2)
    assert q[x, 1] == pytest.approx(q_xa + alpha * d1 + alpha * d2 * lam)
    assert agent.virtual_steps == 2


def test_predictive_virtual_update_is_checked_and_stored() -> None:
    with pytest.raises(ValueError, match="virtual_update must be one of max, sarsa"):
        make_agent("predictive", BOARD, 0, virtual_update="tree")
    a = make_agent("predictive", BOARD, 3, virtual_update="sarsa")
    trainer = Trainer(LogicBoard(BOARD), a, start=START, seed=3)
    trainer.run(150)
    assert a.virtual_steps > 150  # type: ignore[attr-defined]
    b = make_agent("predictive", BOARD, 3, virtual_update="sarsa")
    b.load_arrays({k: v.copy() for k, v in a.state_arrays().items()})
    loop_b = type(trainer.loop).from_arrays(trainer.loop.to_arrays())
    Trainer(LogicBoard(BOARD), b, start=START, loop=loop_b).run(300)
    trainer.run(300)
    for key, value in a.state_arrays().items():
        np.testing.assert_array_equal(value, b.state_arrays()[key], err_msg=key)


def test_a_sparse_table_keeps_its_rows_as_it_grows_and_round_trips() -> None:
    """Rows live in one array that doubles when full: updates before and after a growth
    land in what arrays() stores, in the order the states were met, and load gives the
    same table back (a state stored twice is refused)."""
    from learning.agents import AgentStateError
    from learning.agents.base import SPARSE_START_ROWS

    board = Board(5, 5)
    table = QTable(board, 0, 0.01, "sparse")
    rng = random.Random(1)
    met: list[int] = []
    for _ in range(5 * SPARSE_START_ROWS):
        s = rng.randrange(board.n_states)
        if s not in met:
            met.append(s)
        table.update(s, rng.randrange(25), rng.uniform(-1, 1))
        old = met[rng.randrange(len(met))]
        table.update(old, rng.randrange(25), rng.uniform(-1, 1))
    arrays = table.arrays()
    assert arrays["q_keys"].tolist() == met
    for s, values in zip(met, arrays["q_values"], strict=True):
        np.testing.assert_array_equal(values, table.row(s))
        assert table.best(s) == int(values.argmax())
    again = QTable(board, 0, 0.01, "sparse")
    again.load(arrays, board.n_states)
    for key, value in again.arrays().items():
        np.testing.assert_array_equal(value, arrays[key], err_msg=key)
    again.update(met[0], 3, 0.5)  # a loaded table's rows are its own
    assert again.row(met[0])[3] == arrays["q_values"][0, 3] + 0.5
    twice = {"q_keys": arrays["q_keys"][[0, 0]], "q_values": arrays["q_values"][:2]}
    with pytest.raises(AgentStateError, match="twice"):
        again.load(twice, board.n_states)
