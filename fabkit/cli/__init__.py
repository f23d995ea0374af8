"""The ``fabkit`` command line.

Subcommands come from the modules listed in :data:`COMMANDS` and from packages
that declare an entry point in the group ``fabkit.commands`` (``scans`` adds
``fabkit scan`` this way, so ``fabkit`` never imports ``scans``). Each provider
is a callable ``register(subparsers)`` that adds one parser with
``set_defaults(func=run)``; ``run(args)`` returns the exit code. A provider
that fails to load is reported as a warning and its command is missing; the
others still work.

Every expected failure (:class:`solver.FabkitError`, :class:`OSError`) becomes
one line ``error: FILE: what is wrong`` on stderr; a traceback means a bug.
The exit codes are in :func:`main`.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import select
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from typing import NoReturn

from solver import FabkitError
from solver.command import QUIET_HELP, Terminated, sigterm_raises
from solver.progress import set_quiet

from .. import __version__

#: fabkit's own subcommand modules, in the order ``fabkit -h`` lists them.
COMMANDS: tuple[str, ...] = (
    "fabkit.cli.demo",
    "fabkit.cli.generate",
    "fabkit.cli.check",
    "fabkit.cli.solve",
    "fabkit.cli.convert",
    "fabkit.cli.export",
    "fabkit.cli.design",
    "fabkit.cli.deploy",
    "fabkit.cli.batch",
)

#: The exit codes of :func:`main` (also those of every subcommand).
EXIT_OK = 0
EXIT_FAILED = 1  # measured, not a C-mesh / did not converge / out of tolerance
EXIT_ERROR = 2  # bad input or environment (a one-line error on stderr)
EXIT_INTERRUPTED = 130  # SIGINT (128 + 2)
EXIT_TERMINATED = 143  # SIGTERM (128 + 15)
EXIT_BROKEN_PIPE = 141  # stdout closed by the reader (128 + SIGPIPE), no message

Register = Callable[[argparse._SubParsersAction], None]

log = logging.getLogger("fabkit")


def _providers(problems: list[str]) -> list[Register]:
    """fabkit's commands and the plugins'; a plugin that fails to load is left out
    and described in ``problems``."""
    found: list[Register] = [importlib.import_module(m).register for m in COMMANDS]
    for ep in sorted(entry_points(group="fabkit.commands"), key=lambda e: e.name):
        try:
            found.append(ep.load())
        except Exception as exc:  # a broken plugin must not take `fabkit check` down with it
            problems.append(
                f"warning: command {ep.name!r} ({ep.value}) is unavailable: "
                f"{type(exc).__name__}: {exc}"
            )
    return found


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error of every other bad input: a bad option is
    ``PROG: error: what (PROG -h: the options)`` and exit 2, not the usage block and
    then the line (the subcommands' parsers are of this class too)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_ERROR, f"{self.prog}: error: {message} ({self.prog} -h: the options)\n")


def build_parser(problems: list[str] | None = None) -> argparse.ArgumentParser:
    """The full argument parser (all subcommands that load registered; the failures
    of those that do not are appended to ``problems``)."""
    parser = _Parser(
        prog="fabkit",
        description="Design, fabricate and measure deployable strip structures (C-meshes).",
    )
    parser.add_argument("--version", action="version", version=f"fabkit {__version__}")
    parser.add_argument("-q", "--quiet", action="store_true", help=QUIET_HELP)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for register in _providers([] if problems is None else problems):
        register(sub)
    return parser


def _setup_logging(quiet: bool, verbose: bool) -> None:
    """Log lines on stderr; Python warnings (numpy's RuntimeWarnings among them) are
    logged too (logger ``py.warnings``) and shown only with ``--verbose``: what went
    wrong reaches the user as the one-line error."""
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    # third-party chatter stays at warnings
    for name in ("ezdxf", "matplotlib", "PIL", "OCP", "cadquery"):
        logging.getLogger(name).setLevel(max(level, logging.WARNING))
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.DEBUG if verbose else logging.CRITICAL)
    set_quiet(quiet)


def _stdout_closed() -> bool:
    """True when the reader of stdout has gone (a closed pipe: ``| head -c 10``)."""
    try:
        fd = sys.__stdout__.fileno() if sys.__stdout__ is not None else 1
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so the flush at exit cannot fail a second time."""
    with open(os.devnull, "w") as null:  # noqa: PTH123 - a file descriptor is wanted
        try:
            os.dup2(null.fileno(), sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):  # stdout replaced by a non-file
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115, PTH123


def _error_line(exc: BaseException) -> str:
    """The one line ``error: ...`` for an expected failure."""
    if isinstance(exc, OSError) and not isinstance(exc, FabkitError):
        where = f"{exc.filename}: " if exc.filename else ""
        return f"error: {where}{exc.strerror or exc}"
    return f"error: {exc}"


def _run(args: argparse.Namespace) -> int:
    """The subcommand, stdout flushed inside (a closed pipe surfaces here, not at exit)."""
    code = int(args.func(args))
    sys.stdout.flush()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code.

    Exit codes
    ----------
    0
        Success.
    1
        Measured, and the answer is no: not a C-mesh within ``--tol`` (``check``),
        the solver did not converge (``solve``), out of tolerance (``scan analyze``).
    2
        Bad input or environment: a one-line ``error: FILE: what is wrong`` on
        stderr (malformed or extreme file, bad option, an output that cannot be
        written, a full disk). Nothing was written.
    130, 143
        Interrupted by SIGINT (Ctrl-C) or SIGTERM: the temporary files and
        staging folders of the outputs were removed, outputs are as before.
    141
        stdout was closed by its reader (``fabkit check M --json | head -c 10``):
        no message, as for a Unix tool ended by SIGPIPE (128 + 13), and not 0
        because the output was cut short. The commands print after their files
        are written, so those are complete.

    ``--json`` output is strict JSON (RFC 8259: an undefined value is ``null``,
    never ``NaN`` or ``Infinity``). Python warnings go to the log and are shown
    with ``--verbose`` only.
    """
    problems: list[str] = []
    parser = build_parser(problems)
    for line in problems:  # a warning: shown with --quiet too, before argparse may exit
        print(line, file=sys.stderr)
    args = parser.parse_args(argv)
    quiet = bool(getattr(args, "quiet", False))
    _setup_logging(quiet, bool(args.verbose))
    try:
        with sigterm_raises():
            return _run(args)
    except BrokenPipeError as exc:  # an OSError: caught before the others
        if exc.errno == errno.EPIPE and _stdout_closed():
            _quiet_stdout()
            return EXIT_BROKEN_PIPE
        print(_error_line(exc), file=sys.stderr)
        return EXIT_ERROR
    except (FabkitError, OSError) as exc:
        print(_error_line(exc), file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        print(f"error: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    finally:
        logging.captureWarnings(False)  # main may run in a notebook or a test: leave it as found


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
