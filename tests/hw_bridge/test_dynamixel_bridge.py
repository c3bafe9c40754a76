"""DynamixelBridge + bus emulator beyond the contract suite: replays that survive the bus's
faults with every goal executed exactly once (from the emulator's own record) and compare
equal to the simulator's; a clear error naming the servo when one stops answering or
overloads; every bad input refused in one line before anything moves."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from hw_bridge import messages as m
from hw_bridge.compare import compare_logs
from hw_bridge.dynamixel.bridge import DynamixelBridge
from hw_bridge.dynamixel.bus_file import BusFile, read_bus
from hw_bridge.emulator.bus import BusEmulator
from hw_bridge.replay import LogContents, read_log
from minarm_mj.cli import main
from minarm_mj.physics_arm import scene_arm_config
from minarm_mj.scene import Scene
from tests.hw_bridge.conftest import MOVE_TIME, replay_to, true_bus

PROTOCOLS = ["dynamixel", "dynamixel-1"]


def assert_goals_executed_once(emu: BusEmulator, log: LogContents, bus: BusFile) -> None:
    """Per servo, the goals the emulator took with torque on are exactly the replay's
    executed targets in order (a target equal to the last one moves nothing and is not a
    change): nothing twice, nothing skipped, no order swapped."""
    for k, joint in enumerate(bus.joints):
        start = round(joint.raw(float(emu.config.home[k])))
        planned = [round(joint.raw(s["q_exec"][k])) for s in log.steps]
        seq = [start, *planned]
        expected = [t for i, t in enumerate(seq) if i and t != seq[i - 1]]
        taken = [c.goal for c in emu.record if c.servo_id == joint.servo_id and c.torque]
        assert taken == expected, f"{joint.label}: executed {taken}, planned {expected}"


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_replay_with_bus_faults_is_exactly_once_and_compares_equal_to_sim(
    protocol: str, scene: Scene, short_task, make_bus, tmp_path: Path
) -> None:
    task = short_task
    emu = make_bus(protocol, faults="every=20,seed=5")
    bus = true_bus(emu)
    replay_to(emu.port, scene, task, tmp_path / "bus.jsonl", bus)
    replay_to("sim", scene, task, tmp_path / "sim.jsonl")
    a, b = read_log(tmp_path / "bus.jsonl"), read_log(tmp_path / "sim.jsonl")
    assert a.completed and emu.counters.faults >= 5
    assert_goals_executed_once(emu, a, bus)
    result = compare_logs(a, b)
    assert result.equal, result.differences
    assert a.header["bridge"]["kind"] == "dynamixel" and a.header["bridge"]["touch"] == "pose"
    assert [s["done"] for s in a.steps] == [s["done"] for s in b.steps]  # presses included


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_nothing_moves_before_the_ease_in(protocol: str, scene: Scene, make_bus) -> None:
    """Someone moved the arm by hand with the torque off: connecting holds it right there
    (the servos' goal registers still hold the power-on pose)."""
    emu = make_bus(protocol)
    moved = emu.config.home + np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.2, 0.1])
    emu.place_by_hand(moved)
    bridge = DynamixelBridge(true_bus(emu), scene_arm_config(scene))
    try:
        bridge.connect()
        assert not emu.arm.busy  # no servo was given anything to do
        time.sleep(0.1)
        bridge.status()
        assert np.array_equal(emu.arm.q, moved)
        assert not [c for c in emu.record if c.torque]  # no goal taken with torque on
        assert all(s.torque for s in emu.servos)
    finally:
        bridge.close()


@pytest.mark.parametrize(
    ("fault", "what"), [("mute@150:inf", "stopped answering"), ("overload@150", "overload")]
)
def test_a_servo_that_fails_is_named(
    fault: str, what: str, run_dir: Path, make_bus, tmp_path: Path, capsys
) -> None:
    emu = make_bus("dynamixel", faults=fault)
    bus_path = tmp_path / "bus.toml"
    true_bus(emu).write(bus_path)
    log = tmp_path / "failed.jsonl"
    args = ["replay", str(run_dir), "--bus", str(bus_path), "--log", str(log)]
    code = main([*args, "--move-time", str(MOVE_TIME)])
    err = capsys.readouterr().err
    servo = emu.bus.muted or emu.bus.overloaded
    assert code == 1 and f"servo {servo} (" in err and what in err, err
    assert read_log(log).end["status"] == "failed"


