import math

import mujoco
import numpy as np
import pytest

from ik.cell_table import UnreachableCellError
from ik.trajectory import Trajectory
from minarm_mj.scene import BLACK, WHITE, BoardLayout, build_scene
from minarm_mj.simulator import Simulator


@pytest.fixture(scope="module")
def scene():
    return build_scene()


def test_default_scene_has_one_geom_and_sensor_per_cell(scene):
    assert scene.layout == BoardLayout(4, 2, 0.04)
    assert len(scene.cell_geom_ids) == len(scene.cell_sensor_ids) == 8
    assert scene.model.nq == 7 and scene.model.nu == 7
    assert scene.model.vis.global_.offwidth >= 1280 and scene.model.vis.global_.offheight >= 720
    assert scene.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert scene.cell_table is not None and scene.cell_table.error_mm.max() < 1.0
    # cells sit on the table with >= 1 mm gaps
    half = scene.model.geom_size[scene.cell_geom_ids, 0]
    assert np.all(scene.layout.pitch - 2 * half >= 1e-3)


def test_only_the_tip_collides(scene):
    m = scene.model
    tip = scene.tip_geom_id
    colliding = [
        g
        for g in range(m.ngeom)
        if g != tip
        and (
            m.geom_contype[g] & m.geom_conaffinity[tip]
            or m.geom_contype[tip] & m.geom_conaffinity[g]
        )
    ]
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert sorted(colliding) == sorted([*scene.cell_geom_ids.tolist(), table])
    for a in colliding:  # surfaces never collide with each other
        for b in colliding:
            assert not (m.geom_contype[a] & m.geom_conaffinity[b])


def test_arm_holds_still_at_home(scene):
    sim = Simulator(scene)
    q0, tip0 = sim.q, sim.tip
    sim.follow(Trajectory(np.stack([q0, q0]), np.array([3.0])))
    assert np.abs(sim.q - q0).max() < 1e-4
    assert np.linalg.norm(sim.tip - tip0) < 1e-4


def test_moving_through_cells_touches_the_right_cell(scene):
    sim = Simulator(scene)
    table = scene.cell_table
    for i in (0, 7):
        sim.move_to(table.hover[i])
        pressed = sim.move_to(table.touch[i], 0.5)
        assert np.linalg.norm((pressed.tip - table.touch_targets[i])[:2]) < 1e-3
        found = scene.data.sensordata[scene.model.sensor_adr[scene.cell_sensor_ids]]
        assert np.flatnonzero(found).tolist() == [i]
        sim.move_to(table.hover[i], 0.5)
        assert not scene.data.sensordata[scene.model.sensor_adr[scene.cell_sensor_ids]].any()


def test_cell_colours_change_at_run_time(scene):
    scene.set_cell_black(3, True)
    np.testing.assert_allclose(scene.model.geom_rgba[scene.cell_geom_ids[3]], BLACK, atol=1e-6)
    scene.set_board(0)
    np.testing.assert_allclose(scene.model.geom_rgba[scene.cell_geom_ids], [WHITE] * 8, atol=1e-6)


def test_export_loads_with_plain_mujoco(scene, tmp_path):
    path = scene.export(tmp_path / "scene.xml")
    model = mujoco.MjModel.from_xml_path(str(path))
    assert (model.ngeom, model.nsensor, model.nu, model.nkey) == (
        scene.model.ngeom,
        scene.model.nsensor,
        scene.model.nu,
        scene.model.nkey,
    )
    np.testing.assert_array_equal(model.jnt_range, scene.model.jnt_range)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rows": 0}, "rows >= 1"),
        ({"cols": -2}, "cols >= 1"),
        ({"pitch": 0.0}, "pitch"),
        ({"pitch": math.nan}, "pitch"),
        ({"origin": (0.2, math.inf)}, "origin"),
        ({"origin": (0.2, 0.0, 0.0)}, "origin"),
        ({"rows": 2.5}, "integers"),
    ],
)
def test_bad_board_parameters_fail_in_one_line(kwargs, message):
    with pytest.raises(ValueError, match=message) as info:
        BoardLayout(**kwargs)
    assert "\n" not in str(info.value)


def test_unreachable_board_names_the_cell():
    with pytest.raises(UnreachableCellError, match=r"cell 0 \(row 0, col 0\) is unreachable"):
        build_scene(BoardLayout(4, 2, 0.04, origin=(0.5, 0.0)))
