"""The ``tumbler`` command line.

Each capability lives in its own module with a ``register(subparsers)``
function that adds one subcommand and sets ``func`` to the handler. Modules
import their heavy dependencies (numba, matplotlib, dask) inside the handler,
so ``tumbler --help`` stays fast. Only working subcommands are listed in
:data:`COMMAND_MODULES`.

A :class:`~tumblerlab.errors.TumblerError` (a user's mistake) or an operating-system
error on a user's file (missing, read-only, disk full) ends the command with a
one-line message on stderr and exit status 2; a command that ran but whose output
cannot serve (no frame found, no complete circulation) prints a warning line and
exits with :data:`EXIT_USELESS` (3); an interrupted command exits with 130. A usage
error (an unknown option, a missing argument, a value of the wrong type or range) is
one line too, naming the option, the value and what was expected, and exits with 2
(:class:`OneLineParser`). When
the reader of the output goes away (``tumbler info T.h5 | head``) the command stops
quietly with status 1, as Python's documentation on SIGPIPE recommends.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

from tumblerlab._version import __version__
from tumblerlab.errors import TumblerError

#: Exit status of a command that ran but whose output cannot serve (documented per command
#: in README.md): every frame lost, no complete circulation.
EXIT_USELESS = 3

#: Modules that each register one subcommand, in the order ``--help`` lists them.
COMMAND_MODULES = [
    "tumblerlab.app.cli.info",
    "tumblerlab.app.cli.export",
    "tumblerlab.app.cli.import_dumps",
    "tumblerlab.app.cli.sim",
    "tumblerlab.app.cli.circulations",
    "tumblerlab.app.cli.compare",
    "tumblerlab.app.cli.batch",
    "tumblerlab.app.cli.track",
    "tumblerlab.app.cli.demo",
    "tumblerlab.app.cli.study",
]


#: argparse's own words for a value its ``type`` refused, and what they expected.
_TYPE_WORDS = {"int": "an integer", "float": "a number"}


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (status 2).

    argparse prints its usage block before the message; here the message stands alone
    and points to ``--help``. A value refused by a plain ``type=int``/``float`` reads
    ``argument --every: 'x': expected an integer`` (argparse: ``invalid int value``).
    Subcommand parsers inherit the class (``add_subparsers`` uses the parent's).
    """

    def error(self, message):
        message = " ".join(str(message).split())
        message = re.sub(r"invalid (\S+) value: (.*)$",
                         lambda m: f"{m.group(2)}: expected "
                                   f"{_TYPE_WORDS.get(m.group(1), 'a valid value')}",
                         message)
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="tumbler",
        description="tumblerlab: X-ray tracer tracking, DEM simulation and comparison "
                    "of rotating-tumbler flows (SI units, tumbler frame: x along the axis, z up).",
    )
    parser.add_argument("--version", action="version", version=f"tumblerlab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(sub)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``tumbler`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        result = args.func(args)
        sys.stdout.flush()      # a closed pipe shows here, not at interpreter exit
    except BrokenPipeError:
        _stdout_to_devnull()
        return 1
    except TumblerError as exc:
        print(f"tumbler {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:      # a user's file or disk: missing, read-only, full, a folder
        where = exc.filename if exc.filename is not None else ""
        if getattr(exc, "filename2", None):
            where = f"{where} -> {exc.filename2}"
        why = exc.strerror or " ".join(str(exc).split())
        print(f"tumbler {args.command}: error: {where}{': ' if where else ''}{why}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tumbler {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


def _stdout_to_devnull():
    """Point stdout at devnull so the interpreter's final flush cannot raise again
    (https://docs.python.org/3/library/signal.html#note-on-sigpipe)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):   # stdout is not a real file (a test's capture)
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
