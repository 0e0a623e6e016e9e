"""The ``adaptive-ies`` command line.

Each sub-command lives in a module of this package that defines ``register(subparsers)``; the
module adds its parser and sets ``func`` to a function ``(args) -> int``. Errors of the package's
own hierarchy become one readable line on stderr and exit status 2 (``--debug`` shows the
traceback).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ..exceptions import AdaptiveIESError

__all__ = ["main", "build_parser"]

#: Sub-command modules, in the order ``--help`` lists them.
COMMANDS = ("check", "simulate", "reproduce", "deploy", "tune", "identify", "montecarlo", "replay")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and status 2, like every other error
        self.exit(2, f"adaptive-ies: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every sub-command registered."""
    parser = _Parser(prog="adaptive-ies", description="Adaptive control (LQR + MRAC) for integrated energy systems.")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 success, 2 error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (AdaptiveIESError, OSError) as exc:
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"adaptive-ies: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("adaptive-ies: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
