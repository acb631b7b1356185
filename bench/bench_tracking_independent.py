"""Benchmark of ``tracking`` on independent recordings (issue 19, item 7).

The recordings are rendered by ``tests/xray_truth.py`` (no code shared with the fitter or
its forward model): the issue's geometry by default -- 720 x 720 px at 0.5 mm, source
0.55 m from the axis and 1.10 m from the detector, principal point off the image centre,
a 14 cm sphere 30 % full of glass beads ray-cast one by one (from ``sim``'s filling code),
a 3 mm tracer with a 1.5 mm opaque core, 6.5 rpm, exposures lasting the whole frame and
integrated in intensity over 12 sub-samples, gain gradient, 10 % scatter, Poisson noise.

For each frame rate it reports: frames found (all, and of those in the fixed bed), lateral
RMS of the unflagged samples, depth RMS over the unflagged path and in the fixed bed, the
actual error / reported sigma per coordinate, the flagged fraction, circulations found by
``compare.track_circulations`` against the truth's, the per-circulation drift error, and
frames/s of ``tracking.track`` end to end; beside it trackpy (``locate`` + ``link`` on
the raw frames: lateral only, as trackpy gives no depth).

Usage::

    python bench/bench_tracking_independent.py [--rates 15 30] [--seconds 20]
        [--shape 720 720] [--pixel-mm 0.5] [--bead-mm 2] [--trackpy-frames 60] [--keep DIR]
        [--no-warm-up] [--side-rates 30] [--repeats 3] [--reuse] [--no-qa]
        [--sampled-reference] [--samples] [--only-samples] [--samples-dir DIR]
        [--sample-names smooth rough]

``--samples`` also tracks the bundled recordings ``data_samples/xray_{smooth,rough}.tif``
against their truth (``truth_*.h5``, ``truth_*_circulations.csv``), with the demo's
circulation options. ``--side-rates`` adds side-view recordings (depth along the axis: not calibrated by the
rotation, every sample flagged); ``--keep DIR --reuse`` tracks again the recordings
rendered into ``DIR`` by an earlier run (the truth is pickled beside them).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def _circulation_check(res, rec):
    """Circulations found against the truth's, and the per-circulation drift error [m]."""
    from compare import track_circulations
    from tumblerlab.trackfile import read_track

    tr = read_track(res.path, "tracer")
    table = track_circulations(tr).table
    # 'gap': a circulation whose flowing-layer frames were lost (invisible at 15 frames/s);
    # its drift is still measured from the fixed bed on both sides
    done = table[table["status"].isin(["complete", "gap"])] if "status" in table else \
        table.iloc[0:0]
    truth = rec.circulations
    # a true circulation runs from one crossing below the axis to the next
    true_starts = np.array([c["t_below_axis_s"] for c in truth])
    true_x = np.array([c["x_m"] for c in truth])
    n_true = max(len(truth) - 1, 0)
    errs = []
    found = 0
    for _, row in done.iterrows():
        t0 = float(row["start_time_s"])
        k = int(np.argmin(np.abs(true_starts - t0))) if len(true_starts) else -1
        if k < 0 or k + 1 >= len(true_starts) or abs(true_starts[k] - t0) > 1.0:
            continue
        found += 1
        x0 = true_x[k]
        drift_true = (true_x[k + 1] - x0) * np.sign(x0)
        errs.append(float(row["drift_m"]) - drift_true)
    return found, n_true, errs, table["status"].value_counts().to_dict()


def _trackpy(rec, n_frames, diameter_px):
    import tifffile
    import trackpy as tp

    tp.quiet()
    frames = tifffile.imread(rec.stack, key=range(n_frames)).astype(float)
    d = int(2 * math.ceil(diameter_px) + 1) | 1
    t0 = time.perf_counter()
    feats = tp.batch(frames, d, invert=True, topn=1, engine="numba")
    tp.link(feats, search_range=40, memory=3)
    dt = time.perf_counter() - t0
    uv_true, _ = rec.camera.project(rec.mid_positions_m[:n_frames])
    fr = feats["frame"].to_numpy(int)
    e = np.hypot(feats["x"].to_numpy() - uv_true[fr, 0], feats["y"].to_numpy() - uv_true[fr, 1])
    good = e < 3 * diameter_px
    return dict(frames_per_s=n_frames / dt, found=int(good.sum()), n=n_frames,
                lateral_rms_px=float(np.sqrt(np.mean(e[good] ** 2))) if good.any() else math.nan)


