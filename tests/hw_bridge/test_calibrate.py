"""`minarm calibrate` against the bus emulators: the drawn offsets and directions come back
exactly; a careless person (two joints moved, the home pose not kept) is caught; bad
options are one line and exit 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hw_bridge.dynamixel.access import BusAccess
from hw_bridge.dynamixel.bus_file import read_bus
from hw_bridge.dynamixel.calibration import CalibrationError, calibrate
from hw_bridge.emulator.bus import BusEmulator
from minarm_mj.cli import main
from minarm_mj.physics_arm import model_arm_config


class Hands:
    """The person at the emulated arm: home pose, then a jog of the joint asked for."""

    def __init__(
        self, emu: BusEmulator, jog: float = 0.15, also: str | None = None, only: str | None = None
    ) -> None:
        """`also`: that joint's neighbour moves with it; `only`: this joint is jogged
        whichever is asked for."""
        self.emu, self.jog_by, self.also, self.only = emu, jog, also, only
        self.names = emu.config.joint_names
        self.drift = np.zeros(len(self.names))

    released = False

    def release(self) -> None:
        self.released = True

    def hold_home(self) -> None:
        self.emu.place_by_hand(self.emu.config.home + self.drift)
        self.drift[:] = 0.0

    def jog(self, joint: str) -> None:
        q = self.emu.arm.measured()
        q[self.names.index(self.only or joint)] += self.jog_by
        if joint == self.also:
            q[(self.names.index(joint) + 1) % len(q)] += self.jog_by
        self.emu.place_by_hand(q)


def _truth(emu: BusEmulator) -> list[tuple[int, str, int, int]]:
    return [(s.id, s.model.name, s.direction, s.zero) for s in emu.servos]


@pytest.mark.parametrize("protocol", ["dynamixel", "dynamixel-1"])
@pytest.mark.parametrize("seed", [2, 11])
def test_calibration_recovers_every_drawn_offset_and_direction(
    protocol: str, seed: int, make_bus, tmp_path: Path, monkeypatch, capsys
) -> None:
    emu = make_bus(protocol, seed=seed)
    emu.bus.servos[0]["return_delay_time"] = 250  # as shipped; calibration sets 0
    for servo in emu.servos:  # a powered arm holds itself up
        servo["torque_enable"] = 1
    hands = Hands(emu)
    prompts = iter(["support", "home", *emu.config.joint_names, "home"])

    def person(prompt: str = "") -> str:
        step = next(prompts)
        assert prompt == ""  # input() would print it on stdout, where the file's path goes
        prompt = capsys.readouterr().err
        if step == "support":  # the person takes the arm's weight before anything lets go
            assert "support it" in prompt and all(s.torque for s in emu.servos)
            hands.release()
            return ""
        hands.hold_home() if step == "home" else hands.jog(step)
        assert (step in prompt) or ("home pose" in prompt)
        return ""

    monkeypatch.setattr("builtins.input", person)
    out = tmp_path / "bus.toml"
    number = "2" if protocol == "dynamixel" else "1"
    code = main(["calibrate", "--port", emu.port, "--out", str(out), "--protocol", number])
    assert code == 0, capsys.readouterr().err
    assert capsys.readouterr().out.strip() == str(out) and hands.released
    bus = read_bus(out)
    assert [(j.servo_id, j.model.name, j.direction, j.offset) for j in bus.joints] == _truth(emu)
    assert [j.name for j in bus.joints] == list(emu.config.joint_names)
    assert not any(s.torque for s in emu.servos)  # nothing was driven
    assert emu.bus.servos[0]["return_delay_time"] == 0


def _access(emu: BusEmulator) -> BusAccess:
    access = BusAccess(emu.port, 1_000_000, emu.bus.protocol, {}, retries=1)
    access.open()
    return access


def test_two_joints_moved_at_once_is_caught(make_bus) -> None:
    emu = make_bus("dynamixel", seed=3)
    access = _access(emu)
    try:
        with pytest.raises(CalibrationError, match="exactly one servo should move"):
            calibrate(access, model_arm_config(), Hands(emu, also="elbow"))
    finally:
        access.close()


def test_a_home_pose_not_kept_is_caught_by_the_read_back(make_bus) -> None:
    emu = make_bus("dynamixel", seed=3)
    hands = Hands(emu)
    access = _access(emu)
    original = hands.jog

    def jog_and_slip(joint: str) -> None:
        original(joint)
        if joint == emu.config.joint_names[-1]:
            hands.drift[2] = 0.05  # the second home pose is off by 0.05 rad on joint 3

    hands.jog = jog_and_slip  # type: ignore[method-assign]
    try:
        with pytest.raises(CalibrationError, match="home pose not confirmed: servo 3"):
            calibrate(access, model_arm_config(), hands)
    finally:
        access.close()


@pytest.mark.parametrize(
    ("hands", "message"),
    [
        ({"jog": 0.01}, r"servo \d+ moved 0.01 rad \(a jog is 0.03..1.0 rad"),  # 6.5 ticks
        ({"jog": 1.2}, r"servo \d+ moved 1.20 rad \(a jog is 0.03..1.0 rad"),
        ({"only": "shoulder_yaw"}, r"jogging shoulder_pitch: servo 1 already assigned"),
    ],
)
def test_a_jog_that_is_no_jog_of_a_new_joint_is_refused(
    hands: dict[str, object], message: str, make_bus
) -> None:
    """Too small a jog (above the still hands' 3 ticks, under 0.03 rad), a swing, and the
    servo of a joint already done moved again."""
    emu = make_bus("dynamixel", seed=3)
    access = _access(emu)
    try:
        with pytest.raises(CalibrationError, match=message):
            calibrate(access, model_arm_config(), Hands(emu, **hands))  # type: ignore[arg-type]
    finally:
        access.close()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--baud", "1234"], "--baud 1234 is not a rate"),
        (["--max-id", "400"], "--max-id must be 0..253"),
        (["--port", "/dev/does-not-exist-minarm"], "does not exist"),
    ],
)
def test_bad_calibrate_options_are_one_line_and_exit_2(
    options: list[str], message: str, tmp_path: Path, capsys
) -> None:
    args = ["calibrate", "--port", "/dev/null", "--out", str(tmp_path / "b.toml")]
    code = main(args + options)
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "b.toml").exists()
