"""`minarm calibrate`: find the servos on a Dynamixel bus and record, per joint, its servo,
direction and zero offset (hw_bridge.dynamixel.calibration), into a bus file written
atomically. The torque stays off: you move the arm, the servos only watch.

Against the emulator (`minarm emulator --protocol dynamixel`), type the moves into the
emulator's terminal ("home", "jog JOINT") when this command asks for them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hw_bridge.dynamixel.access import BusAccess
from hw_bridge.dynamixel.bus_file import SDK_BAUDS
from hw_bridge.dynamixel.calibration import calibrate
from hw_bridge.errors import BridgeError
from minarm_mj.cli import UsageError
from minarm_mj.physics_arm import model_arm_config

NAME = "calibrate"
HELP = "Calibrate a Dynamixel servo bus (ids, directions, zero offsets) into a bus file."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True, metavar="PATH", help="the bus's serial port")
    parser.add_argument("--out", required=True, type=Path, metavar="BUS.toml", help="bus file")
    parser.add_argument("--baud", type=int, default=1_000_000, help="bus baud rate (1000000)")
    parser.add_argument(
        "--protocol",
        type=int,
        choices=(1, 2),
        default=2,
        help="2: X series (Protocol 2.0, default); 1: RX series (Protocol 1.0)",
    )
    parser.add_argument("--max-id", type=int, default=20, help="Protocol 1.0: ping ids 0..N (20)")


def _ask(text: str) -> None:
    """An instruction on stderr (stdout carries the bus file's path), then Enter."""
    print(text, end="", file=sys.stderr, flush=True)
    input()


class PromptOperator:
    """Instructions on stderr; Enter when done."""

    def release(self) -> None:
        _ask(
            "Every servo's torque goes off next and the arm will not hold itself up: support "
            "it by hand and press Enter: "
        )

    def hold_home(self) -> None:
        _ask(
            "Torque is off. Hold the arm at the model's home pose (minarm model --info shows "
            "it) and press Enter: "
        )

    def jog(self, joint: str) -> None:
        _ask(
            f"Move {joint} by hand 5-20 degrees in its positive direction (the model's joint "
            "axis, right-hand rule), keep the other joints still, and press Enter: "
        )


def run(args: argparse.Namespace) -> int:
    if args.baud not in SDK_BAUDS:
        raise UsageError(f"--baud {args.baud} is not a rate the Dynamixel SDK can set")
    if not 0 <= args.max_id <= 253:
        raise UsageError(f"--max-id must be 0..253, got {args.max_id}")
    if args.out.is_dir():
        raise UsageError(f"--out {args.out} is a directory")
    config = model_arm_config()
    access = BusAccess(args.port, args.baud, args.protocol, {}, retries=2)
    try:
        access.open()
        bus = calibrate(access, config, PromptOperator(), max_id=args.max_id)
    except BridgeError as exc:
        raise UsageError(f"calibration failed: {exc}") from None
    finally:
        access.close()
    bus.write(args.out)
    for j in bus.joints:
        print(
            f"{j.name:15s} id {j.servo_id:3d} {j.model.name:11s} direction {j.direction:+d} "
            f"offset {j.offset}",
            file=sys.stderr,
        )
    print(str(args.out))
    return 0
