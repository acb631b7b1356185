"""``tumbler info FILE``: what a track file holds."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("info", help="list the tracks, samples, duration, rate and metadata "
                                    "of a track file")
    p.add_argument("file", help="track file (.h5)")
    p.add_argument("--all", action="store_true",
                   help="list every track (default: the first 20 and a summary)")
    p.set_defaults(func=run)


def run(args):
    import numpy as np

    from tumblerlab.trackfile import FLAG_LOST, iter_tracks, list_tracks

    names = list_tracks(args.file)
    print(f"{args.file}: {len(names)} track(s)")
    if not names:
        return 0
    shown = names if args.all else names[:20]
    total = 0
    first_meta = None
    for track in iter_tracks(args.file):
        total += len(track.data)
        if first_meta is None:
            first_meta = track.meta
        if track.name not in shown:
            continue
        lost = 0
        if "flags" in track.data:
            lost = int(np.count_nonzero(track.data["flags"].to_numpy() & FLAG_LOST))
        extra_cols = [c for c in track.data.columns if c not in ("t", "x", "y", "z")]
        print(f"  {track.name}: {len(track.data)} samples, {track.duration_s:.4g} s, "
              f"{track.sample_rate_hz:.4g} Hz, lost {lost}"
              + (f", columns +{','.join(extra_cols)}" if extra_cols else ""))
    if len(shown) < len(names):
        print(f"  ... {len(names) - len(shown)} more (use --all); {total} samples in all")
    m = first_meta
    print("metadata (first track):")
    print(f"  {m.describe()}")
    for key, value in m.to_attrs().items():
        if key == "config_text":
            value = f"<{len(value.splitlines())} lines>" if value else "<none>"
        print(f"  {key} = {value}")
    return 0
