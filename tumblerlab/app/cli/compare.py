"""``tumbler compare T.h5... -o REPORT/``: per-case statistics and the comparison report."""

from __future__ import annotations

from .options import (add_circulation_options, add_option_set, add_output, add_progress,
                      circulation_options, option_values, print_warnings)


def register(sub):
    from tumblerlab.app.pipelines.options import REPORT

    p = sub.add_parser("compare", help="per-case drift/displacement statistics and the "
                                       "comparison report (HTML, Markdown, CSV, PNG)")
    p.add_argument("tracks", nargs="+", help="track files (.h5) or directories of them")
    add_output(p, "folder", "report folder", metavar="REPORT")
    add_option_set(p, REPORT)
    add_circulation_options(p)
    add_progress(p)
    p.set_defaults(func=run_compare)


def run_compare(args):
    from tumblerlab.app.pipelines.options import REPORT, report_options

    from compare.report import build_report
    from compare.tracks import load_circulations

    ropts = report_options(option_values(args, REPORT))
    options, experiment_options = circulation_options(args)
    data = load_circulations(args.tracks, options, experiment_options=experiment_options,
                             segments_per_case=ropts.segments_per_case, rng=ropts.seed,
                             include_alternatives=args.all_tracks,
                             progress=not args.no_progress)
    from .circulations import no_circulation_warnings

    missing = no_circulation_warnings(data)   # also said in the report's warnings
    print_warnings(data)
    res = build_report(data, args.output, ropts)
    n = int((data.circulations["status"] == "complete").sum()) if len(data.circulations) else 0
    print(f"{res.directory / 'report.html'}: {len(data.metadata)} case(s), {n} complete "
          f"circulation(s), {len(res.files)} files")
    if missing:       # a case without a circulation cannot be compared
        from tumblerlab.app.cli import EXIT_USELESS

        return EXIT_USELESS
    return 0
