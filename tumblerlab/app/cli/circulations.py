"""``tumbler circulations T.h5... -o circ.csv``: one CSV row per circulation."""

from __future__ import annotations

from pathlib import Path

from .options import (add_circulation_options, add_output, add_progress, circulation_options,
                      output_path, print_warnings)


def register(sub):
    p = sub.add_parser("circulations", help="split tracks into circulations and write one "
                                            "CSV row per circulation")
    p.add_argument("tracks", nargs="+", help="track files (.h5)")
    add_output(p, "file", "CSV file to write", metavar="CSV")
    p.add_argument("--samples", metavar="CSV", default=None, type=output_path("file"),
                   help="also write every sample's class (fixed bed or flowing layer) and "
                        "circulation index (missing folders are created)")
    add_circulation_options(p)
    add_progress(p)
    p.set_defaults(func=run_circulations)


def run_circulations(args):
    from compare.tracks import load_circulations

    options, experiment_options = circulation_options(args)
    data = load_circulations(args.tracks, options, experiment_options=experiment_options,
                             include_alternatives=args.all_tracks,
                             progress=not args.no_progress and len(args.tracks) > 1)
    missing = no_circulation_warnings(data)
    print_warnings(data)
    out = Path(args.output)
    data.circulations.to_csv(out, index=False)
    if args.samples:
        _write_samples(args.tracks, options, experiment_options, Path(args.samples),
                       args.all_tracks)
    circ = data.circulations
    counts = circ["status"].value_counts().to_dict() if len(circ) else {}
    print(f"{out}: {len(circ)} circulation(s) from {len(data.tracks)} track(s): "
          + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    if len(missing) == len(data.metadata):    # not one complete circulation anywhere
        from tumblerlab.app.cli import EXIT_USELESS

        return EXIT_USELESS
    return 0


def _write_samples(paths, options, experiment_options, out: Path, all_tracks):
    import pandas as pd

    from tumblerlab.trackfile import iter_tracks, list_tracks

    from compare.circulations import track_circulations
    from compare.tracks import alternative_tracks, expand_paths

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
    pd.concat(frames, ignore_index=True).to_csv(out, index=False)
    print(f"{out}: {sum(len(f) for f in frames)} sample(s)")


def no_circulation_warnings(data) -> list[str]:
    """Add to ``data.warnings`` one line per case without a complete circulation; return them.

    Such a case has no drift, displacement or period to report: ``tumbler circulations``
    exits with status 3 when no case has one, ``tumbler compare`` when any case lacks one.
    """
    circ = data.circulations
    lines = []
    for case in data.metadata:
        rows = circ[circ["case"] == case] if len(circ) else circ
        statuses = rows["status"].value_counts().to_dict() if len(rows) else {}
        if statuses.get("complete", 0) == 0:
            seen = ", ".join(f"{v} {k}" for k, v in sorted(statuses.items()))
            lines.append(f"{case}: no complete circulation was found"
                         f"{f' (only {seen})' if seen else ''}; it has no drift, "
                         f"displacement or period")
    data.warnings.extend(lines)
    return lines
