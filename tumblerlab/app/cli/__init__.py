"""The ``tumbler`` command line.

Each capability lives in its own module with a ``register(subparsers)``
function that adds one subcommand and sets ``func`` to the handler. Modules
import their heavy dependencies (numba, matplotlib, dask) inside the handler,
so ``tumbler --help`` stays fast. Only working subcommands are listed in
:data:`COMMAND_MODULES`.

A :class:`~tumblerlab.errors.TumblerError` (a user's mistake) ends the command
with a one-line message on stderr and exit status 2; an interrupted command
exits with 130.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tumblerlab._version import __version__
from tumblerlab.errors import TumblerError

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    except TumblerError as exc:
        print(f"tumbler {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"tumbler {args.command}: error: {exc.filename or ''}: {exc.strerror}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tumbler {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
