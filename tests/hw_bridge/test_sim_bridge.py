"""SimBridge's own promises beyond the contract: the model's limits, the clock it keeps and
touches read from the cells' contact sensors."""

from __future__ import annotations

import time

import numpy as np

from hw_bridge.messages import DoneResult, EventKind
from minarm_mj.physics_arm import model_arm_config
from minarm_mj.scene import Scene
from minarm_mj.sim_bridge import SimBridge


def test_limits_are_the_emulators_model_arm(scene: Scene) -> None:
    bridge = SimBridge(scene)
    info = bridge.connect()
    assert info.kind == "sim" and info.limits_hash == model_arm_config().limits_hash
    q = bridge.measured_joints()
    assert np.array_equal(q, np.round(q * 1e6) * 1e-6)  # wire units, like the board's


def test_wait_done_fast_forwards_unless_realtime(scene: Scene) -> None:
    target = scene.cell_table.hover[0]
    for realtime in (False, True):
        bridge = SimBridge(scene, realtime=realtime)
        bridge.connect()
        t0 = time.perf_counter()
        assert bridge.move(1, target, 0.5).accepted
        done = bridge.wait_done(1)
        wall = time.perf_counter() - t0
        assert done.result == DoneResult.REACHED and done.device_time >= 0.5
        assert (wall >= 0.5) if realtime else (wall < 0.5)


def test_press_touches_through_the_contact_sensors(scene: Scene) -> None:
    """Pressing a cell: the tip is held by the cell short of the press target (STALL), the
    cells' contact sensors report one touch down, and lifting one touch up."""
    table = scene.cell_table
    bridge = SimBridge(scene)
    bridge.connect()
    poses = (table.hover[5], table.touch[5], table.hover[5])
    results = []
    for target_id, q in enumerate(poses, start=1):
        bridge.move(target_id, q, 0.5)
        results.append(bridge.wait_done(target_id).result)
    assert results == [DoneResult.REACHED, DoneResult.STALL, DoneResult.REACHED]
    kinds = [e.kind for e in bridge.events()]
    assert kinds == [EventKind.TOUCH_DOWN, EventKind.TOUCH_UP]
