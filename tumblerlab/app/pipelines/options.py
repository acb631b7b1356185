"""Job options, declared once for the command line, the batch file and validation.

An option set lists the fields of one option dataclass that a user may set
(:class:`compare.CirculationOptions`, :class:`compare.ReportOptions`,
:class:`tracking.TrackOptions`) and, for each, one :class:`Option`: its key (the
dataclass field's name, which is also the key in a batch file's table), its
declaration (:mod:`tumblerlab.config`: allowed values, unit, a one-line help) and the
dataclass's default, shown in ``--help``. The command-line flag is derived from the
key (``smoothing_s`` -> ``--smoothing-s``; a true-by-default switch ``solid_body`` ->
``--no-solid-body``) unless the option names an established one (``--resamples``).

From this one mapping

- ``tumblerlab.app.cli.options`` builds the argparse flags and checks their values,
- :mod:`~tumblerlab.app.pipelines.batch` checks a batch file's ``[compare.options]``,
  ``[track.options]`` and sim-job keys, and turns a track job's options into the
  flags of ``tumbler track`` (:func:`option_argv`),
- :func:`circulation_options`, :func:`report_options` and :func:`track_options`
  build the dataclasses, for the CLI and the batch alike.

The dataclasses are imported only when options are built, so that ``tumbler --help``
stays fast; ``tests/test_cli_options.py`` checks that every key is a field of its
dataclass and every default the dataclass's own.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass

from tumblerlab.config import (check_table, choice, convert, describe, flag, integer,
                               interval, number, text)
from tumblerlab.errors import ConfigError

__all__ = ["Option", "OptionSet", "CIRCULATION", "REPORT", "TRACK", "RUN", "COMPARE_KEYS",
           "circulation_options", "report_options", "track_options", "option_argv",
           "check_given"]


@dataclass(frozen=True)
class Option:
    """One user-settable field.

    Parameters
    ----------
    key : str
        The dataclass field (and batch-table key).
    meta : dict
        Its :mod:`tumblerlab.config` declaration; ``meta["doc"]`` is the help line.
    default : object
        The dataclass's default (None: computed, see the help).
    flag : str
        Command-line flag; default derived from ``key``.
    metavar : str or tuple, optional
    words : dict, optional
        Words a user writes mapped to the field's values (``{"auto": None, ...}``).
    field : str, optional
        The dataclass field set, when it is not ``key``.
    """

    key: str
    meta: dict
    default: object = None
    flag: str = ""
    metavar: object = None
    words: dict | None = None
    field: str = ""

    @property
    def cli_flag(self) -> str:
        if self.flag:
            return self.flag
        if self.meta["kind"] == "bool" and self.default is True:
            return "--no-" + self.key.replace("_", "-")
        return "--" + self.key.replace("_", "-")

    def value(self, given):
        """The field's value for what a user wrote (after :meth:`check`)."""
        if self.words is not None:
            return self.words[given]
        return given


@dataclass(frozen=True)
class OptionSet:
    """The user-settable fields of one option dataclass (``target``: ``module:Class``)."""

    title: str
    target: str
    options: tuple

    def __getitem__(self, key) -> Option:
        return next(o for o in self.options if o.key == key)

    @property
    def keys(self) -> tuple:
        return tuple(o.key for o in self.options)

    @property
    def declared(self) -> dict:
        return {o.key: o.meta for o in self.options}

    def dataclass(self):
        module, name = self.target.split(":")
        return getattr(importlib.import_module(module), name)

    def check(self, table: dict, where: str) -> dict:
        """A batch table's values checked (unknown keys, types, ranges); ConfigError."""
        return check_table(table, self.declared, where)

    def kwargs(self, values: dict) -> dict:
        """Dataclass keyword arguments from checked values (absent keys: the default)."""
        return {(o.field or o.key): o.value(values[o.key]) for o in self.options
                if o.key in values and not o.field}


def _set(title, target, *options):
    return OptionSet(title, target, tuple(options))


CIRCULATION = _set(
    "circulation splitting", "compare.circulations:CirculationOptions",
    Option("smoothing_s", number(0.0, None, unit="s", doc="smoothing window [s] for noisy "
                                 "(X-ray) tracks; 0 for DEM"), 0.0, metavar="S"),
    Option("bed_tolerance_m_s", number(0.0, None, lo_open=True, unit="m/s",
                                       doc="largest speed [m/s] relative to the solid body of "
                                           "a fixed-bed sample (default 0.2 omega R)"),
           None, metavar="V"),
    Option("max_gap_s", number(0.0, None, lo_open=True, unit="s",
                               doc="a time step longer than this [s] is a gap (default 5 "
                                   "sample intervals)"), None, metavar="S"),
    Option("start_rearm_rad", number(0.0, math.pi / 2, hi_open=True, unit="rad",
                                     doc="of several upward crossings below the axis near one "
                                         "start, the one the tracer climbs above this angle "
                                         "[rad] from is the start (default 0.1745, 10 deg)"),
           math.radians(10.0), metavar="A"),
    Option("experiment_smoothing_s", number(0.0, None, unit="s",
                                            doc="smoothing window [s] for tracks whose source "
                                                "is 'experiment' (default: smoothing_s)"),
           None, metavar="S", field="smoothing_s"),
    Option("use_recorded_velocity", flag(doc="classify fixed bed and flowing layer from "
                                         "differences of positions, also where a track "
                                         "records velocities (a DEM's vx, vy, vz; the "
                                         "demo does so: its soft 8 mm beds rattle)"),
           True, flag="--no-recorded-velocity"),
)

