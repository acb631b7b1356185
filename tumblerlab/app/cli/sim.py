"""``tumbler sim SCENE.toml -o RUN.h5``: run a tumbler scene (settle, then rotate).

``tumbler sim --example`` prints the commented default scene (the paper's
standard case) and warns on stderr what it costs; ``--quick-example`` prints a scene
that runs in a minute or two. ``tumbler sim SCENE --check`` prints the particle counts,
the time step, the steps, the memory and the wall time estimated from a short timed
probe, and exits without running; every run prints the same lines first. A run shows a
progress bar of simulated time, steps/s and ETA, writes periodic checkpoints next to the
output (``RUN.h5.checkpoint``) and one on SIGINT/SIGTERM; ``--resume`` continues from it.
``--continue-from CHECKPOINT -o PART2.h5`` continues the run of any copy of a checkpoint
(one committed on another machine) into a new output file, the run's next part, and
``--join PART1.h5 PART2.h5 ... -o RUN.h5`` stitches the parts into one run file.
"""

from __future__ import annotations

#: Rate of the full 2 mm standard case [particle-steps/s] measured in issue 20 on an idle
#: AMD EPYC at 2 threads; ``--example``'s warning converts the case's work with it.
STANDARD_CASE_RATE = 6.85e6


def register(sub):
    from .options import add_output, add_progress, add_run_options, output_path

    p = sub.add_parser("sim", help="simulate a rotating spherical tumbler (DEM) from a TOML "
                                   "scene; --example prints the default scene")
    p.add_argument("scene", nargs="?", help="scene file (.toml)")
    add_output(p, "file", "output HDF5 file (tracks, snapshots, diagnostics)", metavar="RUN.h5",
               required=False)
    add_run_options(p, duration="simulated rotation time [s] (overrides [time] duration_s; "
                                "with --resume, extends or shortens the run)",
                    threads="engine threads (a resumed run is bit-identical at the same count)")
    p.add_argument("--resume", action="store_true",
                   help="continue from OUTPUT.checkpoint")
    p.add_argument("--continue-from", metavar="CHECKPOINT",
                   help="write -o as the next part of the run of CHECKPOINT (a copy of a "
                        "RUN.h5.checkpoint, e.g. one committed on another machine), from its "
                        "step on; join the parts with --join")
    p.add_argument("--join", nargs="+", metavar="PART.h5",
                   help="stitch the parts of a run (1, 2, ... in order) into one run file "
                        "-o RUN.h5 for circulations and compare, and exit")
    p.add_argument("--example", action="store_true",
                   help="print the commented default scene (the paper's case: hours of "
                        "wall time) and exit")
    p.add_argument("--quick-example", action="store_true",
                   help="print a scene that runs in a minute or two (8 mm beads, soft "
                        "contacts) and exit")
    p.add_argument("--check", action="store_true",
                   help="print particle counts, dt, steps, memory and the wall time "
                        "estimated from a short timed probe here, and exit without running")
    p.add_argument("--match", metavar="TRACK.h5",
                   help="print the scene matching a track file (tumbler, fill, rotation, "
                        "wall, bed and tracer from its metadata; the tracer started where its "
                        "first complete circulation starts), commented with where each value "
                        "came from, and exit: tumbler sim --match T.h5 > scene.toml")
    add_progress(p)
    p.add_argument("--to-liggghts", metavar="DIR", type=output_path("folder"),
                   help="write the same scene as a LIGGGHTS-PUBLIC input deck into DIR "
                        "(run it with: mpirun -np N liggghts -in in.tumbler) instead of running; "
                        "missing folders are created")
    p.add_argument("--stl-max-sag", type=float, default=0.005, metavar="F",
                   help="with --to-liggghts: largest sag of the STL sphere's facets below the "
                        "true sphere, as a fraction of the smallest bead diameter (default "
                        "0.005; each halving of the facet edges quarters the sag and costs "
                        "LIGGGHTS about 2.5x the mesh time)")
    p.add_argument("--from-run", metavar="RUN.h5",
                   help="with --to-liggghts: start from the last snapshot of this tumblerlab "
                        "run (already settled) instead of the scene's own random bed")
    p.set_defaults(func=run)


