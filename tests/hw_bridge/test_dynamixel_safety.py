"""DynamixelBridge where a real arm would be hurt or a user would meet a traceback: a joint
left beyond its limits is never driven to the limit, a servo fault latches until cleared,
a goal write that failed part-way leaves no servo running untracked, a port that keeps
vanishing is one named error, a baud the SDK cannot set is one line."""

from __future__ import annotations

import termios
import time
from pathlib import Path

import numpy as np
import pytest

from hw_bridge import messages as m
from hw_bridge.dynamixel.access import BusAccess
from hw_bridge.dynamixel.bridge import DynamixelBridge
from hw_bridge.errors import BusError, JointOutsideLimits, LinkLost, ServoFault
from minarm_mj.cli import main
from minarm_mj.physics_arm import scene_arm_config
from minarm_mj.scene import Scene
from tests.hw_bridge.conftest import true_bus

PROTOCOLS = ["dynamixel", "dynamixel-1"]


def _beyond_limit(emu, scene: Scene, joint: int = 1, by: float = 0.03) -> np.ndarray:
    """A pose with one joint `by` rad past the model's limit, on the side its servo's
    encoder still reads (the drawn mounting may put the other limit at the encoder's end)."""
    cfg = scene_arm_config(scene)
    servo = emu.servos[joint]
    q = np.asarray(emu.config.home, dtype=float).copy()
    up = cfg.upper[joint] + by
    q[joint] = up if 0 <= servo.raw(float(up)) <= servo.model.max_tick else cfg.lower[joint] - by
    return q


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_joint_beyond_its_limit_is_refused_never_driven_to_it(
    protocol: str, scene: Scene, make_bus
) -> None:
    """Connecting, and clearing an e-stop, would write the servo's limit as the goal of a
    joint left beyond it by hand, and torque on would drive it there: refused instead."""
    emu = make_bus(protocol)
    emu.place_by_hand(_beyond_limit(emu, scene))
    bridge = DynamixelBridge(true_bus(emu), scene_arm_config(scene))
    with pytest.raises(JointOutsideLimits, match=r"servo 2 \(\w+\) is at .* outside its limits"):
        bridge.connect()
    bridge.close()
    assert not [c for c in emu.record if c.torque] and not any(s.torque for s in emu.servos)
    emu.place_by_hand(emu.config.home)
    try:
        bridge.connect()
        bridge.estop()
        emu.place_by_hand(_beyond_limit(emu, scene, joint=5))  # the limp arm moved by hand
        with pytest.raises(JointOutsideLimits, match="servo 6"):
            bridge.clear_estop()
        assert not any(s.torque for s in emu.servos) and bridge.status().faults & m.Fault.ESTOP
    finally:
        bridge.close()
    assert not [c for c in emu.record if c.torque]


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_servo_fault_latches_until_cleared(protocol: str, scene: Scene, make_bus, make_dxl):
    emu = make_bus(protocol)
    bridge = make_dxl(emu)
    hover = scene.cell_table.hover
    emu.overload(3)
    with pytest.raises(ServoFault, match=r"servo 4 .*overload"):
        bridge.move(1, hover[0], 0.4)
    st = bridge.status()  # the pose is still read, the fault reported
    assert st.faults == m.Fault.SERVO and st.state == m.State.HOLD
    assert np.allclose(st.q_measured, emu.arm.measured(), atol=3e-3)
    assert bridge.move(2, hover[0], 0.4).status == "faulted"
    # the goal went out before any status told of the fault: the others were held at once
    time.sleep(0.15)
    held = emu.arm.measured()
    time.sleep(0.4)
    assert np.allclose(emu.arm.measured(), held, atol=2e-3)
    assert not np.allclose(held, hover[0], atol=0.05)
    if protocol == "dynamixel":  # Protocol 1.0 has no REBOOT: a power cycle clears it
        bridge.clear_fault()
        assert bridge.status().faults == m.Fault.NONE and all(s.torque for s in emu.servos)
        assert bridge.move(3, hover[0], 0.4).accepted
        assert bridge.wait_done(3).result == m.DoneResult.REACHED


def test_a_goal_write_that_failed_part_way_holds_the_servos_that_took_it(
    scene: Scene, make_bus, make_dxl
) -> None:
    """One servo refuses its goal (a position limit tighter than the bridge knows): the
    SYNC_WRITE moved the others, which must not run on untracked after the error."""
    emu = make_bus("dynamixel")
    bridge = make_dxl(emu)
    target = scene.cell_table.hover[0]
    servo = emu.servos[0]
    here = servo["present_position"]
    emu.submit(lambda: servo.put(servo.table["max_position_limit"], here + 1))
    emu.submit(lambda: servo.put(servo.table["min_position_limit"], here - 1))
    with pytest.raises(BusError, match=r"servo 1 .*the goal did not take"):
        bridge.move(1, target, 1.0)
    time.sleep(0.15)  # the hold's own 100 ms profile
    held = emu.arm.measured()
    time.sleep(0.6)
    assert np.allclose(emu.arm.measured(), held, atol=2e-3)  # not on its way to the target
    assert not np.allclose(held[1:], target[1:], atol=0.05)


def test_a_port_that_vanishes_twice_in_one_request_is_link_lost(make_bus) -> None:
    emu = make_bus("dynamixel")
    access = BusAccess(emu.port, emu.baud, 2, {})
    access.open()

    def eio() -> None:
        raise termios.error(5, "Input/output error")  # the SDK's flush on a vanished port

    try:
        with pytest.raises(LinkLost, match="went away twice"):
            access._sdk(eio)
    finally:
        access.close()
    assert access.counters.reopens == 1


def test_a_baud_the_sdk_cannot_set_is_one_line(
    run_dir: Path, make_bus, tmp_path: Path, capsys
) -> None:
    """Refused before the bus file is read; BusAccess names it too (the SDK's openPort
    returns False and leaves no port, on which the first request raised AttributeError)."""
    code = main(["replay", str(run_dir), "--bus", str(tmp_path / "b.toml"), "--baud", "12345"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "--baud 12345" in err, err
    emu = make_bus("dynamixel")
    with pytest.raises(BusError, match="12345 baud is not a rate"):
        BusAccess(emu.port, 12345, 2, {}).open()
    assert emu.record == []
