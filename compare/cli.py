"""``tumbler circulations``, ``tumbler compare`` and ``tumbler batch``.

Heavy imports (pandas, scipy, matplotlib, dask) happen inside the handlers so that
``tumbler --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

from tumblerlab.errors import TumblerError


def register(sub):
    _register_circulations(sub)
    _register_compare(sub)
    _register_batch(sub)


def _add_circulation_options(p):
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


def _options(args):
    """Circulation options for all tracks and for experiment tracks (or None)."""
    from .circulations import CirculationOptions

    def make(smoothing_s):
        return CirculationOptions(bed_tolerance_m_s=args.bed_tolerance_m_s,
                                  smoothing_s=smoothing_s,
                                  max_gap_s=args.max_gap_s).validate("options")

    exp = args.experiment_smoothing_s
    return make(args.smoothing_s), (make(exp) if exp is not None else None)


# ------------------------------------------------------------------ circulations

def _register_circulations(sub):
    p = sub.add_parser("circulations", help="split tracks into circulations and write one "
                                            "CSV row per circulation")
    p.add_argument("tracks", nargs="+", help="track files (.h5)")
    p.add_argument("-o", "--output", required=True, help="CSV file to write")
    p.add_argument("--samples", metavar="CSV", default=None,
                   help="also write every sample's class (fixed bed or flowing layer) and "
                        "circulation index")
    _add_circulation_options(p)
    p.set_defaults(func=run_circulations)


def run_circulations(args):
    from .tracks import load_circulations

    options, experiment_options = _options(args)
    data = load_circulations(args.tracks, options, experiment_options=experiment_options,
                             include_alternatives=args.all_tracks,
                             progress=len(args.tracks) > 1)
    _print_warnings(data)
    out = Path(args.output)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True)
    data.circulations.to_csv(out, index=False)
    if args.samples:
        _write_samples(args.tracks, options, experiment_options, Path(args.samples),
                       args.all_tracks)
    circ = data.circulations
    counts = circ["status"].value_counts().to_dict() if len(circ) else {}
    print(f"{out}: {len(circ)} circulation(s) from {len(data.tracks)} track(s): "
          + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    return 0


def _write_samples(paths, options, experiment_options, out: Path, all_tracks):
    import pandas as pd

    from tumblerlab.trackfile import iter_tracks, list_tracks

    from .circulations import track_circulations
    from .tracks import alternative_tracks, expand_paths

    frames = []
    for path in expand_paths(paths):
        skip = {} if all_tracks else alternative_tracks(list_tracks(path))
        for track in iter_tracks(path):
            if track.name in skip:
                continue
            use = experiment_options if (experiment_options is not None
                                         and track.meta.source == "experiment") else options
            s = track_circulations(track, use, f"{path}: track '{track.name}'").samples()
            s.insert(0, "track", track.name)
            s.insert(0, "file", str(path))
            frames.append(s)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True)
    pd.concat(frames, ignore_index=True).to_csv(out, index=False)
    print(f"{out}: {sum(len(f) for f in frames)} sample(s)")


def _print_warnings(data):
    import sys

    for line in data.warnings:
        print(f"warning: {line}", file=sys.stderr)


# ------------------------------------------------------------------ compare

def _range(values):
    """An optional ``(low, high)`` pair [m] from ``nargs=2``; low must not exceed high."""
    if values is None:
        return None
    low, high = values
    if not low <= high:
        raise TumblerError(f"range {low} {high}: the first value must not exceed the second")
    return (low, high)


def _register_compare(sub):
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
    _add_circulation_options(p)
    p.set_defaults(func=run_compare)


def report_options(args):
    from .report import ReportOptions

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
    from .report import build_report
    from .tracks import load_circulations

    ropts = report_options(args)
    options, experiment_options = _options(args)
    data = load_circulations(args.tracks, options, experiment_options=experiment_options,
                             segments_per_case=ropts.segments_per_case, rng=ropts.seed,
                             include_alternatives=args.all_tracks, progress=True)
    _print_warnings(data)
    res = build_report(data, args.output, ropts)
    n = int((data.circulations["status"] == "complete").sum()) if len(data.circulations) else 0
    print(f"{res.directory / 'report.html'}: {len(data.metadata)} case(s), {n} complete "
          f"circulation(s), {len(res.files)} files")
    return 0


# ------------------------------------------------------------------ batch

def _register_batch(sub):
    p = sub.add_parser("batch", help="run many track, sim and compare jobs from one TOML "
                                     "file, in parallel or on a Dask cluster")
    p.add_argument("batch_file", help="batch file (.toml)")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel local jobs (default: the batch file's, else the cores)")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (tcp://host:8786); default local processes")
    p.add_argument("--force", action="store_true", help="rerun jobs even if up to date")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and exit")
    p.set_defaults(func=run_batch)


def run_batch(args):
    from .batch import load_batch, run_jobs

    spec = load_batch(args.batch_file, args.output)
    if args.dry_run:
        for job in spec.jobs:
            print(f"{job.name}\t{job.kind}\t{', '.join(str(o) for o in job.outputs)}")
        return 0
    summary = run_jobs(spec, workers=args.workers, scheduler=args.scheduler, force=args.force)
    failed = summary[summary["status"] == "failed"]
    print(f"{Path(args.output) / 'summary.html'}: {len(summary)} job(s), "
          + ", ".join(f"{v} {k}" for k, v in summary["status"].value_counts().items()))
    for row in failed.itertuples():
        print(f"  failed {row.name}: {row.reason}")
    return 1 if len(failed) else 0
