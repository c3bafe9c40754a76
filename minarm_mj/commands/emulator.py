"""`minarm emulator`: the MiniARM board's firmware on a pseudo-terminal, until SIGINT/SIGTERM.

The arm's joints, limits, servo speeds and home pose come from the MJCF; the touch event
fires when the tip reaches the board's surface height.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from types import FrameType

import mujoco

from hw_bridge.bridge import ArmConfig, arm_config_from_kinematics
from hw_bridge.emulator import DeviceEmulator
from hw_bridge.faults import FaultPlan
from ik.kinematics import Kinematics
from minarm_mj.assets import ARM_XML
from minarm_mj.cli import UsageError
from minarm_mj.scene import CELL_THICKNESS, TIP_GEOM

NAME = "emulator"
HELP = "Run the board emulator on a pty (prints the port path; stop with Ctrl-C or SIGTERM)."
DEFAULT_LINK = "/tmp/minarm-emulator"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--link",
        default=DEFAULT_LINK,
        metavar="PATH",
        help=f"stable symlink to the pty ({DEFAULT_LINK})",
    )
    parser.add_argument(
        "--faults",
        default="",
        metavar="SPEC",
        help="fault injection by frame count, e.g. 'drop_tx@5,vanish@30:0.2' or 'every=20,seed=1'",
    )
    parser.add_argument("--baud", type=int, default=1_000_000, help="the firmware's baud rate")
    parser.add_argument(
        "--latency-ms",
        type=float,
        default=None,
        metavar="L",
        help="simulate baud pacing and this USB latency each way (default: off, pty speed)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of boot ids and noise")
    parser.add_argument("--watchdog-ms", type=float, default=500.0, help="host silence limit")
    parser.add_argument("--lag-ms", type=float, default=0.0, help="servo lag time constant")
    parser.add_argument("--noise-urad", type=float, default=0.0, help="measurement noise (sd)")
    parser.add_argument("--echo", action="store_true", help="echo received bytes (half duplex)")
    parser.add_argument("--json", action="store_true", help="print the port paths as JSON")


def model_arm_config() -> ArmConfig:
    """Everything from the MJCF: joints via ik.kinematics, touch radius from the tip geom."""
    model = mujoco.MjModel.from_xml_path(str(ARM_XML))
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TIP_GEOM)
    radius = float(model.geom_size[tip][0]) if tip >= 0 else 1e-3
    return arm_config_from_kinematics(
        Kinematics.from_model(model), board_z=CELL_THICKNESS, touch_tolerance=radius
    )


def run(args: argparse.Namespace) -> int:
    if args.baud <= 0:
        raise UsageError(f"--baud must be positive, got {args.baud}")
    for option, value, least in (
        ("--latency-ms", args.latency_ms, 0.0),
        ("--watchdog-ms", args.watchdog_ms, 1.0),
        ("--lag-ms", args.lag_ms, 0.0),
        ("--noise-urad", args.noise_urad, 0.0),
    ):
        if value is not None and not (math.isfinite(value) and value >= least):
            raise UsageError(f"{option} must be a finite number >= {least:g}, got {value}")
    plan = FaultPlan.parse(args.faults)  # FaultSpecError is a ValueError: one-line error
    emu = DeviceEmulator(
        model_arm_config(),
        args.link,
        baud=args.baud,
        realistic=args.latency_ms is not None,
        latency_ms=args.latency_ms or 0.0,
        faults=plan,
        seed=args.seed,
        watchdog_s=args.watchdog_ms / 1e3,
        lag_s=args.lag_ms / 1e3,
        noise_urad=args.noise_urad,
        echo=args.echo,
    )

    def on_signal(signum: int, frame: FrameType | None) -> None:
        emu.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.json:
        print(json.dumps({"link": emu.port, "pty": emu.path, "baud": args.baud}), flush=True)
    else:
        print(emu.port, flush=True)
        print(f"emulator on {emu.path} ({args.baud} baud); Ctrl-C to stop", file=sys.stderr)
    try:
        emu.run_forever()
    finally:
        emu.stop()
    counters = emu.counters
    print(
        f"stopped: {counters.rx_frames} frames in, {len(emu.record)} moves executed, "
        f"{counters.faults} faults injected",
        file=sys.stderr,
    )
    return 0
