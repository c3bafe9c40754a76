"""The `minarm` command: one sub-command per module in `minarm_mj.commands`.

Each command module defines NAME, HELP, `add_arguments(parser)` and `run(args) -> int`, so a
room adds a command without touching this file. User mistakes surface as one line and exit
code 2; set MINARM_DEBUG=1 to see the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence
from types import ModuleType

import minarm_mj.commands as commands_pkg


class UsageError(Exception):
    """A bad input from the user: reported in one line, exit code 2."""


EXIT_USAGE = 2


def _command_modules() -> list[ModuleType]:
    names = sorted(m.name for m in pkgutil.iter_modules(commands_pkg.__path__))
    return [importlib.import_module(f"{commands_pkg.__name__}.{n}") for n in names]


class _Parser(argparse.ArgumentParser):
    """argparse already exits 2 on bad options; keep its message to one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="minarm",
        description="MiniARM checkerboard learning: simulate, learn, render, replay.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in _command_modules():
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (UsageError, ValueError, OSError) as exc:
        if os.environ.get("MINARM_DEBUG"):
            raise
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"minarm {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"minarm {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # `python -m minarm_mj.cli`: run the package's module, so that the commands' UsageError
    # (imported from minarm_mj.cli) is the class `main` catches, not this copy's.
    from minarm_mj.cli import main as package_main

    sys.exit(package_main())
