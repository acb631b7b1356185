"""``tumbler study sim [SCENE.toml] -o DIR`` and ``tumbler study tracking GEOM.toml -o DIR``."""

from __future__ import annotations

from .options import add_output, add_progress, add_run_options, run_values, use_threads


def _numbers(text, what, cast=float):
    from tumblerlab.errors import TumblerError

    try:
        return tuple(cast(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise TumblerError(f"{what} {text!r}: expected comma-separated numbers") from None


def register(sub):
    p = sub.add_parser("study", help="error of the observables against run time (sim: dt, "
                                     "t_c) or against frame rate (tracking)",
                       description="Two studies: 'tumbler study sim' (the engine's error "
                                   "against wall time for time steps and stiffnesses) and "
                                   "'tumbler study tracking' (the tracker's error against "
                                   "frame rate).")
    studies = p.add_subparsers(dest="study", metavar="STUDY")
    p.set_defaults(func=_no_study)

    s = studies.add_parser(
        "sim", help="error of the simulation's observables against wall time (dt, t_c)",
        description="Run a scene at dt = t_c/10, /20, /50, /100, /200 and at a stiffer and a "
                    "softer t_c; write a table (CSV, Markdown) and a plot of each "
                    "observable's error (binary-collision restitution and contact time, "
                    "energy balance, surface angle, circulation period, drift, displacement) "
                    "against wall time. Without SCENE, a small study scene that finishes in "
                    "under 10 minutes on 2 cores.")
    s.add_argument("scene", nargs="?", metavar="SCENE.toml", help="scene file (default: the "
                   "study scene, see --example)")
    add_output(s, "folder", "output folder", metavar="DIR", required=False)
    s.add_argument("--example", action="store_true", help="print the default study scene")
    add_run_options(s, duration="simulated rotation per run [s] (default: the scene's)",
                    threads="engine threads (default: all cores)")
    s.add_argument("--dt-divisors", default="10,20,50,100,200", metavar="K,K,...",
                   help="time steps t_c/K (default 10,20,50,100,200)")
    s.add_argument("--tc-factors", default="0.5,1.25", metavar="F,F,...",
                   help="t_c factors of the stiffness runs, at dt = t_c/50 (default 0.5,1.25)")
    add_progress(s)
    s.set_defaults(func=run)

    t = studies.add_parser(
        "tracking", help="error of the tracking against frame rate and noise",
        description="Study the tracking of an X-ray geometry: rms position and depth error "
                    "against frame rate for each localization method (centroid, trackpy, "
                    "model fit) and noise level, on rendered frames.")
    t.add_argument("geometry", metavar="GEOM.toml", help="geometry file")
    add_output(t, "folder", "output folder", metavar="DIR")
    t.add_argument("--frame-rates", default="25,50,100,200,400", metavar="HZ,HZ,...",
                   help="frame rates [1/s] (default 25,50,100,200,400)")
    t.add_argument("--photons", default="20000,5000", metavar="N,N,...",
                   help="noise levels: open-beam photons per pixel per frame at 100 frames/s "
                        "(default 20000,5000)")
    t.add_argument("--speed", type=float, default=0.1, metavar="M_S",
                   help="tracer speed during a frame [m/s] (motion blur; default 0.1)")
    add_run_options(t, threads="threads of the renderer and the fits (default: all cores)")
    t.set_defaults(func=_tracking)


def _no_study(args):
    from tumblerlab.errors import TumblerError

    raise TumblerError("choose a study: 'tumbler study sim [SCENE.toml] -o DIR' or "
                       "'tumbler study tracking GEOM.toml -o DIR'")


def run(args):
    from tumblerlab.errors import TumblerError
    from tumblerlab.app.pipelines.timestep_study import StudySettings, run_study, study_scene_text

    if args.example:
        print(study_scene_text(), end="")
        return 0
    if not args.output:
        raise TumblerError("-o DIR is required (the study's output folder)")
    given = run_values(args)
    from sim.scene import load_scene, parse_scene

    scene = (load_scene(args.scene) if args.scene
             else parse_scene(study_scene_text(), "<study scene>"))
    settings = StudySettings(dt_divisors=_numbers(args.dt_divisors, "--dt-divisors"),
                             tc_factors=_numbers(args.tc_factors, "--tc-factors"),
                             duration_s=given.get("duration_s"), threads=given.get("threads"),
                             progress=not args.no_progress)
    table = run_study(scene, args.output, settings)
    cols = ["case", "tc_over_dt", "wall_s", "restitution_error", "surface_angle_rad_error",
            "period_s_error"]
    print(table[cols].to_string(index=False))
    return 0


def _tracking(args):
    from pathlib import Path

    from tracking import Geometry

    from tumblerlab.errors import TumblerError
    from tracking.study import TrackingStudySettings, plot_tracking_study, run_tracking_study

    if not args.speed >= 0:
        raise TumblerError(f"--speed {args.speed!r}: expected a speed >= 0 m/s")
    rates = _numbers(args.frame_rates, "--frame-rates")
    photons = _numbers(args.photons, "--photons")
    if not rates or min(rates) <= 0 or not photons or min(photons) <= 0:
        raise TumblerError("--frame-rates and --photons: expected positive numbers")
    use_threads(run_values(args).get("threads"))
    geometry = Geometry.from_toml(args.geometry)
    settings = TrackingStudySettings(frame_rates_hz=rates, photons_per_pixel=photons,
                                     speed_m_s=args.speed)
    table = run_tracking_study(geometry, settings)
    out = Path(args.output)
    table.to_csv(out / "tracking_table.csv", index=False)
    plot_tracking_study(table, out / "tracking_error.png")
    cols = ["method", "photons_per_pixel_at_reference", "frame_rate_hz", "rms_position_m",
            "rms_depth_m", "rms_lateral_px", "n_failed"]
    (out / "tracking.md").write_text(table[cols].to_markdown(index=False)
                                     if _has_tabulate() else table[cols].to_string(index=False))
    print(table[cols].to_string(index=False))
    print(f"wrote {out / 'tracking_table.csv'} and tracking_error.png")
    return 0


def _has_tabulate():
    try:
        import tabulate  # noqa: F401
    except ImportError:
        return False
    return True