def _camera(view, args):
    import xray_truth as xt

    rows, cols = args.shape
    if view == "side":
        # looking along the axis: the image shows y, z with the bed in its lower half
        return xt.Camera(view="side", shape=(rows, cols), pixel_m=args.pixel_mm * 1e-3,
                         principal_px=(cols / 2 + 23.0, rows / 2 - 17.0))
    return xt.Camera(shape=(rows, cols), pixel_m=args.pixel_mm * 1e-3,
                     principal_px=(cols / 2 + 23.0, rows / 2 - 17.0))


def _recording(rate, view, args, out):
    """Render (or, with ``--reuse``, read back) one recording; its folder and render time."""
    import pickle

    import xray_truth as xt

    d = out / (f"r{rate:g}" if view == "top" else f"{view}{rate:g}")
    saved = d / "recording.pkl"
    if args.reuse and saved.exists():
        return pickle.loads(saved.read_bytes()), d, math.nan
    scene = xt.TruthScene(bead_d_m=args.bead_mm * 1e-3)
    t0 = time.perf_counter()
    rec = xt.render_recording(d, camera=_camera(view, args), scene=scene, rate_hz=rate,
                              n_frames=int(args.seconds * rate), rng=int(rate) + 7)
    t_render = time.perf_counter() - t0
    (d / "geom.toml").write_text(xt.geometry_toml(rec))
    saved.write_bytes(pickle.dumps(rec))
    return rec, d, t_render


def run_rate(rate, args, out, view="top"):
    import statistics

    from tumblerlab.trackfile import FLAG_LOW_CONFIDENCE
    from tracking.pipeline import track

    rec, d, t_render = _recording(rate, view, args, out)
    if args.warm_up:
        track(rec.stack, d / "geom.toml", d / "warm.h5", flat=rec.flat, dark=rec.dark,
              progress=False)   # numba's cache and the page cache
    times = []
    for k in range(max(args.repeats, 1)):
        t0 = time.perf_counter()
        res = track(rec.stack, d / "geom.toml", d / "track.h5", flat=rec.flat, dark=rec.dark,
                    progress=False, qa_dir=(d / "qa") if args.qa and k == 0 else None)
        times.append(time.perf_counter() - t0)
    t_track = statistics.median(times)
    t_sampled = []
    if args.sampled_reference:
        from tracking.refine import SphereFitter

        SphereFitter.sampled_default = True   # the exposure mean by sub-positions
        try:
            for k in range(max(args.repeats, 1)):
                t0 = time.perf_counter()
                track(rec.stack, d / "geom.toml", d / "track_sampled.h5", flat=rec.flat,
                      dark=rec.dark, progress=False)
                t_sampled.append(time.perf_counter() - t0)
        finally:
            SphereFitter.sampled_default = False
    c = res.columns
    truth = rec.mid_positions_m
    err = np.column_stack([c[k] - truth[:, i] for i, k in enumerate("xyz")])
    sig = np.column_stack([c["sigma_" + k] for k in "xyz"])
    found = np.isfinite(c["x"])
    low = (np.asarray(c["flags"]) & FLAG_LOW_CONFIDENCE) > 0
    ok = found & ~low
    fixed = c["fixed_bed"] > 0
    depth_k = int(np.argmax(np.abs(res.geometry.beam)))
    lat = [k for k in range(3) if k != depth_k]

    def rms(a):
        return float(np.sqrt(np.mean(a ** 2))) * 1e3 if len(a) else math.nan
    e3 = np.linalg.norm(err, axis=1)
    layer = found & ~fixed

    def ratios(sel):
        return [float(np.sqrt(np.mean((err[sel, k] / sig[sel, k]) ** 2))) if sel.any()
                else math.nan for k in range(3)]
    # the fixed bed's depth error is one number per segment (its fitted rotation's): the
    # ratio per segment, and their RMS, is the honest sample (a handful, not hundreds)
    seg_z = []
    for s in (res.solid.segments if res.solid else []):
        sel = np.zeros(len(found), bool)
        sel[s["first_frame"]:s["last_frame"] + 1] = True
        sel &= fixed
        if sel.any():
            seg_z.append(float(np.sqrt(np.mean((err[sel, depth_k] / sig[sel, depth_k]) ** 2))))
    circ_found, circ_true, drift_err, statuses = _circulation_check(res, rec)
    np.save(d / "truth_mid_positions.npy", truth)
    (d / "truth_circulations.json").write_text(json.dumps(rec.circulations))
    row = dict(view=view, rate_hz=rate, frames=len(found), found=int(found.sum()),
               found_in_bed=float(found[rec.in_bed].mean()),
               found_in_layer=float(found[~rec.in_bed].mean()) if (~rec.in_bed).any() else 1.0,
               flagged=int((found & low).sum()),
               unflagged_over_5mm=int(np.sum(ok & (e3 > 5e-3))),
               lateral_rms_mm=[rms(err[ok, k]) for k in lat],
               lateral_rms_all_found_mm=[rms(err[found, k]) for k in lat],
               depth_rms_unflagged_mm=rms(err[ok, depth_k]),
               depth_rms_all_found_mm=rms(err[found, depth_k]),
               depth_rms_fixed_bed_mm=rms(err[fixed, depth_k]),
               sigma_ratio=[float(np.sqrt(np.mean((err[ok, k] / sig[ok, k]) ** 2)))
                            for k in range(3)],
               found_in_layer_n=f"{int(found[~rec.in_bed].sum())} of {int((~rec.in_bed).sum())}",
               rms_xyz_all_found_mm=[rms(err[found, k]) for k in range(3)],
               rms_xyz_fixed_bed_mm=[rms(err[fixed, k]) for k in range(3)],
               rms_xyz_layer_mm=[rms(err[layer, k]) for k in range(3)],
               sigma_ratio_fixed_bed=ratios(fixed),
               sigma_ratio_depth_per_segment=seg_z,
               sigma_ratio_depth_segments_rms=(float(np.sqrt(np.mean(np.square(seg_z))))
                                               if seg_z else math.nan),
               sigma_ratio_layer=ratios(layer),
               sigma_ratio_layer_unflagged=ratios(layer & ~low),
               unflagged_layer=int(np.sum(layer & ~low)),
               sigma_ratio_all_found=[
                   float(np.sqrt(np.mean((err[found, k] / sig[found, k]) ** 2)))
                   for k in range(3)],
               segments=len(res.solid.segments) if res.solid else 0,
               circulations_found=circ_found, circulations_true=circ_true,
               circulation_status=statuses,
               drift_err_median_mm=(float(np.median(np.abs(drift_err))) * 1e3
                                    if drift_err else math.nan),
               track_frames_per_s=len(found) / t_track,
               track_frames_per_s_runs=[len(found) / x for x in times],
               sampled_reference_frames_per_s_runs=[len(found) / x for x in t_sampled],
               render_s=t_render,
               load_average=os.getloadavg(),
               warnings=res.warnings,
               calibration={k: v for k, v in res.calibration.items()
                            if isinstance(v, (int, float))})
    if args.trackpy_frames:
        row["trackpy"] = _trackpy(rec, min(args.trackpy_frames, len(found)),
                                  float(np.nanmedian(c["apparent_diameter_px"])))
    return row


