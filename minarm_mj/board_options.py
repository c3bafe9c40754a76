"""Board options shared by the CLI commands (--rows, --cols, --pitch, --origin).

A layout is checked before any scene is built: at most `learning.board.MAX_CELLS` cells,
and every corner within the arm's reach (the sum of its link lengths from the first joint,
which no pose can exceed), so a board the arm cannot serve is refused at once instead of
after compiling (or, at 1000 x 1000, never finishing) a scene of it.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from learning.board import MAX_CELLS
from minarm_mj.cli import UsageError
from minarm_mj.scene import BoardLayout

_DEFAULT = BoardLayout()


def add_board_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("board")
    group.add_argument("--rows", type=int, default=_DEFAULT.rows, help="board rows (default 4)")
    group.add_argument("--cols", type=int, default=_DEFAULT.cols, help="board columns (default 2)")
    group.add_argument(
        "--pitch", type=float, default=_DEFAULT.pitch, help="cell pitch in metres (default 0.04)"
    )
    group.add_argument(
        "--origin",
        default=",".join(str(v) for v in _DEFAULT.origin),
        metavar="X,Y",
        help="board centre on the table, metres (default 0.22,0.0)",
    )


def layout_from_args(args: argparse.Namespace) -> BoardLayout:
    try:
        origin = tuple(float(v) for v in args.origin.split(","))
    except ValueError:
        raise UsageError(f"--origin must be X,Y in metres, got {args.origin!r}") from None
    if len(origin) != 2:
        raise UsageError(f"--origin must be X,Y in metres, got {args.origin!r}")
    return check_layout(BoardLayout(args.rows, args.cols, args.pitch, origin))  # type: ignore[arg-type]


def arm_reach() -> tuple[np.ndarray, float]:
    """The first joint's anchor and the most any pose reaches from it (metres)."""
    from ik.kinematics import Kinematics
    from minarm_mj.assets import ARM_XML

    kin = Kinematics.from_xml(ARM_XML)
    chain = np.vstack([kin.joint_anchors(kin.home), kin.fk(kin.home)])
    return chain[0], float(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum())


def check_layout(layout: BoardLayout) -> BoardLayout:
    """Refuse, in one line and before anything is built, a board no scene can serve."""
    if layout.n_cells > MAX_CELLS:
        raise UsageError(
            f"a {layout.rows}x{layout.cols} board has {layout.n_cells} cells; "
            f"boards hold at most {MAX_CELLS}"
        )
    base, reach = arm_reach()
    for r in (0, layout.rows - 1):
        for c in (0, layout.cols - 1):
            x = layout.origin[0] + ((layout.rows - 1) / 2 - r) * layout.pitch
            y = layout.origin[1] - (c - (layout.cols - 1) / 2) * layout.pitch
            distance = math.dist(base, (x, y, 0.0))
            if distance > reach:
                raise UsageError(
                    f"{layout.cell_label(r * layout.cols + c)} lies {distance:.3f} m from the "
                    f"arm's first joint; the arm reaches at most {reach:.3f} m"
                )
    return layout
