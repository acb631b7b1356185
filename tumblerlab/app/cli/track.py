"""``tumbler track``: the tracer's 3-D path from an X-ray recording."""

from __future__ import annotations

import math

from .options import (add_option_set, add_output, add_progress, add_run_options, option_values,
                      output_path, run_values, use_threads)


def register(subparsers):
    from tumblerlab.app.pipelines.options import TRACK

    p = subparsers.add_parser(
        "track", help="track the X-ray tracer through a recording into a track file",
        description="Track one X-ray-opaque tracer through a cone-beam recording (multi-page "
                    "TIFF, folder of TIFF/PNG frames, AVI/MP4, FILE.h5[:/dataset]) and write its "
                    "path in the tumbler frame (SI units) with per-sample uncertainties and "
                    "flags. Depth comes from the apparent size of the opaque core and, in the "
                    "fixed bed, from a solid-body fit.")
    p.add_argument("stack", help="the recording")
    p.add_argument("--geometry", required=True, metavar="GEOM.toml",
                   help="geometry file (distances, pixel size, view, tumbler, tracer, [case])")
    add_output(p, "file", "track file to write", metavar="TRACK.h5")
    p.add_argument("--qa", metavar="DIR", type=output_path("folder"),
                   help="write a QA figure into DIR (missing folders are created)")
    p.add_argument("--flat", metavar="FILE", help="open-beam (flat) frame or stack")
    p.add_argument("--dark", metavar="FILE", help="dark frame or stack")
    p.add_argument("--frame-rate", type=float, metavar="HZ",
                   help="frame rate [Hz] when the recording does not tell it")
    p.add_argument("--timestamps", metavar="CSV",
                   help="per-frame times: a CSV of one column of seconds, one row per frame "
                        "(default: STACK.timestamps.csv beside the recording, else the file's "
                        "own: OME-XML DeltaT, Micro-Manager ElapsedTime-ms, sub-second DateTime "
                        "tags, video PTS); gaps longer than 1.5 frame periods are reported as "
                        "dropped frames")
    p.add_argument("--exposure-s", type=float, metavar="S",
                   help="exposure of one frame [s] (a pulsed source: the pulse length); default "
                        "the recording's, else the geometry's [recording] exposure_s, else one "
                        "frame period")
    add_option_set(p, TRACK)
    add_run_options(p, threads="threads of the detection and the fits (default: all cores)")
    add_progress(p)
    p.set_defaults(func=run)


