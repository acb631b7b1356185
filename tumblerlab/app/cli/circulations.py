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

