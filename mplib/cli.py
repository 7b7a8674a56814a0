"""The ``mplib`` command line.

Subcommands are found through the ``mplib.commands`` entry points (see ``pyproject.toml``): each names a
``register(subparsers)`` function beside the code it drives, which adds its parsers and sets ``func`` to a
callable ``(args) -> int``. The core therefore never names the layers above it, and building the parser
imports no heavy dependency: handlers import what they need when they run, so ``mplib --help``,
``mplib --version`` and usage errors load none of highway-env, gymnasium, scikit-learn, scipy or matplotlib.

The contract every command keeps (helpers in :mod:`mplib._cliutil`): any :class:`~mplib.errors.MplibError`,
file-system error or usage error becomes one line on stderr and exit code 2, never a traceback (with ``--json``
also one JSON object ``{"error": {...}}`` on stdout); Ctrl-C at any moment, imports included, exits 130 with the
one line ``mplib: interrupted``; dependency warnings are recorded, not printed (see
:func:`mplib._cliutil.notes`).
"""

# Ctrl-C before main() runs (while Python imports this module and argparse) must not print a traceback either:
# until main() takes over, SIGINT writes the one line and exits 130 at once. Nothing needs cleaning up yet.
import os as _os
import signal as _signal
import sys as _sys


def _early_interrupt(signum: int, frame: object) -> None:  # pragma: no cover - timing dependent
    _os.write(2, b"mplib: interrupted\n")
    _os._exit(130)


# Only when this module *is* the program (``python -m mplib.cli`` or the ``mplib`` console script): importing it
# from Python code must not change that process's Ctrl-C.
_IS_PROGRAM = __name__ == "__main__" or _os.path.basename(_sys.argv[0] if _sys.argv else "") in ("mplib",
                                                                                               "mplib.exe")
if _IS_PROGRAM and _signal.getsignal(_signal.SIGINT) is _signal.default_int_handler:
    _signal.signal(_signal.SIGINT, _early_interrupt)

import argparse  # noqa: E402 - after the signal handler on purpose
from collections.abc import Sequence  # noqa: E402

__all__ = ["main", "build_parser"]

COMMAND_GROUP = "mplib.commands"


class _UsageError(Exception):
    """Raised by :class:`_Parser` instead of exiting, so that ``main`` reports it once."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """Argument parser whose usage errors become one line and exit code 2 (via :class:`_UsageError`)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _UsageError(self.prog, message)


def build_parser() -> argparse.ArgumentParser:
    """Build the parser with every subcommand registered under the ``mplib.commands`` entry points."""
    from importlib.metadata import entry_points

    from mplib import __version__

    parser = _Parser(
        prog="mplib",
        description="Learn driving motion primitives from vehicle logs and plan with them in highway-env. "
                    "Exit codes: 0 success, 2 bad input (one line on stderr), 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"mplib {__version__}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        ep.load()(sub)
    return parser


def _command_of(argv: Sequence[str]) -> str:
    return next((a for a in argv if not a.startswith("-")), "mplib")


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in the chain of causes of ``exc``."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def _interrupted(argv: Sequence[str] | None) -> int:
    """Report an interrupt on one line and return (or, for the process's own command line, exit with) 130."""
    _sys.stderr.write("mplib: interrupted\n")
    if argv is None:
        # Every cleanup (temporary files) ran while the exception unwound. Exit now: an interrupt that hit
        # a compiled module's init leaves CPython's "unhandled KeyboardInterrupt" flag set, which would make
        # a normal exit kill the process with SIGINT (status -2) despite the 130 returned here.
        for stream in (_sys.stdout, _sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        _os._exit(130)
    return 130


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (0, 2 or 130)."""
    if _signal.getsignal(_signal.SIGINT) is _early_interrupt:
        _signal.signal(_signal.SIGINT, _signal.default_int_handler)  # from here on: KeyboardInterrupt, cleanups
    args_list = list(_sys.argv[1:] if argv is None else argv)
    want_json = "--json" in args_list
    command = _command_of(args_list)
    try:
        from mplib import _cliutil
        from mplib.errors import MplibError

        with _cliutil.recorded_warnings():  # dependency warnings never reach stderr (see _cliutil.notes)
            try:
                parser = build_parser()
                args = parser.parse_args(args_list)
            except _UsageError as exc:
                _sys.stderr.write(f"{exc.prog}: error: {exc}\n")
                if want_json:
                    _sys.stdout.write(_cliutil.error_json(command, exc, "usage") + "\n")
                return _cliutil.EXIT_ERROR
            if not getattr(args, "func", None):
                parser.print_help()
                return 0
            command = " ".join(c for c in (args.command, getattr(args, "library_command", None),
                                            getattr(args, "figure", None)) if c)
            try:
                return int(args.func(args) or 0)
            except MplibError as exc:
                message, kind = str(exc), type(exc).__name__
            except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError,
                    FileExistsError) as exc:
                message, kind = f"{exc.filename}: {exc.strerror}", type(exc).__name__
            except _UsageError as exc:  # a handler's own sub-parser
                message, kind = str(exc), "usage"
        _sys.stderr.write(f"mplib {command}: error: {message}\n")
        if want_json:
            _sys.stdout.write(_cliutil.error_json(command, message, kind) + "\n")
        return _cliutil.EXIT_ERROR
    except KeyboardInterrupt:
        return _interrupted(argv)
    except BrokenPipeError:  # `mplib inspect | head`: the reader left; not an error of ours
        try:
            _sys.stdout = open(_os.devnull, "w")  # noqa: SIM115 - silence the flush at exit
        except OSError:
            pass
        return 0
    except Exception as exc:  # an interrupt the interpreter wrapped (a Ctrl-C inside a class body's __set_name__)
        if not _caused_by_interrupt(exc):
            raise
        return _interrupted(argv)
    finally:
        if argv is None:  # the process's own command line: a Ctrl-C while Python shuts down must not kill it
            _signal.signal(_signal.SIGINT, _signal.SIG_IGN)  # with -2 and no word (the work is done by now)


if __name__ == "__main__":
    raise SystemExit(main())
