"""Command-line options that several subcommands share, built in one place.

The circulation options map one to one onto :class:`compare.CirculationOptions`, so
``tumbler circulations``, ``tumbler compare`` and ``tumbler batch`` (through the same
dataclass) split a track the same way.
"""

from __future__ import annotations

import sys

def add_circulation_options(p):
    g = p.add_argument_group("circulation splitting")
    g.add_argument("--smoothing-s", type=float, default=0.0, metavar="S",
                   help="smoothing window [s] for noisy (X-ray) tracks; 0 (default) for DEM")
    g.add_argument("--bed-tolerance-m-s", type=float, default=None, metavar="V",
                   help="largest speed [m/s] relative to the solid body of a fixed-bed "
                        "sample (default 0.2 omega R)")
    g.add_argument("--experiment-smoothing-s", type=float, default=None, metavar="S",
                   help="smoothing window [s] for tracks whose source is 'experiment' "
                        "(default: --smoothing-s)")
    g.add_argument("--all-tracks", action="store_true",
                   help="also analyse alternative tracks such as 'tracer.size_depth' beside "
                        "'tracer' (default: skipped, not pooled)")
    g.add_argument("--max-gap-s", type=float, default=None, metavar="S",
                   help="a time step longer than this [s] is a gap (default 5 sample "
                        "intervals)")


def circulation_options(args):
    """Circulation options for all tracks and for experiment tracks (or None)."""
    from compare.circulations import CirculationOptions

    def make(smoothing_s):
        return CirculationOptions(bed_tolerance_m_s=args.bed_tolerance_m_s,
                                  smoothing_s=smoothing_s,
                                  max_gap_s=args.max_gap_s).validate("options")

    exp = args.experiment_smoothing_s
    return make(args.smoothing_s), (make(exp) if exp is not None else None)




def print_warnings(data):
    """Print the loader's warnings (one line each) on stderr."""
    for line in data.warnings:
        print(f"warning: {line}", file=sys.stderr)
