"""`minarm emulator`: a device on a pseudo-terminal, until SIGINT/SIGTERM: the MiniARM board
(`--protocol board`, the default) or a servo bus of seven Dynamixel servos (`dynamixel`:
X series, Protocol 2.0; `dynamixel-1`: RX series, Protocol 1.0).

Whatever the protocol, the arm behind it is the simulator's: the MJCF scene with the board
given by --rows/--cols, stepped by MuJoCo like SimBridge, touching by contact. The servo
buses draw each servo's zero offset and direction from --seed (so `minarm calibrate` has
something to find); boot ids always come from fresh randomness, so a restarted emulator is
a power cycle to the host even with the same --seed.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from types import FrameType

from hw_bridge.emulator.board import BoardEmulator
from hw_bridge.emulator.bus import PROTOCOLS, BusEmulator
from hw_bridge.faults import BOARD, BUS, FaultPlan
from minarm_mj.board_options import add_board_arguments, layout_from_args
from minarm_mj.cli import UsageError
from minarm_mj.physics_arm import PhysicsArm
from minarm_mj.scene import build_scene

NAME = "emulator"
HELP = "Run the board or a Dynamixel servo bus on a pty (prints the port; stop with Ctrl-C)."
DEFAULT_LINK = "/tmp/minarm-emulator"
BOARD_PROTOCOL = "board"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--protocol",
        choices=[BOARD_PROTOCOL, *PROTOCOLS],
        default=BOARD_PROTOCOL,
        help="board (our MCU board), dynamixel (X series, Protocol 2.0) or dynamixel-1 "
        "(RX series, Protocol 1.0)",
    )
    parser.add_argument(
        "--link",
        default=DEFAULT_LINK,
        metavar="PATH",
        help=f"stable symlink to the pty ({DEFAULT_LINK}); never replaces a file",
    )
    parser.add_argument(
        "--faults",
        default="",
        metavar="SPEC",
        help="fault injection by packet count, e.g. 'drop_tx@5,vanish@30:0.2' or 'every=20,seed=1'",
    )
    parser.add_argument("--baud", type=int, default=1_000_000, help="the device's baud rate")
    parser.add_argument(
        "--latency-ms",
        type=float,
        default=None,
        metavar="L",
        help="simulate baud pacing and this USB latency each way (default: off, pty speed)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of faults and the servos' offsets (not boot ids)"
    )
    parser.add_argument(
        "--watchdog-ms", type=float, default=500.0, help="board: host silence limit"
    )
    parser.add_argument("--echo", action="store_true", help="echo received bytes (half duplex)")
    parser.add_argument("--json", action="store_true", help="print the port paths as JSON")
    add_board_arguments(parser)


def _hands(emu: BusEmulator) -> None:
    """The person at the emulated arm, for `minarm calibrate`: lines on stdin, "home" (the
    arm to the model's home pose) or "jog JOINT [DEGREES]" (default 10), torque off."""
    names = emu.config.joint_names
    for line in sys.stdin:
        words = line.split()
        try:
            if words == ["home"]:
                emu.place_by_hand(emu.config.home)
            elif len(words) in (2, 3) and words[0] == "jog" and words[1] in names:
                degrees = float(words[2]) if words[2:] else 10.0
                emu.jog_by_hand(names.index(words[1]), math.radians(degrees))
            elif words:
                print(f"hands: 'home' or 'jog JOINT [DEG]' ({', '.join(names)})", file=sys.stderr)
                continue
            print(f"hands: {' '.join(words)}: done", file=sys.stderr)
        except ValueError as exc:
            print(f"hands: {exc}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    if args.baud <= 0:
        raise UsageError(f"--baud must be positive, got {args.baud}")
    for option, value, least in (
        ("--latency-ms", args.latency_ms, 0.0),
        ("--watchdog-ms", args.watchdog_ms, 1.0),
    ):
        if value is not None and not (math.isfinite(value) and value >= least):
            raise UsageError(f"{option} must be a finite number >= {least:g}, got {value}")
    board = args.protocol == BOARD_PROTOCOL
    plan = FaultPlan.parse(args.faults, BOARD if board else BUS)  # a ValueError: one line
    arm = PhysicsArm(build_scene(layout_from_args(args), check_reach=False))
    timing = {
        "baud": args.baud,
        "realistic": args.latency_ms is not None,
        "latency_ms": args.latency_ms or 0.0,
        "faults": plan,
        "seed": args.seed,
        "echo": args.echo,
    }
    emu: BoardEmulator | BusEmulator
    if board:
        emu = BoardEmulator(arm, args.link, watchdog_s=args.watchdog_ms / 1e3, **timing)
    else:
        emu = BusEmulator(arm, args.protocol, args.link, **timing)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        emu.request_stop()

    if not board:
        threading.Thread(target=_hands, args=(emu,), name="hands", daemon=True).start()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    what = "board" if board else f"{emu.config.n}-servo {args.protocol} bus"
    if args.json:
        doc = {"link": emu.port, "pty": emu.path, "baud": args.baud, "protocol": args.protocol}
        print(json.dumps(doc), flush=True)
    else:
        print(emu.port, flush=True)
        print(f"{what} emulator on {emu.path} ({args.baud} baud); Ctrl-C to stop", file=sys.stderr)
    try:
        emu.run_forever()
    finally:
        emu.stop()
    counters = emu.counters
    print(
        f"stopped: {counters.rx_frames} frames in, {emu.moves_executed} moves executed, "
        f"{counters.faults} faults injected",
        file=sys.stderr,
    )
    return 0
