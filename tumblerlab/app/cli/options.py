"""Command-line options that several subcommands share, built in one place.

One vocabulary for every subcommand:

- ``-o/--output`` through :func:`add_output`: a missing folder (the output folder, or
  the folder a file goes into) is created, and ``--help`` says so;
- ``--no-progress`` (:func:`add_progress`) on every long-running subcommand;
- ``--threads`` where it computes and ``--duration`` where it simulates
  (:func:`add_run_options`), declared once in
  :data:`tumblerlab.app.pipelines.options.RUN`;
- the circulation, report and tracking options, built from the option sets of
  :mod:`tumblerlab.app.pipelines.options` (the same mapping checks a batch file), so
  ``tumbler circulations``, ``compare``, ``track`` and ``batch`` set the option
  dataclasses the same way.

Nothing here imports numba, pandas or matplotlib: ``tumbler --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tumblerlab.app.pipelines import options as _opts
from tumblerlab.config import describe
from tumblerlab.errors import TumblerError

__all__ = ["add_output", "output_path", "add_progress", "add_run_options", "run_values",
           "use_threads", "check_output_free",
           "add_option_set", "option_values", "add_circulation_options",
           "circulation_options", "print_warnings", "rotation_line"]

#: What every ``-o`` help says about a missing folder.
CREATES = "missing folders are created"


def output_path(kind: str):
    """An argparse ``type`` for an output path that creates its missing folder(s).

    ``kind`` is ``"file"`` (the parent folder is created) or ``"folder"`` (the folder
    itself). A path that exists as the other kind, or a folder that cannot be created,
    is a user's mistake: one line, exit status 2.
    """
    if kind not in ("file", "folder"):
        raise ValueError(f"kind must be 'file' or 'folder', not {kind!r}")

    def convert(text: str) -> str:
        path = Path(text)
        folder = path if kind == "folder" else path.parent
        if kind == "file" and path.is_dir():
            raise argparse.ArgumentTypeError(f"{path} is a folder; expected a file name")
        if kind == "folder" and path.exists() and not path.is_dir():
            raise argparse.ArgumentTypeError(f"{path} is a file; expected a folder")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise argparse.ArgumentTypeError(f"cannot create the folder {folder} "
                                             f"({exc.strerror or exc})") from None
        return text

    convert.__name__ = f"output {kind}"       # argparse names the type in its messages
    return convert


def add_output(p, kind: str, what: str, *, metavar=None, required=True, default=None,
               flags=("-o", "--output"), dest=None):
    """``-o/--output``: an output ``"file"`` or ``"folder"``; missing folders are created."""
    kw = {"dest": dest} if dest else {}
    p.add_argument(*flags, type=output_path(kind), metavar=metavar, required=required,
                   default=default, help=f"{what} ({CREATES})", **kw)


def check_output_free(path, command: str) -> None:
    """Refuse an output that another live process is writing, before any work starts.

    A lock left by a dead writer (:class:`tumblerlab.outputs.OutputLock`: the kernel
    dropped its ``flock``) is cleared, with one note line on stderr naming its pid, its
    host and the lock file, so that nothing is cleared silently.

    Raises
    ------
    tumblerlab.outputs.OutputLockedError
        The output is being written (one line naming the holder).
    """
    from tumblerlab.outputs import OutputLock

    lock = OutputLock(path).acquire()
    lock.release()
    if lock.took_over:
        print(f"tumbler {command}: note: cleared the stale lock {lock.lock_file} of "
              f"{lock.took_over}, which is no longer running (its run stopped without "
              f"releasing {path})", file=sys.stderr, flush=True)


def add_progress(p):
    """``--no-progress``: hide progress bars (``args.no_progress``)."""
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")


def _checked(option, cast):
    """An argparse ``type`` that casts and checks a value against its declaration."""
    def convert(text: str):
        try:
            return _opts.check_given(option, cast(text))
        except (ValueError, TumblerError) as exc:
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected {describe(option.meta)}") from exc
    convert.__name__ = option.cli_flag
    return convert


def add_run_options(p, *, duration: str | None = None, threads: str | None = None):
    """``--duration S`` (``args.duration``) and/or ``--threads N`` (``args.threads``) with
    the given help (None: not added), checked against
    :data:`tumblerlab.app.pipelines.options.RUN` when the command line is read."""
    for key, dest, cast, help_ in (("duration_s", "duration", float, duration),
                                   ("threads", "threads", int, threads)):
        if help_ is not None:
            o = _opts.RUN[key]
            p.add_argument(o.cli_flag, dest=dest, metavar=o.metavar, default=None,
                           type=_checked(o, cast), help=help_)


def run_values(args) -> dict:
    """``--duration`` and ``--threads`` as given, keyed as a batch file's sim job."""
    given = {"duration_s": getattr(args, "duration", None),
             "threads": getattr(args, "threads", None)}
    return {k: v for k, v in given.items() if v is not None}


