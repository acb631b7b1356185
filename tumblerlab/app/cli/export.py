"""``tumbler export FILE --csv OUT``: one CSV per track, metadata in a side JSON file."""

from __future__ import annotations

from pathlib import Path


def register(sub):
    p = sub.add_parser("export", help="export the tracks of a track file to CSV")
    p.add_argument("file", help="track file (.h5)")
    p.add_argument("--csv", required=True, metavar="OUT",
                   help="folder to write OUT/<track>.csv and OUT/<track>.json into")
    p.set_defaults(func=run)


def run(args):
    from tumblerlab.trackfile import iter_tracks, metadata_to_json

    out = Path(args.csv)
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    for track in iter_tracks(args.file):
        csv_path = out / f"{track.name}.csv"
        header = ",".join(f"{c} [{track.units.get(c, '')}]" for c in track.data.columns)
        with open(csv_path, "w", newline="") as fh:
            fh.write(f"# tumblerlab track '{track.name}' from {args.file}; metadata in "
                     f"{track.name}.json\n")
            fh.write(f"# units: {header}\n")
            track.data.to_csv(fh, index=False, float_format="%.9g")
        (out / f"{track.name}.json").write_text(metadata_to_json(track.meta) + "\n")
        n += 1
    print(f"wrote {n} track(s) to {out}/")
    return 0
