"""The ``mplib`` command line.

Subcommands are found through the ``mplib.commands`` entry points (see ``pyproject.toml``): each names a
``register(subparsers)`` function beside the code it drives, which adds its parsers and sets ``func`` to a
callable ``(args) -> int``. The core therefore never names the layers above it, and building the parser
imports no heavy dependency: handlers import what they need when they run, so ``mplib --help``,
``mplib --version`` and usage errors load none of highway-env, gymnasium, scikit-learn, scipy or matplotlib.

Any :class:`~mplib.errors.MplibError` (and file-system errors) become one line on stderr and exit code 2,
never a traceback; Ctrl-C exits 130 with one line.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

from mplib import __version__
from mplib.errors import MplibError

__all__ = ["main", "build_parser"]

COMMAND_GROUP = "mplib.commands"


class _Parser(argparse.ArgumentParser):
    """Argument parser whose usage errors exit with code 2 in one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """Build the parser with every subcommand registered under the ``mplib.commands`` entry points."""
    parser = _Parser(
        prog="mplib",
        description="Learn driving motion primitives from vehicle logs and plan with them in highway-env.",
    )
    parser.add_argument("--version", action="version", version=f"mplib {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        ep.load()(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        try:
            return int(args.func(args) or 0)
        except MplibError as exc:
            sys.stderr.write(f"mplib {args.command}: error: {exc}\n")
            return 2
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
            sys.stderr.write(f"mplib {args.command}: error: {exc.filename}: {exc.strerror}\n")
            return 2
    except KeyboardInterrupt:
        sys.stderr.write("mplib: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
