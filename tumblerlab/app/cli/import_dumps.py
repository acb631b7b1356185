"""``tumbler import DUMP... -o TRACK.h5``: peer-engine dumps into a track file."""

from __future__ import annotations

from .options import add_output, add_progress


def register(sub):
    p = sub.add_parser(
        "import", help="import LAMMPS / LIGGGHTS custom dumps into a track file",
        description="Stream LAMMPS or LIGGGHTS 'dump custom' files (id and x y z, xu yu zu or "
                    "xs ys zs; optional type, vx vy vz, radius) into a track file, one track "
                    "p<id> per particle, mapped into the tumbler frame: "
                    "r = scale * R (r_dump - origin), R from --axes.")
    p.add_argument("dumps", nargs="+", metavar="DUMP", help="dump files (.gz allowed), in time order")
    add_output(p, "file", "track file to write", metavar="TRACK.h5")
    p.add_argument("--metadata", required=True, metavar="CASE.toml",
                   help="case metadata (TrackMetadata fields in SI units)")
    p.add_argument("--timestep-s", type=float, help="integration time step [s] (time = step x dt) "
                   "when the dump has no ITEM: TIME")
    p.add_argument("--time-scale-s", type=float, default=1.0,
                   help="seconds per dump time unit for ITEM: TIME (default 1)")
    p.add_argument("--axes", default="+x,+y,+z",
                   help="signed dump axes that become tumbler x,y,z (default +x,+y,+z); the "
                        "tumbler's x is the rotation axis, z is up")
    p.add_argument("--origin", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="tumbler centre in dump coordinates (default 0 0 0)")
    p.add_argument("--length-scale-m", type=float, default=1.0,
                   help="metres per dump length unit (default 1)")
    p.add_argument("--rotating-frame", action="store_true",
                   help="dump coordinates turn with the tumbler (rotating gravity)")
    p.add_argument("--ids", type=lambda s: [int(v) for v in s.split(",")],
                   help="comma-separated atom ids to keep")
    p.add_argument("--types", type=lambda s: [int(v) for v in s.split(",")],
                   help="comma-separated atom types to keep (e.g. the bed and tracer, not the wall)")
    add_progress(p)
    p.set_defaults(func=run)


def run(args):
    import warnings

    from sim.peers.dump import AxisMap, DumpWarning, import_dumps
    from sim.peers.metadata import load_metadata

    meta = load_metadata(args.metadata, producer="tumbler import")
    axis_map = AxisMap(axes=args.axes, origin=tuple(args.origin), scale_m=args.length_scale_m)
    axis_map.matrix()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DumpWarning)
        summary = import_dumps(args.dumps, args.output, meta, timestep_s=args.timestep_s,
                               time_scale_s=args.time_scale_s, axis_map=axis_map,
                               rotating_frame=args.rotating_frame, ids=args.ids, types=args.types,
                               progress=not args.no_progress)
    import sys
    for w in caught:
        print(f"tumbler import: warning: {w.message}", file=sys.stderr)
    print(f"wrote {summary['tracks']} track(s), {summary['samples']} samples from "
          f"{summary['snapshots']} snapshots to {args.output}")
    return 0
