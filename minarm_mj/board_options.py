"""Board options shared by the CLI commands (--rows, --cols, --pitch, --origin)."""

from __future__ import annotations

import argparse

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
    return BoardLayout(args.rows, args.cols, args.pitch, origin)  # type: ignore[arg-type]
