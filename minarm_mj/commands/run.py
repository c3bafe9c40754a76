"""`minarm run`: the main job. Until training exists: build the default scene, solve IK for
every cell, move the simulated arm through all cells and write a PNG of the scene."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from minarm_mj.board_options import add_board_arguments, layout_from_args
from minarm_mj.render import render_png
from minarm_mj.scene import build_scene
from minarm_mj.simulator import Simulator

NAME = "run"
HELP = "Build the scene, move the simulated arm through every cell and save a PNG of it."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", default="out/scene.png", help="PNG to write (default out/scene.png)"
    )
    parser.add_argument("--move-time", type=float, default=1.0, help="seconds per move")
    parser.add_argument("--json", action="store_true", help="print a JSON summary")
    add_board_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if not args.move_time > 0:
        raise ValueError(f"--move-time must be positive, got {args.move_time}")
    started = time.perf_counter()
    scene = build_scene(layout_from_args(args))
    table = scene.cell_table
    assert table is not None
    sim = Simulator(scene)
    errors = []
    for i in range(scene.layout.n_cells):
        sim.move_to(table.hover[i], args.move_time)
        pressed = sim.move_to(table.touch[i], args.move_time / 2)
        errors.append(float(np.linalg.norm((pressed.tip - table.touch_targets[i])[:2]) * 1e3))
        scene.set_cell_black(i, True)  # mark each visited cell
        print(f"cell {i}: tip xy error {errors[-1]:.2f} mm", file=sys.stderr)
        sim.move_to(table.hover[i], args.move_time / 2)
    path = render_png(scene, Path(args.out))
    summary = {
        "cells": scene.layout.n_cells,
        "ik_error_mm_max": float(table.error_mm.max()),
        "tip_xy_error_mm_max": max(errors),
        "sim_time_s": float(scene.data.time),
        "wall_time_s": time.perf_counter() - started,
        "png": str(path),
    }
    print(json.dumps(summary) if args.json else f"wrote {path}")
    return 0
