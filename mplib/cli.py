"""The ``mplib`` command line.

Each subcommand lives beside the code it drives and exposes ``register(subparsers)``,
which adds its parser and sets ``func`` to a callable ``(args) -> int``. Any
:class:`~mplib.errors.MplibError` (and file-system errors) become one line on stderr
and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from mplib.errors import MplibError

# (module, description) of every subcommand group; imported lazily so that
# `mplib --help` stays fast and a broken optional module cannot break the others.
_COMMAND_MODULES: tuple[str, ...] = (
    "mplib._cli_inspect",
    "mplib._cli_learn",
    "mplib._cli_plot",
    "sim._cli",
    "planner._cli",
)


class _Parser(argparse.ArgumentParser):
    """Argument parser whose usage errors exit with code 2 in one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """Build the parser with every available subcommand."""
    parser = _Parser(
        prog="mplib",
        description="Learn driving motion primitives from vehicle logs and plan with them in highway-env.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and name.startswith(exc.name):
                continue  # subcommand module not present in this build
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code."""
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
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        sys.stderr.write(f"mplib {args.command}: error: {exc.filename}: {exc.strerror}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
