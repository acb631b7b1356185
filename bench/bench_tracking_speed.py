"""Benchmark of ``tracking`` speed on a 1024 x 1024 16-bit independent recording (issue 19 item 7).

The recording is rendered by ``tests/xray_truth.py`` (no code shared with the fitter):
the issue's geometry at 1024 x 1024 px of 0.35 mm (a 1.5 mm core about 9 px wide), 15
frames/s, exposures lasting the whole frame, 12 s (180 frames, 378 MB uncompressed,
memory-mapped by the reader). In one run it measures:

1. ``tracking.track`` end to end (read, correct, detect, fit, link, solid-body stage,
   write) of this tree and, with ``--baseline-tree DIR``, of another checkout (e.g. the
   commit before a change), alternately, each in its own process after a warm-up run:
   median frames/s of ``--repeats`` runs and the ratio of the medians, and the CPU time
   per frame (all threads of the process: on a loaded machine the steadier measure of
   the work, since wall time there depends on what else runs);
2. trackpy ``batch`` (``locate`` with ``invert=True, topn=1``, numba engine) + ``link``
   on the first ``--trackpy-frames`` raw frames of the same file;
3. where the time goes: one cProfile'd run of this tree (process CPU time), its CPU
   seconds and CPU-ms per frame per stage, and the bytes read from the recording per
   frame (what 300 frames/s would read per second);
4. the unit costs of the two paths per frame: a whole-frame read + binned attenuation
   (the search path) against one window read + correction (the window path);
5. each thread's own CPU per stage (``time.thread_time`` around each stage's function:
   the profile's process CPU time charges a main-thread stage with the fit worker's
   time while it runs).

Usage::

    python bench/bench_tracking_speed.py [--keep DIR] [--reuse] [--repeats 3]
        [--trackpy-frames 40] [--tree DIR] [--baseline-tree DIR] [--seconds 12]

``--keep DIR --reuse`` tracks a recording rendered there before (the layout of
``bench_tracking_independent.py``: ``DIR/r15/``). Run it with ``NUMBA_NUM_THREADS`` set.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

#: cProfile entries (file suffix, function) summed into each stage; cumulative times,
#: so a stage includes what it calls (the stages overlap where one calls another)
STAGES = {
    "model fits (fit_batch)": [("_refine_kernels.py", "fit_batch")],
    "whole-frame searches (_full_search, incl. their fits)": [("pipeline.py", "_full_search")],
    "matched filter (search)": [("detect.py", "search")],
    "  of it the correlation (cv2)": [("~", "<matchTemplate>"), ("~", "<filter2D>")],
    "  of it noise estimate": [("detect.py", "noise")],
    "window correction (transmission)": [("preprocess.py", "transmission")],
    "whole-frame binned attenuation": [("preprocess.py", "binned_attenuation")],
    "first pass (step + flush: window searches and fits)": [("pipeline.py", "step"),
                                                             ("pipeline.py", "flush")],
    "after the pass (_finish: exposure refit, gaps, solid body)": [("pipeline.py", "_finish")],
    "  of it solid-body stage": [("pipeline.py", "_solid_body")],
    "    of it fixed-bed segments (solid_body_depth)": [("correct.py", "solid_body_depth")],
    "      of them segment fits (fit_arc)": [("motion.py", "fit_arc")],
    "      of them rigid windows (solid_body_windows, incl. in fit_arc)": [
        ("motion.py", "solid_body_windows")],
    "    of it flowing-layer passages (recover_layer, incl. their fits)": [
        ("pipeline.py", "recover_layer")],
    "      of them the grid's paths (layer_trail_paths)": [("motion.py", "layer_trail_paths")],
    "      of them the grid's scores (_passage_scores; inline before)": [
        ("pipeline.py", "_passage_scores")],
    "      of them the grid's response samples (sample_response; numba after)": [
        ("motion.py", "sample_response")],
    "    of it predicted-position fits (recover_predicted)": [
        ("pipeline.py", "recover_predicted")],
    "  of it gap filling": [("pipeline.py", "fill_gaps")],
    "  of it exposure refit": [("pipeline.py", "refit_exposure")],
    "setup (outline, polarity, flat/dark)": [("calibrate.py", "estimate_outline"),
                                             ("calibrate.py", "estimate_polarity"),
                                             ("pipeline.py", "_reference")],
}

_RUN_ONE = r"""
import json, sys, time
from tracking.pipeline import track
stack, geom, out, flat, dark = sys.argv[1:6]
track(stack, geom, out + ".warm.h5", flat=flat, dark=dark, progress=False)
t0, c0 = time.perf_counter(), time.process_time()
res = track(stack, geom, out, flat=flat, dark=dark, progress=False)
dt, cpu = time.perf_counter() - t0, time.process_time() - c0
import tracking
print(json.dumps(dict(seconds=dt, cpu_seconds=cpu, frames=res.n_frames, found=res.n_found,
                      tree=tracking.__file__)))
