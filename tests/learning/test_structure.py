"""The structure-discovering learner: hypothesis selection, planning, slip, and results."""

from __future__ import annotations

import numpy as np
import pytest

from learning.agents import AgentStateError, make_agent
from learning.agents.structure import StructureAgent, cost_partitions
from learning.board import CONFIG_A_SPEC, CONFIG_A_START, Board, State
from learning.environment import LogicBoard
from learning.task import Task, random_cost_table
from learning.training import Trainer, fraction_optimal, optimal_at

BOARD = Board.from_spec(CONFIG_A_SPEC)
START = BOARD.reset(BOARD.index(*CONFIG_A_START))


def fresh(board: Board = BOARD) -> StructureAgent:
    agent = make_agent("structure", board, 0)
    assert isinstance(agent, StructureAgent)
    return agent


def see(agent: StructureAgent, state: State, sent: int, landed: int, cost: float) -> None:
    agent.observe(state, sent, -cost, State(landed, state.black & ~(1 << landed)), False)


def test_partitions_run_coarse_to_fine_and_end_with_one_class_per_move() -> None:
    names = [(name, k) for name, _, k in cost_partitions(Board(4, 2))]
    assert names == [
        ("constant", 1),
        ("squared_step", 7),
        ("abs_step", 8),
        ("landed_cell", 8),
        ("step", 21),
        ("move", 64),
    ]


def test_a_contradiction_moves_to_a_finer_hypothesis_on_that_very_action() -> None:
    agent = fresh(Board(4, 2))
    full = State(0, 0b11111110)
    see(agent, full, 1, 1, 1.0)  # (0,0) -> (0,1): one column
    assert agent.hypotheses()["cost_black"] == "constant"
    see(agent, State(0, 0b11111100), 4, 4, 4.0)  # two rows down
    assert agent.hypotheses()["cost_black"] == "squared_step"
    # one row down costs 3 where one column cost 1: squared step is contradicted
    see(agent, State(1, 0b11111000), 3, 3, 3.0)
    assert agent.hypotheses()["cost_black"] == "abs_step"
    # and abs_step generalises both at once: an untried column step and row step
    assert agent.predict(State(6, 0b10000000), 7) == [(7, 1.0, 1.0)]
    assert agent.predict(State(2, 0b00010000), 4) == [(4, 1.0, 3.0)]
    # unseen kinds of step are optimistic: free
    assert agent.predict(State(0, 0b10000000), 7) == [(7, 1.0, 0.0)]
    assert agent.hypotheses()["cost_white"] == "constant" and not agent.known[0].any()


def test_every_observation_is_kept_on_the_way_down() -> None:
    agent = fresh(Board(4, 2))
    see(agent, State(0, 0b11111110), 1, 1, 1.0)
    see(agent, State(2, 0b11110000), 4, 4, 5.0)  # d2 = 4
    see(agent, State(6, 0b10000000), 7, 7, 2.0)  # one column again, another cost: to "move"
    assert agent.hypotheses()["cost_black"] == "landed_cell"
    see(agent, State(3, 0b10000000), 7, 7, 9.0)  # landed cell 7 again, another cost
    assert agent.hypotheses()["cost_black"] == "move"
    for p, cell, cost in ((0, 1, 1.0), (2, 4, 5.0), (6, 7, 2.0), (3, 7, 9.0)):
        assert agent.estimate[1, p, cell] == cost and agent.known[1, p, cell]
    assert agent.known[1].sum() == 4


def test_transition_hypotheses_follow_the_landings() -> None:
    agent = fresh(Board(3, 3))
    s = State(0, 0b111111110)
    see(agent, s, 4, 4, 1.0)
    assert agent.hypotheses()["transitions"] == "lands_where_sent"
    for _ in range(8):
        see(agent, s, 4, 4, 1.0)
    see(agent, s, 4, 5, 1.0)  # a neighbour of the target: slips, with p = 1/10
    h = agent.hypotheses()
    assert h["transitions"] == "slips_to_neighbour" and h["slip"] == pytest.approx(0.1)
    row = agent.landing_model[4]
    assert row[4] == pytest.approx(0.9) and np.allclose(row[[1, 3, 5, 7]], 0.025)
    see(agent, s, 4, 8, 1.0)  # a diagonal cell: no 4-neighbour slip explains it
    assert agent.hypotheses()["transitions"] == "per_target"
    assert agent.landing_model[4, 8] > 0 and agent.landing_model[2, 2] == 1.0


