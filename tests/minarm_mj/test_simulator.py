"""Cell moves on the simulated arm: touches read from the contact sensors, never assumed."""

import numpy as np
import pytest

from ik.trajectory import Trajectory
from minarm_mj.scene import build_scene
from minarm_mj.simulator import SETTLE_XY, Simulator
from tests.minarm_mj.helpers import angles_for


@pytest.fixture(scope="module")
def scene():
    return build_scene()


def test_sampled_setpoints_match_the_trajectory():
    traj = Trajectory(np.array([[0.0, 1.0], [1.0, -1.0], [1.5, 0.0]]), np.array([0.4, 0.7]))
    times = np.linspace(-0.1, 1.3, 57)
    np.testing.assert_allclose(traj.sample(times), [traj.position(t) for t in times], atol=1e-12)


def test_every_cell_is_touched_as_commanded(scene):
    sim = Simulator(scene)
    sim.rest_above(6)
    for cell in [0, 7, 3, 4, 1, 6, 2, 5, 5]:  # includes a press on the cell already touched
        move = sim.execute_cell(cell)
        assert move.hit and move.settled, move
        assert move.force > 0
        assert np.linalg.norm(move.tip[:2] - scene.cell_centres[cell, :2]) <= SETTLE_XY
        assert 1.0 < move.move_time < 1.2  # 1 s nominal plus the settle hold
        np.testing.assert_array_equal(move.q, sim.q)


def test_aiming_past_a_gap_reports_the_neighbour(scene):
    """Cells 2 (row 1) and 4 (row 2) share a 2 mm gap; the tip goes 0.75 mm past it."""
    sim = Simulator(scene)
    sim.rest_above(2)
    half = scene.model.geom_size[scene.cell_geom_ids[4], 0]
    edge_4 = scene.cell_centres[4, 0] + half  # cell 4's edge next to cell 2
    y = scene.cell_centres[4, 1]
    for x, expect in ((edge_4 - 0.00075, 4), (edge_4 + 0.002 + 0.00075, 2)):
        hover, touch = angles_for(scene, (x, y), 2)
        move = sim.press(hover, touch, (x, y), commanded=2)
        assert move.touched == expect, (x, move)
        assert move.hit == (expect == 2)
        if expect == 4:
            assert not move.settled  # the commanded cell never came into contact


def test_aiming_off_the_board_is_a_miss(scene):
    sim = Simulator(scene)
    sim.rest_above(1)
    xy = (0.22, scene.cell_centres[:, 1].min() - 0.05)
    hover, touch = angles_for(scene, xy, 1)
    move = sim.press(hover, touch, xy, commanded=1)
    assert move.touched is None and move.force == 0.0 and not move.hit
    assert not move.settled
    # it went down to where a cell's surface would be (and a bit below), over bare table
    assert move.tip[2] < scene.cell_centres[0, 2] + scene.tip_radius
    found, _ = sim.contacts()
    assert not found.any()


def test_moves_are_bitwise_deterministic():
    runs = []
    for _ in range(2):
        scene = build_scene()
        sim = Simulator(scene)
        sim.rest_above(6)
        qs = [sim.execute_cell(c).q for c in (7, 4, 3, 0, 0, 5)]
        runs.append((np.stack(qs), scene.data.qpos.copy(), scene.data.time))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]


def test_move_to_reaches_an_absolute_joint_target(scene):
    sim = Simulator(scene)
    sim.rest_above(3)
    target = scene.cell_table.hover[5]
    result = sim.move_to(target, duration=0.8, settle=0.2)
    assert np.abs(result.q - target).max() < 2e-3
    assert result.sim_time == pytest.approx(1.0, abs=sim.control_period)
    with pytest.raises(ValueError, match="joint target"):
        sim.move_to(np.zeros(3))