"""


def _timed_run(tree, rec, d, tag):
    """One warm-up and one timed ``track`` in a fresh process importing ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", _RUN_ONE, str(rec.stack), str(d / "geom.toml"),
                          str(d / f"speed_{tag}.h5"), str(rec.flat), str(rec.dark)],
                         env=env, cwd=str(tree), capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"track in {tree} failed:\n{out.stderr[-3000:]}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["load_average"] = os.getloadavg()
    return row


class _CountingReads:
    """Counts the bytes a frame source hands out (whole frames and windows)."""

    def __init__(self, cls):
        self.cls, self.bytes, self.frames, self.windows = cls, 0, 0, 0
        self._read, self._window = cls._read, cls.read_window

    def __enter__(self):
        me = self

        def _read(src, i):
            a = me._read(src, i)
            me.bytes += a.nbytes
            me.frames += 1
            return a

        def read_window(src, i, r0, r1, c0, c1):
            a = me._window(src, i, r0, r1, c0, c1)
            me.bytes += a.nbytes
            me.windows += 1
            return a
        self.cls._read, self.cls.read_window = _read, read_window
        return self

    def __exit__(self, *exc):
        self.cls._read, self.cls.read_window = self._read, self._window


def _stage_times(stats):
    out = {}
    for name, keys in STAGES.items():
        tot = 0.0
        for (file, line, func), (_, _, _, ct, _) in stats.stats.items():
            for suffix, fn in keys:
                if func == fn and (suffix == "~" and file == "~" or file.endswith(suffix)):
                    tot += ct
        out[name] = tot
    return out


def profile_run(rec, d):
    """One cProfile'd ``track`` of this tree: stage times, bytes read, searches."""
    from tracking.io import TiffStack
    from tracking.pipeline import track

    track(rec.stack, d / "geom.toml", d / "prof_warm.h5", flat=rec.flat, dark=rec.dark,
          progress=False)
    from tracking.refine import SphereFitter

    fit, n_fitted = SphereFitter.fit, [0]

    def counting_fit(self, data, *a, **kw):
        n_fitted[0] += len(data)
        return fit(self, data, *a, **kw)
    SphereFitter.fit = counting_fit
    # process CPU time (all threads: the fit worker's time shows in the stage waiting for
    # it), the steadier measure on a shared machine
    pr = cProfile.Profile(time.process_time)
    with _CountingReads(TiffStack) as reads:
        t0 = time.perf_counter()
        c0 = time.process_time()
        pr.enable()
        res = track(rec.stack, d / "geom.toml", d / "prof.h5", flat=rec.flat, dark=rec.dark,
                    progress=False)
        pr.disable()
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    SphereFitter.fit = fit
    st = pstats.Stats(pr)
    n = res.n_frames
    stages = _stage_times(st)
    return dict(seconds=dt, cpu_seconds=cpu, frames=n, stages_cpu_s=stages,
                stages_cpu_ms_per_frame={k: 1e3 * v / n for k, v in stages.items()},
                windows_fitted=n_fitted[0],
                fit_ms_per_window=1e3 * stages["model fits (fit_batch)"] / max(n_fitted[0], 1),
                whole_frame_reads=reads.frames, window_reads=reads.windows,
                bytes_read_per_frame=reads.bytes / n,
                mb_per_s_at_300=reads.bytes / n * 300 / 1e6,
                load_average=os.getloadavg())


