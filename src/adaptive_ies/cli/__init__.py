"""The ``adaptive-ies`` command line.

Each sub-command lives in a module of this package that defines ``register(subparsers)``; the
module adds its parser and sets ``func`` to a function ``(args) -> int``. Errors of the package's
own hierarchy become one readable line on stderr and exit status 2 (``--debug`` shows the
traceback).
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from ..exceptions import AdaptiveIESError

__all__ = ["main", "entry", "build_parser"]

#: Sub-command modules, in the order ``--help`` lists them.
COMMANDS = ("check", "simulate", "reproduce", "deploy", "tune", "identify", "montecarlo", "replay", "export_fmu",
            "plant", "run", "certs")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and status 2, like every other error
        self.exit(2, f"adaptive-ies: error: {message} (see --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Return the argument parser with every sub-command registered (or only the module ``only``)."""
    parser = _Parser(prog="adaptive-ies", description="Adaptive control (LQR + MRAC) for integrated energy systems.")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS if only is None else (only,):
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def _named_command(argv: Sequence[str]) -> str | None:
    """The module of the sub-command ``argv`` names (its first word not an option), None if none is named.

    Only that module is imported then: each one imports what its command needs at the top (the studies,
    the simulation), and a restarted ``adaptive-ies run`` should not wait for the others.
    """
    for word in argv:
        if not word.startswith("-"):
            name = word.replace("-", "_")
            return name if name in COMMANDS else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 success, 2 error)."""
    parser = build_parser(_named_command(sys.argv[1:] if argv is None else list(argv)))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a refused flag (status 2, its line printed) or --help (status 0)
        return exc.code if isinstance(exc.code, int) else 2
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


def entry() -> NoReturn:
    """The console script ``adaptive-ies`` and ``python -m adaptive_ies``: :func:`main`, then exit.

    The interpreter's own teardown (numba's, LLVM's and matplotlib's objects, module by module)
    would only delay the exit once the work is done. By then every output is
    written and closed, so the process runs the ``atexit`` handlers, flushes its streams and ends
    without that teardown. An exception :func:`main` does not handle ends the process as usual.
    """
    code = main()
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)  # CPython's; skipped elsewhere
    if run_exit_handlers is None:
        sys.exit(code)
    run_exit_handlers()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more to write
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