def _broken(bus: BusFile, **change: object) -> BusFile:
    joints = list(bus.joints)
    joints[2] = dataclasses.replace(joints[2], **change)
    return dataclasses.replace(bus, joints=tuple(joints))


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "servo 9 (upper_arm_roll) did not answer a ping"),
        ("wrong_model", "is model number 1020, the bus file says XL430-W250"),
        ("hardware", "hardware error (overload)"),
        ("limits", "outside the XM430-W350's 0..4095"),
        ("protocol", "no servo answered"),
        ("outside", "servo 2 (shoulder_pitch) is at +1.950 rad, outside its limits"),
    ],
)
def test_a_bus_that_is_not_the_bus_file_is_refused_before_anything_moves(
    case: str, message: str, run_dir: Path, make_bus, tmp_path: Path, capsys
) -> None:
    emu = make_bus("dynamixel")
    bus = true_bus(emu)
    if case == "missing":
        bus = _broken(bus, servo_id=9)
    elif case == "wrong_model":
        bus = _broken(bus, model=bus.joints[5].model)
    elif case == "hardware":
        emu.overload(4)
    elif case == "limits":
        bus = _broken(bus, offset=bus.joints[2].offset + 1500)
    elif case == "outside":  # moved there by hand: torque on would drive it to the limit
        emu.place_by_hand(emu.config.home + np.eye(7)[1] * (1.95 - emu.config.home[1]))
    else:
        rx = BusEmulator(emu.arm, "dynamixel-1", seed=1)  # a mounting to borrow
        bus = dataclasses.replace(true_bus(rx, emu.port), protocol=1)
        rx.stop()
    path = tmp_path / "bus.toml"
    bus.write(path)
    code = main(["replay", str(run_dir), "--bus", str(path), "--log", str(tmp_path / "x.jsonl")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert not [c for c in emu.record if c.torque] and not (tmp_path / "x.jsonl").exists()


GOOD = """port = "/dev/ttyUSB0"
baud = 1000000
protocol = 2
[[joints]]
name = "shoulder_yaw"
id = 1
model = "XM430-W350"
direction = 1
offset = 2048
"""


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("port = ", "not TOML"),
        (GOOD.replace("baud = 1000000", "baud = 1234"), "not a rate the Dynamixel SDK can set"),
        (GOOD.replace("protocol = 2", "protocol = 3"), "protocol must be 1 or 2"),
        (GOOD.replace("direction = 1", "direction = 0"), "direction must be 1 or -1"),
        (GOOD.replace('"XM430-W350"', '"XM540"'), "unknown model 'XM540'"),
        (GOOD.replace("id = 1", "id = 300"), "id 300 outside 0..252"),
        (GOOD.replace("offset = 2048", 'offset = "a"'), "offset must be an integer"),
        (GOOD + GOOD[GOOD.index("[[joints]]") :].replace("shoulder_yaw", "elbow"), "id 1 is given"),
        (GOOD.replace('"XM430-W350"', '"RX-28"'), "RX-28 does not speak Protocol 2.0"),
        (GOOD, "are not the model's"),
    ],
)
def test_bad_bus_files_are_one_line_and_exit_2(
    text: str, message: str, run_dir: Path, tmp_path: Path, capsys
) -> None:
    path = tmp_path / "bus.toml"
    path.write_text(text)
    code = main(["replay", str(run_dir), "--bus", str(path), "--dry-run"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert main(["replay", str(run_dir), "--bus", str(tmp_path / "none.toml")]) == 2


def test_dry_run_reads_the_servos_and_writes_nothing(
    run_dir: Path, make_bus, tmp_path: Path, capsys
) -> None:
    emu = make_bus("dynamixel")
    path = tmp_path / "bus.toml"
    true_bus(emu).write(path)
    assert read_bus(path).joints == true_bus(emu).joints  # the file round-trips
    import json

    code = main(["replay", str(run_dir), "--bus", str(path), "--dry-run", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and len(doc["servos"]["servos"]) == 7
    assert np.allclose(doc["servos"]["q_measured"], emu.config.home, atol=2e-3)
    assert doc["moves"][0]["phase"] == "ease_in" and doc["ease_in_s"] == 1.0
    assert not any(s.torque for s in emu.servos) and emu.record == []


def test_estop_cuts_torque_on_the_whole_bus_and_stop_holds(
    scene: Scene, make_bus, make_dxl
) -> None:
    emu = make_bus("dynamixel")
    bridge = make_dxl(emu)
    table = scene.cell_table
    assert bridge.move(1, table.hover[0], 0.4).accepted
    bridge.stop()
    held = bridge.measured_joints()
    assert bridge.wait_done(1).result.name == "ABORTED"
    assert np.allclose(bridge.measured_joints(), held, atol=3e-3)
    assert bridge.move(2, table.hover[1], 0.4).accepted
    bridge.estop()
    assert not any(s.torque for s in emu.servos)
    assert bridge.move(3, table.hover[1], 0.4).status == "estopped"
    bridge.clear_estop()
    assert all(s.torque for s in emu.servos)
    assert bridge.move(4, table.hover[1], 0.6).accepted
    assert bridge.wait_done(4).result.name == "REACHED"


def test_protocol_1_tells_a_press_held_by_the_board_from_an_arm_carrying_its_weight(
    scene: Scene, short_task, make_bus, tmp_path: Path
) -> None:
    """A real RX arm's servos carry the links' weight at rest (the emulator's model is
    gravity-compensated): a fifth of the maximum load on every servo must not make a free
    move a STALL; the presses still are, as in the simulator."""
    emu = make_bus("dynamixel-1")
    emu.submit(lambda: emu.bus.weight.__setitem__(slice(None), 0.2))
    replay_to(emu.port, scene, short_task, tmp_path / "bus.jsonl", true_bus(emu))
    replay_to("sim", scene, short_task, tmp_path / "sim.jsonl")
    a, b = read_log(tmp_path / "bus.jsonl"), read_log(tmp_path / "sim.jsonl")
    done = [s["done"] for s in a.steps]
    assert done == [s["done"] for s in b.steps] and {"reached", "stall"} <= set(done)
    result = compare_logs(a, b)
    assert result.equal, result.differences


def test_the_ease_in_from_a_pose_left_by_hand_is_capped_at_the_ease_speed(
    scene: Scene, short_task, make_bus, tmp_path: Path
) -> None:
    """0.3 rad off home on one joint: the ease-in takes 1.875 * 0.3 / 0.25 = 2.25 s, rounded
    up to 2.3 s, and the servos are given exactly that profile (peak 0.245 rad/s)."""
    from hw_bridge.replay import EASE_SPEED, ReplayLog, replay

    emu = make_bus("dynamixel")
    off = np.array([0.3, -0.1, 0.05, 0.0, 0.2, 0.0, -0.1])
    emu.place_by_hand(emu.config.home + off)
    task = dataclasses.replace(short_task, moves=short_task.moves[:1])  # the ease-in alone
    bridge = DynamixelBridge(true_bus(emu), scene_arm_config(scene))
    try:
        info = bridge.connect()
        with ReplayLog(tmp_path / "ease.jsonl") as log:
            replay(bridge, info, task, log)
    finally:
        bridge.close()
    (step,) = read_log(tmp_path / "ease.jsonl").steps
    assert step["phase"] == "ease_in" and step["duration_cmd"] == 2.3 and step["done"] == "reached"
    profiles = {c.profile for c in emu.record if c.torque}
    assert profiles == {2300}  # Profile Velocity, time-based: the span in ms
    assert 1.875 * np.max(np.abs(off)) / 2.3 <= EASE_SPEED
    assert np.allclose(emu.arm.measured(), emu.config.home, atol=2e-3)


def test_status_and_stop_read_the_pose_once(scene: Scene, make_bus, make_dxl) -> None:
    """Protocol 1.0 reads servo by servo (16 ms each behind a default FTDI timer): status()
    after a move takes the pose from the move's full read, stop() reads it once."""
    emu = make_bus("dynamixel-1")
    bridge = make_dxl(emu)
    counters = bridge.access.counters
    assert bridge.move(1, scene.cell_table.hover[0], 0.2).accepted
    time.sleep(1.5)  # the profile, and the settling, are over
    before = counters.transactions
    st = bridge.status()  # Moving of every servo, then the full read: 7 + 7
    assert counters.transactions - before == 14 and st.done_target == 1
    assert np.allclose(st.q_measured, emu.arm.measured(), atol=6e-3)
    before = counters.transactions
    bridge.stop()  # the pose, then the hold: one SYNC_WRITE and its read-back
    assert counters.transactions - before == 7 + 1 + 7


def test_waiting_for_a_finished_move_returns_at_once(scene: Scene, make_bus, make_dxl) -> None:
    emu = make_bus("dynamixel")
    bridge = make_dxl(emu)
    hover = scene.cell_table.hover
    assert bridge.move(1, hover[0], 0.3).accepted
    time.sleep(1.0)
    bridge.status()  # finishes move 1
    assert bridge.move(2, hover[1], 2.0).accepted
    t0 = time.monotonic()
    assert bridge.wait_done(1).result == m.DoneResult.REACHED
    assert time.monotonic() - t0 < 0.5  # not after move 2's profile