#: functions timed by :func:`thread_stages` (module, object, attribute, label); a stage
#: holds what it calls, so the rows overlap
THREAD_STAGES = [
    ("tracking.pipeline", "_Run", "step", "first pass: step (window and whole-frame searches)"),
    ("tracking.pipeline", "_Run", "_window_search", "  window searches (every stage)"),
    ("tracking.pipeline", "_Run", "_full_search", "  whole-frame searches, their fits"),
    ("tracking.pipeline", "_Run", "flush", "first pass: flush (queue, collect)"),
    ("tracking.refine", "SphereFitter", "fit", "model fits (SphereFitter.fit)"),
    ("tracking.pipeline", None, "_finish", "after the pass (_finish)"),
    ("tracking.pipeline", "_Run", "fill_gaps", "  gap filling"),
    ("tracking.pipeline", "_Run", "refit_exposure", "  exposure refit"),
    ("tracking.pipeline", None, "_solid_body", "  solid-body stage"),
    ("tracking.correct", None, "solid_body_depth", "    fixed-bed segments"),
    ("tracking.pipeline", "_Run", "recover_predicted", "  predicted-position searches, fits"),
    ("tracking.pipeline", "_Run", "recover_layer", "    flowing-layer passages"),
    ("tracking.pipeline", "_Run", "_passage_scores", "      of them the grid's scores"),
    ("tracking.pipeline", None, "estimate_outline", "setup: container outline"),
    ("tracking.pipeline", None, "_reference", "setup: flat and dark"),
    ("tracking.pipeline", "_Run", "__init__", "setup: run state"),
]


def thread_stages(rec, d):
    """CPU-ms per frame per stage, each thread's own (``time.thread_time`` around each
    function of :data:`THREAD_STAGES`): unlike the profile, a stage of the main thread
    does not take in the fit worker's time while it runs. The model fits are split by
    thread (the first pass's in the worker, the others in the main thread)."""
    import functools
    import importlib
    import threading
    from collections import defaultdict

    from tracking.pipeline import track

    spent, saved = defaultdict(float), []
    for mod, obj, attr, label in THREAD_STAGES:
        owner = importlib.import_module(mod)
        owner = getattr(owner, obj) if obj else owner
        fn = getattr(owner, attr)
        saved.append((owner, attr, fn))

        def timed(*a, _fn=fn, _label=label, **kw):
            t0 = time.thread_time()
            try:
                return _fn(*a, **kw)
            finally:
                where = "" if threading.current_thread() is threading.main_thread() else \
                    " [worker thread]"
                spent[_label + where] += time.thread_time() - t0
        setattr(owner, attr, functools.wraps(fn)(timed))
    try:
        kw = dict(flat=rec.flat, dark=rec.dark, progress=False)
        track(rec.stack, d / "geom.toml", d / "stages_warm.h5", **kw)
        spent.clear()
        c0, m0 = time.process_time(), time.thread_time()
        res = track(rec.stack, d / "geom.toml", d / "stages.h5", **kw)
        cpu, main = time.process_time() - c0, time.thread_time() - m0
    finally:
        for owner, attr, fn in saved:
            setattr(owner, attr, fn)
    n = res.n_frames
    return dict(cpu_ms_per_frame=1e3 * cpu / n, main_thread_cpu_ms_per_frame=1e3 * main / n,
                stages_cpu_ms_per_frame={k: 1e3 * v / n for k, v in spent.items()},
                full_frame_searches=res.calibration.get("full_frame_searches"),
                load_average=os.getloadavg())


