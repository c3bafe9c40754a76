"""`minarm model`: what the compiled scene contains, or the scene as standalone MJCF."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from minarm_mj.board_options import add_board_arguments, layout_from_args
from minarm_mj.cli import UsageError
from minarm_mj.scene import CAMERA, Scene, build_scene

NAME = "model"
HELP = "Show the arm and board model (--info) or export it as standalone MJCF (--export)."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--info", action="store_true", help="describe the board and the arm")
    parser.add_argument("--export", metavar="PATH", help="write the compiled scene as MJCF XML")
    parser.add_argument("--json", action="store_true", help="print --info as one JSON document")
    add_board_arguments(parser)


def info(scene: Scene) -> dict[str, object]:
    layout, kin = scene.layout, scene.kin
    return {
        "rows": layout.rows,
        "cols": layout.cols,
        "pitch": layout.pitch,
        "board_origin": [*layout.origin, float(scene.cell_centres[0, 2])],
        "cell_centres": scene.cell_centres.tolist(),
        "joints": [
            {"name": n, "lower": float(lo), "upper": float(hi), "velocity_limit": float(v)}
            for n, lo, hi, v in zip(
                kin.joint_names, kin.lower, kin.upper, kin.velocity_limit, strict=True
            )
        ],
        "home": kin.home.tolist(),
        "tip_site": kin.tip_site,
        "camera": CAMERA,
    }


def run(args: argparse.Namespace) -> int:
    if not (args.info or args.export):
        raise UsageError("give --info and/or --export PATH")
    if args.export and Path(args.export).is_dir():
        raise UsageError(f"--export needs a file name, {args.export} is a folder")
    scene = build_scene(layout_from_args(args))
    if args.export:
        path = scene.export(args.export)
        print(f"wrote {path}", file=sys.stderr)
    if args.info:
        doc = info(scene)
        if args.json:
            print(json.dumps(doc))
        else:
            print(f"board {doc['rows']}x{doc['cols']}, pitch {doc['pitch']} m")
            for joint in doc["joints"]:  # type: ignore[attr-defined]
                print(f"  {joint['name']:16s} [{joint['lower']:+.3f}, {joint['upper']:+.3f}] rad")
    return 0
