"""Task-variant options shared by the CLI commands: --cost-table, --cost, --slip.

They build a `learning.task.Task`; `--cost arm-time` measures the table on the simulated arm
(`minarm_mj.arm_time`, about 0.6 s for 4 x 2 and 7 s for 5 x 5), printing progress on stderr.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from learning.board import Board
from learning.task import Task, read_cost_table
from minarm_mj.cli import UsageError
from minarm_mj.scene import BoardLayout, build_scene
from minarm_mj.simulator import DEFAULT_CONTROL_HZ, DEFAULT_MOVE_TIME

COSTS = ("eq9", "arm-time")


def add_task_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("task variants")
    group.add_argument(
        "--cost-table",
        metavar="FILE.csv",
        help="costs of moves onto black cells: n lines of n numbers (n = rows*cols; line = "
        "from cell, column = to cell, row-major; diagonal ignored); white cells cost v_b",
    )
    group.add_argument(
        "--cost",
        choices=COSTS,
        help="eq9: squared step (default); arm-time: the simulated arm's move time between "
        "every pair of cells, scaled to eq. 9's mean",
    )
    group.add_argument(
        "--slip",
        type=float,
        metavar="P",
        help="each real action lands on a random 4-neighbour of its target with "
        "probability P (default 0)",
    )


def task_from_args(
    args: argparse.Namespace,
    board: Board,
    v_b: float | None = None,
    *,
    layout: BoardLayout | None = None,
    move_time: float = DEFAULT_MOVE_TIME,
    control_hz: float = DEFAULT_CONTROL_HZ,
) -> Task:
    """The task the options describe (eq. 9 and no slip when none is given)."""
    if args.cost_table is not None and args.cost is not None:
        raise UsageError(f"give --cost-table or --cost {args.cost}, not both (the table is a cost)")
    slip = 0.0 if args.slip is None else args.slip
    if not (math.isfinite(slip) and 0.0 <= slip < 1.0):
        raise UsageError(f"--slip must lie in [0, 1), got {slip}")
    cost, source = None, None
    if args.cost_table is not None:
        cost, source = read_cost_table(args.cost_table, board), "table"
    elif args.cost == "arm-time":
        cost, source = arm_time_table(board, layout, move_time, control_hz), "arm-time"
    return Task.make(board, v_b, cost=cost, slip=slip, cost_source=source)


def arm_time_table(
    board: Board, layout: BoardLayout | None, move_time: float, control_hz: float
) -> np.ndarray:
    from minarm_mj.arm_time import arm_time_cost  # builds a scene: import only when asked

    layout = layout or BoardLayout(board.rows, board.cols)
    if (layout.rows, layout.cols) != (board.rows, board.cols):
        raise UsageError(f"the arm's board is {layout.rows}x{layout.cols}, not the task's")

    def progress(i: int, n: int) -> None:
        if sys.stderr.isatty():
            print(f"\rarm-time: moves from cell {i + 1}/{n} measured", end="", file=sys.stderr)
        if i + 1 == n:
            print(f"\rarm-time: the moves between all {n} cells measured", file=sys.stderr)

    return arm_time_cost(
        build_scene(layout),
        move_time=move_time,
        control_hz=control_hz,
        on_row=progress,
    )