def run(args):
    import sys
    from pathlib import Path

    from tumblerlab.errors import TumblerError

    from sim.scene import example_scene_text, load_scene

    if args.example:
        print(example_scene_text(), end="")
        print(_example_warning(), file=sys.stderr)
        return 0
    if args.quick_example:
        from sim.scene import quick_scene_text

        print(quick_scene_text(), end="")
        return 0
    if args.match:
        if args.scene:
            raise TumblerError("--match TRACK.h5 prints a scene; give no scene file with it")
        from tumblerlab.app.pipelines.match import match_scene

        matched = match_scene(args.match)
        for line in matched.warnings:
            print(f"tumbler sim: warning: {line}", file=sys.stderr)
        print(matched.text, end="")
        return 0
    if args.join:
        return _join(args)
    if not args.scene:
        raise TumblerError("give a scene file (tumbler sim SCENE.toml -o RUN.h5), or --example")
    if args.to_liggghts:
        return _export_liggghts(args, load_scene(args.scene))
    if args.from_run:
        raise TumblerError("--from-run goes with --to-liggghts")
    if args.threads is not None and args.threads < 1:
        raise TumblerError(f"--threads {args.threads}: expected a positive integer")
    if args.resume and args.continue_from:
        raise TumblerError("--continue-from CHECKPOINT starts a new part; give it without "
                           "--resume (which continues -o's own checkpoint)")
    if args.check:
        if args.resume or args.continue_from:
            raise TumblerError("--check estimates a new run; give it without --resume or "
                               "--continue-from")
        for line in _preamble(load_scene(args.scene), args):
            print(line, flush=True)
        return 0
    if not args.output:
        raise TumblerError("give the output file with -o RUN.h5 (or --check to estimate "
                           "the run)")
    out = Path(args.output)
    if not out.parent.is_dir():
        raise TumblerError(f"-o {out}: the folder {out.parent} does not exist")
    from .options import check_output_free

    check_output_free(out, "sim")   # another run writing it: say so first
    if args.continue_from and not Path(args.continue_from).is_file():
        raise TumblerError(f"--continue-from {args.continue_from}: no such checkpoint file")
    if out.exists() and not args.resume:
        from sim.checkpoint import checkpoint_path

        if checkpoint_path(out).exists():
            raise TumblerError(f"{out}: exists with a checkpoint; continue it with --resume, "
                               f"or remove it to start afresh")
    scene = load_scene(args.scene)
    from sim.tumbler import run_scene

    for line in _preamble(scene, args):
        print(line, flush=True)

    shown = []

    def warn(text):
        shown.append(text)
        line = f"tumbler sim: warning: {text}"
        if args.no_progress:
            print(line, file=sys.stderr, flush=True)
        else:
            from tqdm import tqdm

            tqdm.write(line, file=sys.stderr)

    result = run_scene(scene, out, duration_s=args.duration, threads=args.threads,
                       resume=args.resume, progress=not args.no_progress, on_warning=warn,
                       continue_from=args.continue_from)
    for text in result.warnings:   # those of the run before a resume
        if text not in shown:
            warn(text)
    res = result.results
    part = res.get("part", {})
    if part.get("number", 1) > 1:
        print(f"{out}: part {part['number']} of the run, from rotation step {part['step']} "
              f"(t = {part['t_s']:.6g} s) of checkpoint sha256 "
              f"{part['continued_from']['checkpoint_sha256']}", flush=True)
    if result.status == "interrupted":
        print(f"tumbler sim: interrupted ({res.get('interrupted_by')}) at rotation time "
              f"{result.time_s:.4g} s; checkpoint written. Continue with:\n"
              f"  tumbler sim {args.scene} -o {out} --resume", flush=True)
        return 130
    settle = res.get("settle", {})
    steady = res.get("steady_time_s")
    print(f"{out}: {res.get('n_bed')} bed particles + {res.get('n_tracers')} tracer(s), "
          f"{result.time_s:.4g} s of rotation; fill reached "
          f"{settle.get('fill_fraction_reached', float('nan')):.3f} (packing "
          f"{settle.get('packing_fraction_reached', float('nan')):.3f}); steady flow "
          + (f"from t = {steady:.3g} s" if steady is not None else "not detected"))
    est = res.get("error_estimate")
    if est:
        probe = est["probe"]
        print(f"error estimate: dt = t_c/{1 / est['dt_over_t_c']:.3g}; binary collision: "
              f"restitution {100 * probe['restitution_rel_error']:+.3g} %, contact time "
              f"{100 * probe['contact_time_rel_error']:+.3g} %, elastic energy "
              f"{est['energy_balance_residual']:+.2g}; largest overlap "
              f"{100 * est['max_overlap_ratio']:.3g} % of d; {est['wall_s']:.4g} s wall, "
              f"{est['steps_per_s']:.4g} steps/s")
    from tumblerlab.trackfile import list_tracks

    if not list_tracks(out):
        print(f"tumbler sim: {out} holds no track (no [[tracer]], [output] "
              f"bed_track_fraction = {scene.output.bed_track_fraction:g}): nothing for "
              f"circulations or compare", file=sys.stderr)
        return 3
    return 0


def _join(args):
    """``--join PART1.h5 PART2.h5 ... -o RUN.h5``: one run file from its parts."""
    from pathlib import Path

    from tumblerlab.errors import TumblerError

    from sim.output import join_parts

    if not args.output:
        raise TumblerError("--join: give the joined run file with -o RUN.h5")
    if args.scene:
        raise TumblerError("--join stitches part files; give no scene file with it")
    missing = [p for p in args.join if not Path(p).is_file()]
    if missing:
        raise TumblerError(f"--join {missing[0]}: no such file")
    if any(Path(p).resolve() == Path(args.output).resolve() for p in args.join):
        raise TumblerError(f"-o {args.output}: is one of the parts; give the joined run "
                           f"another file")
    report = join_parts(args.join, args.output)
    kept = ", ".join(f"{Path(p['file']).name} {p['samples_kept']:,}" for p in report["parts"])
    print(f"{args.output}: {report['n_tracks']:,} tracks joined from {len(report['parts'])} "
          f"parts (samples kept: {kept}); last diagnostics at t = {report['t_end_s']:.6g} s")
    return 0


