"""BusAccess, the bridge's way onto a Dynamixel bus, against status packets that are not the
answer to the request in hand: a late copy of the previous answer (it arrives after the
SDK flushed the input and asked again, and has the servo's id and often the length asked
for: Protocol 1.0's and 2.0's statuses carry no sequence number), and our own request heard
back on a half-duplex line. None may ever be taken for the answer."""

from __future__ import annotations

import numpy as np
import pytest

from hw_bridge.dynamixel.access import BusAccess
from hw_bridge.dynamixel.bridge import DynamixelBridge
from hw_bridge.emulator.bus import BusEmulator
from hw_bridge.errors import BusError
from minarm_mj.physics_arm import scene_arm_config
from minarm_mj.scene import Scene
from tests.hw_bridge.conftest import true_bus

PROTOCOLS = ["dynamixel", "dynamixel-1"]
# registers of one size each, consecutive reads of which have one signature (id, length)
SAME_SIZE = {
    "dynamixel": ["homing_offset", "moving_threshold", "velocity_limit", "max_position_limit"],
    "dynamixel-1": ["cw_angle_limit", "ccw_angle_limit", "max_torque", "moving_speed"],
}


def _stale_before_every_answer(n: int = 400) -> str:
    return ",".join(f"stale_tx@{k}" for k in range(1, n))


def _access(emu: BusEmulator) -> BusAccess:
    access = BusAccess(emu.port, emu.baud, emu.bus.protocol, {})
    access.open()
    return access


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_late_copy_of_the_last_answer_is_never_taken_for_this_one(
    protocol: str, make_bus
) -> None:
    emu = make_bus(protocol, faults=_stale_before_every_answer())
    servo = emu.servos[1]
    names = SAME_SIZE[protocol]
    for k, name in enumerate(names):  # distinct values, as a servo fresh from the factory
        servo[name] = 100 + 111 * k
    access = _access(emu)
    try:
        for _ in range(3):
            for name in names:
                reg = servo.table[name]
                assert access.read_int(servo.id, reg.addr, reg.size, reg.signed) == servo[name]
            if protocol == "dynamixel":  # a sync read's answers: one packet per servo
                reg = servo.table[names[0]]
                got = access.group_read([s.id for s in emu.servos], reg.addr, reg.size)
                assert {i: int.from_bytes(d, "little") for i, d in got.items()} == {
                    s.id: s[names[0]] for s in emu.servos
                }
    finally:
        access.close()
    assert emu.counters.by_fault["stale_tx"] >= 10
    assert access.counters.stale_status >= 10  # they came, and were skipped


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_refused_write_is_reported_though_a_late_copy_of_an_ok_came_first(
    protocol: str, make_bus
) -> None:
    emu = make_bus(protocol, faults=_stale_before_every_answer())
    servo = emu.servos[2]
    reg = servo.table[SAME_SIZE[protocol][-1]]
    access = _access(emu)
    try:
        access.write(servo.id, reg.addr, (200).to_bytes(reg.size, "little"))  # an OK status
        with pytest.raises(BusError, match="range"):
            access.write(servo.id, reg.addr, (reg.hi + 1).to_bytes(reg.size, "little"))
    finally:
        access.close()
    assert servo[reg.name] == 200


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_connect_and_move_through_late_copies_and_an_echoing_line(
    protocol: str, scene: Scene, make_bus, opened
) -> None:
    """The bug this guards: connect's read-back of an EEPROM register took the previous
    read-back's late answer (the other angle limit) and refused the servo."""
    emu = make_bus(protocol, faults=_stale_before_every_answer(2000), echo=True)
    bridge = DynamixelBridge(true_bus(emu), scene_arm_config(scene))
    opened.append(bridge)
    bridge.connect()
    target = scene.cell_table.hover[3]
    assert bridge.move(1, target, 0.3).accepted
    assert bridge.wait_done(1).result.name == "REACHED"
    assert np.allclose(bridge.measured_joints(), target, atol=500e-6 + bridge.resolution)
    assert emu.counters.by_fault["stale_tx"] >= 50
    if protocol == "dynamixel-1":
        assert bridge.access.counters.echoes >= 50  # 1.0: an echo parses as a status


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_an_adapter_unplugged_between_two_requests_is_reopened(protocol: str, make_bus) -> None:
    """The SDK flushes the input before each request: on a port that went away that fails
    with termios.error, which is neither an OSError nor pyserial's exception."""
    emu = make_bus(protocol)
    access = _access(emu)
    try:
        model = access.read_int(1, 0, 2)
        emu.vanish(0.2)
        assert access.read_int(1, 0, 2) == model
    finally:
        access.close()
    assert access.counters.reopens == 1


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_bus_silent_for_a_second_is_waited_for(protocol: str, make_bus) -> None:
    """A loaded host's kernel can hold a pty's bytes back for hundreds of ms: a call keeps
    trying for `patience` seconds, not only for a count of tries (20 x 34 ms here)."""
    emu = make_bus(protocol, faults="hang@2:1.2")
    access = _access(emu)
    try:
        model = access.read_int(1, 0, 2)
        assert access.read_int(1, 0, 2) == model  # the emulator hangs at this request
    finally:
        access.close()
    assert access.counters.lost_status > (access.retries + 1) * (access.recoveries + 1)