def run(args):
    from tumblerlab.errors import TumblerError

    from tumblerlab.app.pipelines.options import TRACK, track_options

    from tracking.pipeline import track

    if args.frame_rate is not None and not (math.isfinite(args.frame_rate) and args.frame_rate > 0):
        raise TumblerError(f"--frame-rate must be > 0; got {args.frame_rate}")
    options = track_options(option_values(args, TRACK))
    if args.exposure_s is not None:
        import dataclasses

        if not (math.isfinite(args.exposure_s) and args.exposure_s >= 0):
            raise TumblerError(f"--exposure-s must be >= 0; got {args.exposure_s}")
        options = dataclasses.replace(options, exposure_s=args.exposure_s)
    use_threads(run_values(args).get("threads"))
    print(_rotation_echo(args.geometry), flush=True)
    res = track(args.stack, args.geometry, args.output, flat=args.flat, dark=args.dark,
                frame_rate_hz=args.frame_rate, qa_dir=args.qa, options=options,
                progress=not args.no_progress, timestamps=args.timestamps)
    c = res.calibration
    print(f"{res.path}: {res.n_frames} frames at {res.frame_rate_hz:g} Hz, tracer found in "
          f"{res.n_found}, lost in {res.n_lost} ({res.n_unreadable} unreadable); "
          f"{res.frames_per_s:.0f} frames/s")
    if c.get("lost_at_noise_floor"):
        print(f"  {c['lost_at_noise_floor']} frames lost because their best detection was at "
              f"the noise floor of its search, measured against the frame's own noise "
              f"({c['lost_at_noise_floor_example']})")
    if c.get("n_dropped_frames"):
        print(f"  {c['n_dropped_frames']} dropped frames (after frame:count "
              f"{c['dropped_after_frames']}); times from {c['timestamps_from']}")
    if res.solid is not None:
        print(f"  fixed bed: {len(res.solid.segments)} solid-body segments, "
              f"{int(res.solid.in_fixed_bed.sum())} frames; depth from size minus fit = "
              f"{res.solid.depth_bias_m * 1e3:.2f} +- {res.solid.depth_bias_err_m * 1e3:.2f} mm")
    if "outline_radius_px" in c:
        print(f"  container outline: centre ({c['outline_centre_u_px']:.2f}, "
              f"{c['outline_centre_v_px']:.2f}) px, radius {c['outline_radius_px']:.2f} +- "
              f"{c['outline_radius_err_px']:.2f} px "
              f"(geometry: {c['outline_radius_expected_px']:.2f})"
              f" -> source_to_axis {c['source_to_axis_from_outline_m']:.4f} +- "
              f"{c['source_to_axis_from_outline_err_m']:.4f} m")
    if "axis_angle_estimate_rad" in c:
        print(f"  axis angle from the fixed bed: {c['axis_angle_estimate_rad']:.5f} +- "
              f"{c['axis_angle_err_rad']:.5f} rad")
    if "omega_estimate_rad_s" in c:
        from tumblerlab.frame import rad_s_to_rpm

        print(f"  rotation rate from the fixed bed: {c['omega_estimate_rad_s']:.4f} +- "
              f"{c['omega_estimate_err_rad_s']:.4f} rad/s "
              f"({float(rad_s_to_rpm(c['omega_estimate_rad_s'])):.4g} rpm)")
    if "opaque_diameter_estimate_m" in c:
        print(f"  opaque core from the fixed bed: {c['opaque_diameter_estimate_m'] * 1e3:.3f} +- "
              f"{c['opaque_diameter_estimate_err_m'] * 1e3:.3f} mm; exposure "
              f"{c['exposure_s'] * 1e3:.2f} ms ({c['exposure_from']})")
    if "qa_figure" in c:
        print(f"  QA figure: {c['qa_figure']}")
    return _verdict(res)


def _rotation_echo(geometry_path) -> str:
    """omega (rad/s, rpm), Froude number and the particles of a geometry file's case."""
    from sim.fill import bed_particle_count
    from tracking.geometry import Geometry

    from .options import rotation_line

    g = Geometry.from_toml(geometry_path)
    c = g.case
    try:
        d = float(c["bed_particle_diameter_m"])
        n = bed_particle_count(g.tumbler_radius_m, float(c["fill_fraction"]), d, 0.0, 0.6)
        bed = f"in a bed of about {n:,} beads of {d * 1e3:g} mm ([case], packing 0.6)"
    except (KeyError, TypeError, ValueError):
        bed = "bed not described ([case])"
    return rotation_line("track", g.omega_rad_s, g.tumbler_radius_m,
                         f"1 tracer of {g.tracer_diameter_m * 1e3:g} mm {bed}")


def _verdict(res) -> int:
    """Warn about unreadable frames (by file) and a track without a single position."""
    import sys

    from tumblerlab.app.cli import EXIT_USELESS

    unreadable = sorted(getattr(res, "unreadable_frames", {}).items())
    for _, why in unreadable[:10]:
        print(f"tumbler track: warning: unreadable, flagged lost: {why}", file=sys.stderr)
    if len(unreadable) > 10:
        print(f"tumbler track: warning: ... and {len(unreadable) - 10} more unreadable "
              f"frame(s)", file=sys.stderr)
    if res.n_found == 0:
        print(f"tumbler track: warning: the tracer was found in none of the {res.n_frames} "
              f"frames; {res.path} holds no position (is the recording blank, or scaled "
              f"unlike the flat frame? see --polarity, --min-snr)", file=sys.stderr)
        return EXIT_USELESS
    return 0
