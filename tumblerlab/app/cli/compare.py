"""``tumbler compare T.h5... -o REPORT/``: per-case statistics and the comparison report."""

from __future__ import annotations

from tumblerlab.errors import TumblerError

from .options import add_circulation_options, circulation_options, print_warnings


def _range(values):
    """An optional ``(low, high)`` pair [m] from ``nargs=2``; low must not exceed high."""
    if values is None:
        return None
    low, high = values
    if not low <= high:
        raise TumblerError(f"range {low} {high}: the first value must not exceed the second")
    return (low, high)


def register(sub):
    p = sub.add_parser("compare", help="per-case drift/displacement statistics and the "
                                       "comparison report (HTML, Markdown, CSV, PNG)")
    p.add_argument("tracks", nargs="+", help="track files (.h5) or directories of them")
    p.add_argument("-o", "--output", required=True, help="report directory")
    p.add_argument("--title", default="Per-circulation drift and displacement")
    g = p.add_argument_group("selection and statistics")
    g.add_argument("--abs-x-range-m", type=float, nargs=2, metavar=("LO", "HI"),
                   help="only starts with LO <= |x| <= HI [m] (e.g. 0.025 0.035 as Fig. 8)")
    g.add_argument("--depth-range-m", type=float, nargs=2, metavar=("LO", "HI"),
                   help="only starts with depth below the free surface in [LO, HI] m")
    g.add_argument("--wall-distance-range-m", type=float, nargs=2, metavar=("LO", "HI"),
                   help="only starts with distance from the wall in [LO, HI] m")
    g.add_argument("--x-bin-m", type=float, default=0.01, help="|x| bin width [m]")
    g.add_argument("--depth-bin-m", type=float, default=0.005, help="depth bin width [m]")
    g.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    g.add_argument("--confidence", type=float, default=0.95)
    g.add_argument("--segments", type=int, default=7,
                   help="trajectory segments drawn per case")
    g.add_argument("--seed", type=int, default=0)
    add_circulation_options(p)
    p.set_defaults(func=run_compare)


def reportcirculation_options(args):
    from compare.report import ReportOptions

    for name in ("x_bin_m", "depth_bin_m"):
        if getattr(args, name) <= 0:
            raise TumblerError(f"--{name.replace('_', '-')} must be > 0")
    if args.resamples < 100:
        raise TumblerError(f"--resamples must be >= 100; got {args.resamples}")
    if not 0 < args.confidence < 1:
        raise TumblerError(f"--confidence must lie in (0, 1); got {args.confidence}")
    return ReportOptions(title=args.title, abs_x_range_m=_range(args.abs_x_range_m),
                         depth_range_m=_range(args.depth_range_m),
                         wall_distance_range_m=_range(args.wall_distance_range_m),
                         x_bin_m=args.x_bin_m, depth_bin_m=args.depth_bin_m,
                         n_resamples=args.resamples, confidence=args.confidence,
                         segments_per_case=args.segments, seed=args.seed)


def run_compare(args):
    from compare.report import build_report
    from compare.tracks import load_circulations

    ropts = reportcirculation_options(args)
    options, experiment_options = circulation_options(args)
    data = load_circulations(args.tracks, options, experiment_options=experiment_options,
                             segments_per_case=ropts.segments_per_case, rng=ropts.seed,
                             include_alternatives=args.all_tracks, progress=True)
    print_warnings(data)
    res = build_report(data, args.output, ropts)
    n = int((data.circulations["status"] == "complete").sum()) if len(data.circulations) else 0
    print(f"{res.directory / 'report.html'}: {len(data.metadata)} case(s), {n} complete "
          f"circulation(s), {len(res.files)} files")
    return 0