def unit_costs(rec, d_mid, n=40):
    """Median ms per frame of the whole-frame search path (read, 2 x 2 binned attenuation,
    matched filter and its noise) and of the window path (an 80 x 80 px window read,
    corrected, searched), float32 against the float64 / stride-2 reference."""
    from tracking.detect import MatchedFilter
    from tracking.io import open_stack
    from tracking.preprocess import Corrector, load_reference_frame

    with open_stack(rec.stack) as src:
        flat = load_reference_frame(rec.flat, src.shape, "flat")
        dark = load_reference_frame(rec.dark, src.shape, "dark")
        out = {}
        for name, dtype in (("float32", np.float32), ("float64 reference", np.float64)):
            corr = Corrector(src.shape, flat, dark, dtype=dtype)
            filt, wfilt = MatchedFilter(0.5 * d_mid), MatchedFilter(d_mid)
            # the reference row: float64 correction, strided binning, matchTemplate, stride-2 noise
            filt.reference = wfilt.reference = dtype == np.float64
            whole, win = [], []
            for i in range(n):
                t0 = time.perf_counter()
                att = corr.binned_attenuation(np.asarray(src.read(i)), 2)
                resp = filt.response(att)
                (filt.noise_reference if filt.reference else filt.noise)(resp)
                whole.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                raw = src.read_window(i, 400, 480, 400, 480)
                t, w = corr.transmission(raw, 400, 400)
                a = -np.log(np.clip(t, 1e-4, None))
                wfilt.search(a, max_candidates=1)
                win.append(time.perf_counter() - t0)
            out[name] = dict(whole_frame_search_ms=1e3 * statistics.median(whole),
                             window_ms=1e3 * statistics.median(win))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="DIR")
    ap.add_argument("--reuse", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--trackpy-frames", type=int, default=40)
    ap.add_argument("--baseline-tree", metavar="DIR",
                    help="a checkout of the code to compare against (e.g. git archive of "
                         "the commit before), timed alternately with this tree")
    ap.add_argument("--tree", metavar="DIR", default=str(ROOT),
                    help="the checkout timed as 'this tree' (default this one; a git archive "
                         "of a commit keeps others' uncommitted edits out)")
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--no-profile", dest="profile", action="store_false")
    ap.add_argument("--profile-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    from bench_tracking_independent import _recording, _trackpy

    out = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_trk_speed_"))
    out.mkdir(parents=True, exist_ok=True)
    rargs = argparse.Namespace(reuse=args.reuse, bead_mm=2.0, seconds=args.seconds,
                               shape=[1024, 1024], pixel_mm=0.35)
    rec, d, t_render = _recording(15.0, "top", rargs, out)
    if args.profile_only:
        from tracking.geometry import Geometry

        g = Geometry.from_toml(d / "geom.toml")
        import tracking

        row = dict(profile=profile_run(rec, d), profiled_tree=tracking.__file__)
        if hasattr(tracking.pipeline, "_finish"):
            row["thread_stages"] = thread_stages(rec, d)
        from tracking.preprocess import Corrector

        if hasattr(Corrector, "default_dtype"):   # a tree before the float32 path has no A/B
            row["unit_costs"] = unit_costs(rec, float(g.apparent_diameter_px(g.source_to_axis_m)))
        print(json.dumps(row, default=float))
        return 0
    report = dict(machine=f"{os.cpu_count()} CPUs visible, NUMBA_NUM_THREADS="
                          f"{os.environ.get('NUMBA_NUM_THREADS', 'default')}",
                  recording=str(rec.stack), render_s=t_render,
                  stack_mb=Path(rec.stack).stat().st_size / 1e6)
    trees = [("this tree", Path(args.tree).resolve())]
    if args.baseline_tree:
        trees.append(("baseline", Path(args.baseline_tree).resolve()))
    runs = {name: [] for name, _ in trees}
    for k in range(max(args.repeats, 1)):
        for name, tree in (trees if k % 2 == 0 else trees[::-1]):
            row = _timed_run(tree, rec, d, f"{name.replace(' ', '_')}{k}")
            runs[name].append(row)
            print(f"{name}: {row['frames'] / row['seconds']:.2f} frames/s, "
                  f"{1e3 * row['cpu_seconds'] / row['frames']:.1f} CPU-ms per frame "
                  f"(found {row['found']}/{row['frames']}; load {row['load_average'][0]:.2f})",
                  flush=True)
    med = {name: statistics.median(r["frames"] / r["seconds"] for r in rows)
           for name, rows in runs.items()}
    cpu = {name: statistics.median(1e3 * r["cpu_seconds"] / r["frames"] for r in rows)
           for name, rows in runs.items()}
    report["track_runs"] = runs
    report["track_cpu_ms_per_frame_median"] = cpu
    report["track_frames_per_s_median"] = med
    if args.baseline_tree:
        report["ratio_this_over_baseline"] = med["this tree"] / med["baseline"]
        report["cpu_ratio_baseline_over_this"] = cpu["baseline"] / cpu["this tree"]
    from tracking.geometry import Geometry

    g = Geometry.from_toml(d / "geom.toml")
    d_mid = float(g.apparent_diameter_px(g.source_to_axis_m))
    if args.trackpy_frames:
        tp_row = _trackpy(rec, min(args.trackpy_frames, len(rec.t_s)), d_mid)
        tp_row["load_average"] = os.getloadavg()
        report["trackpy"] = tp_row
        report["ratio_this_over_trackpy"] = med["this tree"] / tp_row["frames_per_s"]
        print(f"trackpy: {tp_row['frames_per_s']:.2f} frames/s over {tp_row['n']} frames "
              f"(found {tp_row['found']}, lateral {tp_row['lateral_rms_px']:.3f} px)", flush=True)
    if args.profile:
        # in a process importing the timed tree (this process imports the working tree)
        env = dict(os.environ, PYTHONPATH=str(Path(args.tree).resolve()))
        got = subprocess.run([sys.executable, __file__, "--profile-only", "--keep", str(out),
                              "--reuse"], env=env, capture_output=True, text=True, check=False)
        if got.returncode != 0:
            raise SystemExit(f"profile run failed:\n{got.stderr[-3000:]}")
        report.update(json.loads(got.stdout.strip().splitlines()[-1]))
    print(json.dumps(report, indent=1, default=float))
    (out / "bench_tracking_speed.json").write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