def test_slip_rates_that_differ_by_target_are_told_apart_by_bic() -> None:
    agent = fresh(Board(3, 3))
    s = State(0, 0b111111110)
    for i in range(40):
        see(agent, s, 2, 2, 1.0)  # never slips
        see(agent, s, 4, 4 if i % 2 else (1, 3, 5, 7)[i // 2 % 4], 1.0)  # slips half the time
    h = agent.hypotheses()
    assert h["transitions"] == "slips_per_target" and h["slip"] == pytest.approx(0.25)
    assert agent.landing_model[2, 2] == 1.0 and agent.landing_model[4, 4] == pytest.approx(0.5)


def test_a_transition_that_breaks_the_recolouring_rule_is_refused() -> None:
    agent = fresh()
    with pytest.raises(ValueError, match="only the cell landed on may change"):
        agent.observe(START, 7, -1.0, State(7, START.black), False)  # 7 stayed black


def test_eq9_random_starts_all_start_states_optimal_within_40_real_actions() -> None:
    board = Board(4, 2)
    agent = fresh(board)
    trainer = Trainer(LogicBoard(board), agent, start=None, seed=0)
    trainer.run(40)
    assert agent.hypotheses()["cost_black"] == "squared_step"
    assert fraction_optimal(agent, board, trainer.v_b) == 1.0


def test_position_dependent_costs_are_learned_per_move() -> None:
    """A random table has no structure: the learner ends at one class per move and still
    gets every start state right well before a tabular learner could (~10^5 actions)."""
    board = Board(4, 2)
    task = Task.make(board, cost=random_cost_table(board, np.random.default_rng(5)))
    agent = fresh(board)
    trainer = Trainer(LogicBoard(board, task=task), agent, start=None, seed=5)
    trainer.run(300)
    assert agent.hypotheses()["cost_black"] == "move"
    assert fraction_optimal(agent, board, task.v_b, task) == 1.0
    seen = agent.count[1] > 0
    np.testing.assert_allclose(agent.estimate[1][seen], task.cost[seen], rtol=1e-12)


def test_costs_of_the_landed_cell_alone_are_found_as_such() -> None:
    board = Board(4, 2)
    per_cell = np.linspace(2.0, 9.0, 8)
    task = Task.make(board, cost=np.tile(per_cell, (8, 1)))
    agent = fresh(board)
    trainer = Trainer(LogicBoard(board, task=task), agent, start=None, seed=1)
    trainer.run(60)
    assert agent.hypotheses()["cost_black"] == "landed_cell"
    assert fraction_optimal(agent, board, task.v_b, task) == 1.0
    assert agent.count[1].sum() < 60  # far fewer black moves seen than the 56 pairs


def test_slipping_moves_config_a_stochastic_optimum_within_150() -> None:
    task = Task.make(BOARD, slip=0.05)
    agent = fresh()
    trainer = Trainer(
        LogicBoard(BOARD, task=task, seed=0), agent, start=START, seed=0, check_start=START
    )
    trainer.run(200)
    assert trainer.first_optimal is not None and trainer.first_optimal <= 150
    assert optimal_at(trainer.loop.flips, 200)
    h = agent.hypotheses()
    assert h["transitions"] == "slips_to_neighbour" and 0.0 < h["slip"] < 0.15


def test_stored_arrays_that_disagree_are_refused() -> None:
    agent = fresh()
    Trainer(LogicBoard(BOARD), agent, start=START).run(10)
    arrays = {k: v.copy() for k, v in agent.state_arrays().items()}
    arrays["landed"][0, 0] += 1
    with pytest.raises(AgentStateError, match="agree"):
        fresh().load_arrays(arrays)


def test_an_exception_the_coarse_plan_avoids_is_tested_and_found() -> None:
    """Costs depend on the landed cell only, except that 0 -> 4 is far cheaper than the
    class of cell 4 says: the coarse plan never needs that move, so only testing the
    generalisation finds it (and with it the optimum, 17.5 instead of 22)."""
    cost = np.tile(np.arange(2.0, 10.0), (8, 1))
    cost[0, 4] = 1.5
    task = Task.make(BOARD, cost=cost)
    agent = fresh()
    trainer = Trainer(LogicBoard(BOARD, task=task), agent, start=START, check_start=START)
    trainer.run(100)
    assert trainer.optimum == -17.5
    assert agent.hypotheses()["cost_black"] == "move" and agent.known[1, 0, 4]
    assert optimal_at(trainer.loop.flips, 100)


def test_it_plans_within_observe_so_its_compute_counts_the_planning() -> None:
    """A scorer asking for the greedy policy first must not be where the planning happens:
    the training loop times observe as the agent's compute, not the check after it."""
    agent = fresh()
    version = agent.version
    see(agent, START, 7, 7, 2.0)
    assert agent.version > version and agent._solutions  # re-planned, inside observe
    # Every plan of a training run is made in a call the loop times as compute, and the
    # re-plans in observe, though the run's check asks for the greedy policy first.
    import learning.agents.structure as structure

    agent, inside, plans = fresh(), [""], []
    solve = structure.solve_subsets

    def counted(*args: object, **kwargs: object) -> object:
        plans.append(inside[0])
        return solve(*args, **kwargs)

    def timed(name: str) -> None:
        method = getattr(agent, name)

        def call(*args: object) -> object:
            inside[0] = name
            try:
                return method(*args)
            finally:
                inside[0] = ""

        setattr(agent, name, call)

    for name in ("begin_episode", "act", "observe"):
        timed(name)
    task = Task.make(BOARD, slip=0.05)
    trainer = Trainer(LogicBoard(BOARD, task=task), agent, start=START, check_start=START)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(structure, "solve_subsets", counted)
        trainer.run(60)
    assert "" not in plans and plans.count("observe") >= 5, plans


def test_plans_kept_for_a_large_board_are_bounded() -> None:
    from learning.agents.structure import MAX_PLANS

    board = Board(3, 4)  # above FULL_BOARD_CELLS: one plan per root mask
    agent = fresh(board)
    for mask in range(1, 3 * MAX_PLANS):
        agent.greedy_action(State(0, (mask << 1) & ((1 << 12) - 2)))
    assert len(agent._solutions) <= MAX_PLANS