REPORT = _set(
    "selection and statistics", "compare.report:ReportOptions",
    Option("title", text(doc="report title"), "Per-circulation drift and displacement"),
    Option("abs_x_range_m", interval(lo=0.0, unit="m", doc="only starts with LO <= |x| <= HI "
                                     "[m] (e.g. 0.025 0.035 as Fig. 8)"),
           None, metavar=("LO", "HI")),
    Option("depth_range_m", interval(unit="m", doc="only starts with depth below the free "
                                     "surface in [LO, HI] m"), None, metavar=("LO", "HI")),
    Option("wall_distance_range_m", interval(unit="m", doc="only starts with distance from "
                                             "the wall in [LO, HI] m"),
           None, metavar=("LO", "HI")),
    Option("x_bin_m", number(0.0, None, lo_open=True, unit="m", doc="|x| bin width [m]"), 0.01),
    Option("depth_bin_m", number(0.0, None, lo_open=True, unit="m", doc="depth bin width [m]"),
           0.005),
    Option("n_resamples", integer(100, None, doc="bootstrap resamples"), 2000,
           flag="--resamples"),
    Option("confidence", number(0.0, 1.0, lo_open=True, hi_open=True,
                                doc="confidence level of every interval"), 0.95),
    Option("segments_per_case", integer(0, None, doc="trajectory segments drawn per case"), 7,
           flag="--segments"),
    Option("seed", integer(0, None, doc="seed of every random choice"), 0),
    Option("min_circulations", integer(2, None, doc="fewest circulations a mean or a "
                                       "difference is given an interval and a verdict "
                                       "from"), 10, metavar="N"),
)

TRACK = _set(
    "detection and depth", "tracking.pipeline:TrackOptions",
    Option("min_snr", number(0.0, None, lo_open=True, doc="matched-filter SNR a detection "
                                                          "needs"), 8.0),
    Option("solid_body", flag(doc="depth from size only, without the solid-body fit in the "
                                  "fixed bed (batch: solid_body = false)"), True),
    Option("estimate_centre", flag(doc="use the container outline's centre instead of "
                                       "centre_px"), False),
    Option("estimate_axis", flag(doc="use the axis direction estimated from the fixed bed"),
           False),
    Option("polarity", choice("auto", "normal", "inverted",
                              doc="normal: attenuating objects dark (auto: estimated)"),
           "auto", words={"auto": None, "normal": 1, "inverted": -1}),
)

#: Options of anything that simulates or computes: ``--duration`` and ``--threads``.
RUN = _set(
    "run", "",
    Option("duration_s", number(0.0, None, lo_open=True, unit="s",
                                doc="simulated rotation time [s] (default: the scene's)"),
           None, flag="--duration", metavar="S"),
    Option("threads", integer(1, None, doc="engine threads (default: all cores)"), None,
           flag="--threads", metavar="N"),
)

#: Keys of a batch file's ``[compare.options]``: the circulation and report options.
COMPARE_KEYS = CIRCULATION.keys + REPORT.keys


def circulation_options(values: dict, where: str = "options"):
    """``CirculationOptions`` for every track and for experiment tracks (or None).

    ``values``: checked values keyed as :data:`CIRCULATION` (others are ignored).
    """
    cls = CIRCULATION.dataclass()
    kwargs = CIRCULATION.kwargs({k: v for k, v in values.items() if k in CIRCULATION.keys})
    options = cls(**kwargs).validate(where)
    exp = values.get("experiment_smoothing_s")
    if exp is None:
        return options, None
    return options, cls(**{**kwargs, "smoothing_s": exp}).validate(where)


def report_options(values: dict):
    """``ReportOptions`` from checked values keyed as :data:`REPORT`."""
    return REPORT.dataclass()(**REPORT.kwargs({k: v for k, v in values.items()
                                               if k in REPORT.keys}))


def track_options(values: dict):
    """``TrackOptions`` from checked values keyed as :data:`TRACK`."""
    return TRACK.dataclass()(**TRACK.kwargs({k: v for k, v in values.items()
                                             if k in TRACK.keys}))


def option_argv(option_set: OptionSet, values: dict) -> list[str]:
    """The command-line flags that set ``values`` (checked, keyed as ``option_set``)."""
    argv = []
    for o in option_set.options:
        if o.key not in values:
            continue
        v = values[o.key]
        if o.meta["kind"] == "bool":
            if v != o.default:
                argv.append(o.cli_flag)
        elif o.meta["kind"] == "interval":
            argv += [o.cli_flag, repr(float(v[0])), repr(float(v[1]))]
        elif isinstance(v, float):
            argv += [o.cli_flag, repr(v)]
        else:
            argv += [o.cli_flag, str(v)]
    return argv


def check_given(option: Option, value):
    """A command-line value checked against its declaration: ConfigError naming the flag."""
    try:
        return convert(option.meta, list(value) if isinstance(value, tuple) else value)
    except ValueError:
        shown = " ".join(map(str, value)) if isinstance(value, (list, tuple)) else value
        raise ConfigError(f"{option.cli_flag} {shown}: expected {describe(option.meta)}") \
            from None