def use_threads(threads: int | None):
    """Run this process's numba parallel regions on ``threads`` threads (None: all)."""
    if threads is None:
        return
    import numba

    most = numba.config.NUMBA_NUM_THREADS
    if not 1 <= threads <= most:
        raise TumblerError(f"--threads {threads}: expected an integer in [1, {most}] "
                           f"(this machine's threads)")
    numba.set_num_threads(threads)


def _help(o) -> str:
    doc = o.meta.get("doc", "")
    if o.meta["kind"] == "bool":
        return doc
    if o.default is None or "default" in doc:
        return doc
    return f"{doc} (default {o.default})"


def add_option_set(p, option_set, *, title: str | None = None):
    """Add the flags of an option set; each value is None unless given."""
    g = p.add_argument_group(title or option_set.title)
    for o in option_set.options:
        kind = o.meta["kind"]
        kw = {"dest": o.key, "default": None, "help": _help(o)}
        if kind == "bool":
            g.add_argument(o.cli_flag, action="store_const", const=not o.default, **kw)
            continue
        if o.metavar is not None:
            kw["metavar"] = o.metavar
        if kind == "interval":
            kw.update(type=float, nargs=2)
        elif kind == "number":
            kw["type"] = float
        elif kind == "integer":
            kw["type"] = int
        elif kind == "choice":
            kw["choices"] = list(o.meta["choices"])
        g.add_argument(o.cli_flag, **kw)
    return g


def option_values(args, option_set) -> dict:
    """The given values of an option set's flags, checked (a wrong one: TumblerError)."""
    out = {}
    for o in option_set.options:
        value = getattr(args, o.key, None)
        if value is not None:
            out[o.key] = _opts.check_given(o, value)
    return out


def add_circulation_options(p):
    """The circulation options and ``--all-tracks``."""
    g = add_option_set(p, _opts.CIRCULATION)
    g.add_argument("--all-tracks", action="store_true",
                   help="also analyse alternative tracks such as 'tracer.size_depth' beside "
                        "'tracer' (default: skipped, not pooled)")


def circulation_options(args):
    """Circulation options for all tracks and for experiment tracks (or None)."""
    return _opts.circulation_options(option_values(args, _opts.CIRCULATION), "options")


def rotation_line(command: str, omega_rad_s, radius_m: float, particles: str) -> str:
    """The line every run echoes first: omega in rad/s and rpm, the Froude number
    ``omega^2 R / g`` (:func:`tumblerlab.frame.froude_number`) and the particle count."""
    from tumblerlab.frame import froude_number, rad_s_to_rpm

    if omega_rad_s is None:
        rotation = "omega not given (estimated from the recording)"
    else:
        rotation = (f"omega {omega_rad_s:.4g} rad/s = {float(rad_s_to_rpm(omega_rad_s)):.4g} "
                    f"rpm, Froude number {froude_number(omega_rad_s, radius_m):.3g}")
    return f"tumbler {command}: {rotation} (R = {radius_m * 1e3:g} mm); {particles}"


def print_warnings(data):
    """Print the loader's warnings (one line each) on stderr."""
    for line in data.warnings:
        print(f"warning: {line}", file=sys.stderr)
