"""`--cost arm-time`: the cost table the simulated arm measures for itself.

Entry (i, j) is the simulated time of a press at cell j right after a press at cell i: from
rest above i the arm presses i, then `Simulator.execute_cell(j)` lifts, transfers and
presses through the cell table's IK waypoints under the one cell-move rule of
`ik.trajectory`, until the tip has settled on j. That is what a move costs the arm in the
training loop. The table is scaled so that its mean over pairs of distinct cells equals
eq. 9's, which keeps rewards on one scale and the default v_b meaningful.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from learning.board import Board
from learning.task import scaled_to_eq9
from minarm_mj.scene import Scene
from minarm_mj.simulator import DEFAULT_CONTROL_HZ, DEFAULT_MOVE_TIME, Simulator

# Simulated time is a sum of physics steps; rounding to the nanosecond removes the float
# round-off that would make equal moves differ in their last bits.
TIME_DECIMALS = 9


class ArmTimeError(RuntimeError):
    """A move that did not end on the cell it was sent to: its time is no cost."""


def move_times(
    scene: Scene,
    move_time: float = DEFAULT_MOVE_TIME,
    control_hz: float = DEFAULT_CONTROL_HZ,
    on_row: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """(n, n) simulated seconds of every move between distinct cells (diagonal 0).

    2 n (n - 1) simulated presses; `on_row(i, n)` is called after each from-cell (progress).
    """
    sim = Simulator(scene, control_hz=control_hz, move_time=move_time)
    n = scene.layout.n_cells
    times = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            sim.rest_above(i)
            sim.execute_cell(i)
            move = sim.execute_cell(j)
            if move.touched != j or not move.settled:
                raise ArmTimeError(
                    f"the move from {scene.layout.cell_label(i)} to "
                    f"{scene.layout.cell_label(j)} ended on {move.touched} "
                    f"(settled: {move.settled}); no move time for it"
                )
            times[i, j] = round(move.move_time, TIME_DECIMALS)
        if on_row is not None:
            on_row(i, n)
    return times


def arm_time_cost(
    scene: Scene,
    *,
    move_time: float = DEFAULT_MOVE_TIME,
    control_hz: float = DEFAULT_CONTROL_HZ,
    on_row: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """The move-time table of the scene's board, scaled to eq. 9's mean."""
    board = Board(scene.layout.rows, scene.layout.cols)
    return scaled_to_eq9(move_times(scene, move_time, control_hz, on_row), board)