def run_sample(wall, out, here=None):
    """Track a bundled sample recording against its truth (``data_samples/`` or ``here``)."""
    import pandas as pd

    from compare import CirculationOptions, track_circulations
    from tracking.pipeline import track
    from tumblerlab.trackfile import FLAG_LOW_CONFIDENCE, read_track

    here = Path(here) if here else Path(__file__).resolve().parents[1] / "data_samples"
    t0 = time.perf_counter()
    res = track(here / f"xray_{wall}.tif", here / f"geometry_{wall}.toml",
                out / f"sample_{wall}.h5", flat=here / f"xray_{wall}_flat.tif",
                dark=here / f"xray_{wall}_dark.tif", progress=False)
    t_track = time.perf_counter() - t0
    c = res.columns
    truth = read_track(here / f"truth_{wall}.h5", "tracer").data
    err = np.column_stack([c[k] - np.asarray(truth[k]) for k in "xyz"])
    sig = np.column_stack([c["sigma_" + k] for k in "xyz"])
    found = np.isfinite(c["x"])
    low = (np.asarray(c["flags"]) & FLAG_LOW_CONFIDENCE) > 0
    fixed = c["fixed_bed"] > 0

    def rms(sel):
        return [float(np.sqrt(np.mean(err[sel, k] ** 2))) * 1e3 if sel.any() else math.nan
                for k in range(3)]

    def ratios(sel):
        return [float(np.sqrt(np.mean((err[sel, k] / sig[sel, k]) ** 2))) if sel.any()
                else math.nan for k in range(3)]
    opts = CirculationOptions(smoothing_s=0.1, bed_tolerance_m_s=0.12)
    table = track_circulations(read_track(res.path, "tracer"), opts).table
    done = table[table["status"].isin(["complete", "gap"])] if "status" in table else table
    true_c = pd.read_csv(here / f"truth_{wall}_circulations.csv")
    true_c = true_c[true_c["status"] == "complete"]
    found_c, drift_err = 0, []
    for _, row in done.iterrows():
        dt = np.abs(true_c["start_time_s"].to_numpy() - float(row["start_time_s"]))
        if len(dt) and dt.min() < 0.3:
            k = int(np.argmin(dt))
            found_c += 1
            drift_err.append(float(row["drift_m"]) - float(true_c["drift_m"].iloc[k]))
    seg_om = [s["omega_rad_s"] for s in res.solid.segments] if res.solid else []
    return dict(sample=wall, frames=len(found), found=int(found.sum()),
                flagged=int((found & low).sum()), fixed_bed_frames=int(fixed.sum()),
                segments=len(seg_om),
                segment_omega_over_wall=[round(o / res.geometry.omega_rad_s, 3) for o in seg_om],
                rms_xyz_all_found_mm=rms(found), rms_xyz_unflagged_mm=rms(found & ~low),
                rms_xyz_fixed_bed_mm=rms(fixed), rms_xyz_elsewhere_mm=rms(found & ~fixed),
                sigma_ratio_all_found=ratios(found), sigma_ratio_fixed_bed=ratios(fixed),
                sigma_ratio_elsewhere=ratios(found & ~fixed),
                circulations_found=found_c, circulations_true=int(len(true_c)),
                circulation_status=table["status"].value_counts().to_dict()
                if "status" in table else {},
                drift_err_median_mm=(float(np.median(np.abs(drift_err))) * 1e3
                                     if drift_err else math.nan),
                track_frames_per_s=len(found) / t_track, load_average=os.getloadavg(),
                warnings=res.warnings)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[15.0, 30.0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--shape", type=int, nargs=2, default=[720, 720])
    ap.add_argument("--pixel-mm", type=float, default=0.5)
    ap.add_argument("--bead-mm", type=float, default=2.0)
    ap.add_argument("--trackpy-frames", type=int, default=60)
    ap.add_argument("--keep", metavar="DIR")
    ap.add_argument("--no-warm-up", dest="warm_up", action="store_false",
                    help="skip the first (warm-up) run of the tracker")
    ap.add_argument("--side-rates", type=float, nargs="*", default=[],
                    help="frame rates of side-view recordings (looking along the axis)")
    ap.add_argument("--repeats", type=int, default=1,
                    help="tracking runs per recording (frames/s: their median)")
    ap.add_argument("--reuse", action="store_true",
                    help="with --keep: track the recordings already rendered there")
    ap.add_argument("--sampled-reference", action="store_true",
                    help="also time the tracker with the exposure mean taken by sub-positions "
                         "(the reference the line tables replace)")
    ap.add_argument("--no-qa", dest="qa", action="store_false",
                    help="leave out the QA figure and movie (timed with the first run)")
    ap.add_argument("--samples", action="store_true",
                    help="also track data_samples/xray_{smooth,rough}.tif against their truth")
    ap.add_argument("--only-samples", action="store_true",
                    help="track only the bundled samples")
    ap.add_argument("--samples-dir", metavar="DIR",
                    help="where the samples are (default data_samples/)")
    ap.add_argument("--sample-names", nargs="+", default=["smooth", "rough"],
                    help="which samples (xray_<name>.tif, geometry_<name>.toml, truth_<name>.h5)")
    args = ap.parse_args(argv)
    out = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_trk_ind_"))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    if args.samples or args.only_samples:
        for wall in args.sample_names:
            row = run_sample(wall, out, args.samples_dir)
            rows.append(row)
            print(json.dumps(row, indent=1, default=float), flush=True)
    if args.only_samples:
        args.rates, args.side_rates = [], []
    for view, rate in [("top", r) for r in args.rates] + [("side", r) for r in args.side_rates]:
        row = run_rate(rate, args, out, view)
        rows.append(row)
        print(json.dumps(row, indent=1, default=float), flush=True)
    (out / "bench_tracking_independent.json").write_text(json.dumps(rows, indent=1,
                                                                      default=float))
    print(f"results in {out}")


if __name__ == "__main__":
    main()
