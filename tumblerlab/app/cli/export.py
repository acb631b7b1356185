"""``tumbler export FILE --csv OUT``: one CSV per track, metadata in a side JSON file;
``tumbler export RUN.h5 --vtk DIR``: a run's snapshots and wall as VTK files for ParaView;
``tumbler export TRACK.h5 --movie OUT.mp4 --recording STACK``: the tracked path drawn over
the X-ray frames (QA)."""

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
    p.add_argument("--movie", metavar="OUT.mp4",
                   help="QA movie: the recording's frames with the tracked path drawn over "
                        "them (fixed bed orange, low confidence red, a loud caption when no "
                        "fixed bed was found), MP4 (or .avi); needs --recording")
    p.add_argument("--recording", metavar="STACK",
                   help="with --movie: the recording the track was made from")
    p.add_argument("--flat", metavar="FILE", help="with --movie: open-beam frame")
    p.add_argument("--dark", metavar="FILE", help="with --movie: dark frame")
    p.add_argument("--track", default="tracer", metavar="NAME",
                   help="with --movie: the track to draw (default 'tracer')")
    p.add_argument("--fps", type=float, default=15.0,
                   help="with --movie: frames per second of the movie (default 15)")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="with --vtk: every N-th snapshot; with --movie: every N-th frame "
                        "(default 1)")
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


def _run_movie(args):
    """The QA movie of a track over its recording."""
    import math

    import numpy as np

    from tumblerlab.errors import TumblerError
    from tumblerlab.trackfile import read_track

    from tracking.io import open_stack
    from tracking.pipeline import _full_scale
    from tracking.preprocess import Corrector, load_reference_frame
    from tracking.qa import qa_movie_mp4

    if args.recording is None:
        raise TumblerError("--movie needs --recording STACK (the recording the track was "
                           "made from)")
    if not (math.isfinite(args.fps) and args.fps > 0) or args.every < 1:
        raise TumblerError(f"--fps must be > 0 and --every >= 1; got {args.fps}, {args.every}")
    tr = read_track(args.file, args.track)
    cols = {c: tr.data[c].to_numpy() for c in ("u_px", "v_px", "apparent_diameter_px", "t",
                                               "flags", "fixed_bed") if c in tr.data}
    missing = {"u_px", "v_px", "apparent_diameter_px", "fixed_bed"} - set(cols)
    if missing:
        raise TumblerError(f"{args.file}: track '{args.track}' has no column "
                           f"{sorted(missing)[0]}; a movie needs a track written by "
                           f"tumbler track")
    extra = dict(getattr(tr.meta, "extra", {}) or {})
    with open_stack(args.recording) as src:
        if len(src) != len(cols["u_px"]):
            raise TumblerError(f"{args.recording}: {len(src)} frames but track "
                               f"'{args.track}' in {args.file} has {len(cols['u_px'])} "
                               f"samples; give the recording it was made from")
        flat = load_reference_frame(args.flat, src.shape, "flat") if args.flat else None
        dark = load_reference_frame(args.dark, src.shape, "dark") if args.dark else None
        frame0 = src.read(0)
        full = _full_scale(src, frame0)
        polarity = int(extra.get("polarity", 1))
        i0 = None if flat is not None else Corrector.estimate_i0(frame0, dark, polarity, full)
        corr = Corrector(src.shape, flat, dark, i0, polarity, full)
        warnings = [w for w in str(extra.get("warnings", "")).split(" | ") if w]
        out = qa_movie_mp4(cols, src, corr, args.movie, warnings=warnings, fps=args.fps,
                           every=args.every)
        n = len(range(0, len(src), args.every))
    fixed = int(np.sum(cols["fixed_bed"] > 0))
    print(f"wrote {out}: {n} frames at {args.fps:g} frames/s, track '{args.track}' over "
          f"{args.recording} ({fixed} fixed-bed samples)")
    if not fixed:
        import sys

        print(f"tumbler export: warning: track '{args.track}' has no fixed-bed sample; the "
              f"movie says so on every frame", file=sys.stderr)
    return 0


def run(args):
    from tumblerlab.errors import TumblerError

    if sum(x is not None for x in (args.csv, args.vtk, args.movie)) != 1:
        raise TumblerError("give one of --csv OUT (tracks as CSV), --vtk DIR (a run's "
                           "snapshots for ParaView) or --movie OUT.mp4 --recording STACK (the "
                           "tracked path over the recording)")
    if args.vtk is not None:
        return _run_vtk(args)
    if args.movie is not None:
        return _run_movie(args)
    if args.every != 1:
        raise TumblerError("--every goes with --vtk or --movie")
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
