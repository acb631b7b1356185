"""``tumbler export FILE --csv OUT``: one CSV per track, metadata in a side JSON file;
``tumbler export RUN.h5 --vtk DIR``: a run's snapshots and wall as VTK files for ParaView."""

from __future__ import annotations

from pathlib import Path


def register(sub):
    p = sub.add_parser("export", help="export the tracks of a track file to CSV, or a run's "
                                      "snapshots to VTK (ParaView)")
    p.add_argument("file", help="track file (.h5), or a run file of tumbler sim for --vtk")
    p.add_argument("--csv", metavar="OUT",
                   help="folder to write OUT/<track>.csv and OUT/<track>.json into")
    p.add_argument("--vtk", metavar="DIR",
                   help="folder to write the run's snapshots into as VTU files with a .pvd "
                        "time series (point data id, radius_m, velocity_m_s), and the wall "
                        "(rough: its particles; smooth: the sphere's surface); the scene needs "
                        "[output] snapshot_interval_s")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="with --vtk: every N-th snapshot (default 1)")
    p.set_defaults(func=run)


def _run_vtk(args):
    from tumblerlab.errors import TumblerError

    from sim.vtk import export_vtk

    if not Path(args.file).is_file():
        raise TumblerError(f"{args.file}: no such file")
    out = Path(args.vtk)
    if out.exists() and not out.is_dir():
        raise TumblerError(f"--vtk {out}: exists and is not a folder")
    res = export_vtk(args.file, out, every=args.every)
    wall = (f"{res['wall_particles']} wall particles" if res["wall_kind"] == "rough"
            else "the smooth wall's surface")
    print(f"wrote {res['snapshots']} snapshot(s) of {res['particles']} particles and {wall} "
          f"to {out}/ (open {out / 'particles.pvd'} and {out / 'wall.pvd'} in ParaView)")
    return 0


def _output_folder(out: Path) -> Path:
    """Make ``out`` (a folder), or say in one line why it cannot be written."""
    from tumblerlab.errors import TumblerError

    if out.exists() and not out.is_dir():
        raise TumblerError(f"--csv {out}: exists and is not a folder; give a folder to write "
                           f"<track>.csv and <track>.json into")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TumblerError(f"--csv {out}: cannot create the folder "
                           f"({exc.strerror or exc})") from None
    return out


def run(args):
    from tumblerlab.errors import TumblerError

    if (args.csv is None) == (args.vtk is None):
        raise TumblerError("give one of --csv OUT (tracks as CSV) or --vtk DIR (a run's "
                           "snapshots for ParaView)")
    if args.vtk is not None:
        return _run_vtk(args)
    if args.every != 1:
        raise TumblerError("--every goes with --vtk")
    from tumblerlab.outputs import atomic_output
    from tumblerlab.trackfile import iter_tracks, list_tracks, metadata_to_json

    list_tracks(args.file)              # an unreadable input fails before any output exists
    out = _output_folder(Path(args.csv))
    n = 0
    for track in iter_tracks(args.file):
        # each file appears only when complete: an existing export is replaced, never cut
        with atomic_output(out / f"{track.name}.csv") as tmp:
            header = ",".join(f"{c} [{track.units.get(c, '')}]" for c in track.data.columns)
            with open(tmp, "w", newline="") as fh:
                fh.write(f"# tumblerlab track '{track.name}' from {args.file}; metadata in "
                         f"{track.name}.json\n")
                fh.write(f"# units: {header}\n")
                track.data.to_csv(fh, index=False, float_format="%.9g")
        with atomic_output(out / f"{track.name}.json") as tmp:
            tmp.write_text(metadata_to_json(track.meta) + "\n")
        n += 1
    print(f"wrote {n} track(s) to {out}/")
    return 0