def _preamble(scene, args) -> list[str]:
    """The first lines of every run and of ``--check``: the rotation echo, the choice of
    ``dt = "auto"``, counts, steps, memory and the estimated wall time."""
    import sim.tumbler
    from sim.run import estimate_run

    lines = [_rotation_echo(scene)]
    if scene.time_step_choice is not None:
        lines.append(scene.time_step_choice.summary())
    est = estimate_run(scene, duration_s=args.duration, threads=args.threads,
                       api=sim.tumbler.engine_api())
    return lines + est.lines(scene.contact.collision_time_s)


def _example_warning() -> str:
    """``--example``'s stderr line: what the paper's case costs, and a quick scene."""
    import math

    from sim.fill import bed_particle_count
    from sim.run import _duration
    from sim.scene import default_scene

    sc = default_scene()
    b = sc.bed
    n = len(sc.tracers) + bed_particle_count(
        sc.tumbler.radius_m, sc.tumbler.fill_fraction, b.diameter_m, b.diameter_spread,
        b.packing_fraction, sum(math.pi / 6 * t.diameter_m ** 3 for t in sc.tracers))
    steps = round(sc.time.duration_s / sc.dt_s)
    settle = round(sc.settle.max_duration_s / sc.dt_s)
    return (f"tumbler sim: warning: the paper's full case ({n:,} particles, {steps:,} "
            f"rotating steps of {sc.dt_s:g} s, up to {settle:,} settling) takes about "
            f"{_duration(n * steps / STANDARD_CASE_RATE)} of rotation on a 2-core "
            f"workstation (at the {STANDARD_CASE_RATE / 1e6:g} M particle-steps/s measured on "
            f"an idle AMD EPYC, issue 20); 'tumbler sim FILE --check' times it on this "
            f"machine. Try a quick scene first (a minute or two): "
            f"tumbler sim --quick-example > quick.toml && tumbler sim quick.toml -o quick.h5")


def _rotation_echo(scene) -> str:
    """omega (rad/s, rpm), Froude number and particle counts of a scene, before it runs."""
    import math

    from sim.fill import bed_particle_count

    from .options import rotation_line

    b = scene.bed
    tracer_volume = sum(math.pi / 6 * t.diameter_m ** 3 for t in scene.tracers)
    n_bed = bed_particle_count(scene.tumbler.radius_m, scene.tumbler.fill_fraction,
                               b.diameter_m, b.diameter_spread, b.packing_fraction,
                               tracer_volume)
    wall = "smooth wall" if scene.wall.kind == "smooth" else \
        f"rough wall of {scene.wall.particle_diameter_m * 1e3:g} mm beads"
    return rotation_line("sim", scene.tumbler.omega_rad_s, scene.tumbler.radius_m,
                         f"{n_bed:,} bed particles of {b.diameter_m * 1e3:g} mm + "
                         f"{len(scene.tracers)} tracer(s), {wall}")


def _export_liggghts(args, scene):
    """``--to-liggghts DIR``: write the deck, print what was written and how to run it."""
    from tumblerlab.errors import TumblerError

    from sim.peers.export import export_to_liggghts

    if not 0.0 < args.stl_max_sag <= 0.1:
        raise TumblerError(f"--stl-max-sag {args.stl_max_sag:g}: expected a fraction of the "
                           f"bead diameter in (0, 0.1]")
    record = export_to_liggghts(scene, args.to_liggghts, from_run=args.from_run,
                                duration_s=args.duration, max_sag_fraction=args.stl_max_sag)
    mesh = (f"STL sphere of {record['stl_facets']} facets (sag "
            f"{1e6 * record['stl_sag_m']:.1f} um)" if record["stl_facets"] else "")
    wall = (f"{record['n_wall_particles']} wall particles"
            + (f" backed by an {mesh}" if mesh else "") if scene.wall.kind == "rough" else mesh)
    tracked = (f"; tracked beds: tumbler import {args.to_liggghts}/tracks.dump ..."
               if record["bed_dump_particles"] else "")
    print(f"{args.to_liggghts}/in.tumbler: {record['n_mobile']} particles, {wall}, "
          f"{record['n_settle_steps']} settling + {record['n_steps']} rotating steps of "
          f"{record['dt_s']:g} s; per-type-pair k_n (largest contact-time error "
          f"{100 * record['max_contact_time_error']:.1f} %)\n"
          f"run: cd {args.to_liggghts} && mpirun -np 2 liggghts -in in.tumbler\n"
          f"then: tumbler import {args.to_liggghts}/tracer.dump -o TRACK.h5 --metadata "
          f"{args.to_liggghts}/case.toml "
          f"--timestep-s {record['dt_s']:g}{tracked}")
    return 0
