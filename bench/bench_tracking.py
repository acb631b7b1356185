"""Benchmark of ``tracking``: end-to-end frames/s on a 1024 x 1024 16-bit TIFF stack.

Renders a paper-like recording (source 0.5 m from the axis, detector 1.0 m
from the source, 0.3 mm pixels, 14 cm tumbler, 3 mm tracer with a 2 mm
core, 6.5 rpm, 30 frames/s, the tracer rattling by 0.1 mm about its
kinematic path) into a temporary folder as an uncompressed multi-page TIFF, then measures in the same run:

1. ``tracking.track`` end to end (read, flat/dark correction, detection,
   model fit, linking, solid-body refinement, writing the track file), a few
   repeats, median frames/s, and the resident memory before/after;
2. trackpy ``locate`` (``invert=True``, ``topn=1``, its band-pass preprocessing,
   numba engine) on whole raw frames of the same stack plus ``link``, on the
   first ``--trackpy-frames`` frames;
3. the accuracy of both against the rendered truth.

Usage::

    python bench/bench_tracking.py [--frames 400] [--repeats 3] [--trackpy-frames 40]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--trackpy-frames", type=int, default=40)
    ap.add_argument("--keep", metavar="DIR", help="render into DIR and keep it")
    args = ap.parse_args(argv)

    from tracking.forward import circulation_path, render_stack
    from tracking.geometry import paper_like_geometry
    from tracking.pipeline import track

    rate = 30.0
    g = paper_like_geometry((1024, 1024), frame_rate_hz=rate)
    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_tracking_"))
    tmp.mkdir(parents=True, exist_ok=True)
    path = circulation_path(g, args.frames, rate, radii_m=(0.045, 0.055), x_m=-0.03,
                            jitter_m=1e-4, rng=2)
    t0 = time.perf_counter()
    rs = render_stack(path, g, tmp / "stack.tif", rng=1, progress=False)
    t_render = time.perf_counter() - t0
    size_mb = (tmp / "stack.tif").stat().st_size / 1e6
    print(f"machine: {os.cpu_count()} CPUs visible, numba threads "
          f"{os.environ.get('NUMBA_NUM_THREADS', 'default')}")
    print(f"rendered {args.frames} frames 1024x1024 uint16 ({size_mb:.0f} MB) in {t_render:.1f} s")
    print(f"apparent core diameter {g.diameter_range_px()[0]:.1f}..{g.diameter_range_px()[1]:.1f} px")

    # warm-up: numba compilation (cached on disk after the first run)
    track(tmp / "stack.tif", g, tmp / "warm.h5", flat=rs.flat_path, dark=rs.dark_path,
          progress=False)
    rates, rss = [], []
    for k in range(args.repeats):
        before = rss_mb()
        t0 = time.perf_counter()
        res = track(tmp / "stack.tif", g, tmp / f"track{k}.h5", flat=rs.flat_path,
                    dark=rs.dark_path, progress=False)
        dt = time.perf_counter() - t0
        rates.append(args.frames / dt)
        rss.append((before, rss_mb()))
    c = res.columns
    pos = np.column_stack([c["x"], c["y"], c["z"]])
    err = pos - rs.positions_m
    uv_err = np.column_stack([c["u_px"], c["v_px"]]) - rs.uv_px
    fixed = c["fixed_bed"] > 0
    w_size = g.depth_from_apparent_diameter(c["apparent_diameter_px"],
                                            np.column_stack([c["u_px"], c["v_px"]]))
    print(f"tracking.track end to end: {', '.join(f'{r:.0f}' for r in rates)} frames/s "
          f"(median {statistics.median(rates):.0f}); found {res.n_found}/{res.n_frames}")
    print(f"  RSS before/after each run [MB]: "
          f"{', '.join(f'{a:.0f}/{b:.0f}' for a, b in rss)}")
    print(f"  lateral RMS {np.sqrt(np.nanmean(uv_err ** 2)):.4f} px; depth RMS from size "
          f"{np.sqrt(np.nanmean((w_size - rs.depth_m) ** 2)) * 1e3:.2f} mm, fixed bed after "
          f"solid-body fit {np.sqrt(np.nanmean((c['depth_m'] - rs.depth_m)[fixed] ** 2)) * 1e3:.3f}"
          f" mm ({fixed.mean():.0%} of frames); x RMS {np.sqrt(np.nanmean(err[:, 0] ** 2)) * 1e3:.3f} mm")

    # trackpy on whole frames, same stack, same run
    import trackpy as tp
    import tifffile

    tp.quiet()
    n_tp = min(args.trackpy_frames, args.frames)
    diameter = int(2 * round(0.5 * g.diameter_range_px()[1]) + 1) + 2
    with tifffile.TiffFile(tmp / "stack.tif") as tif:
        t0 = time.perf_counter()
        feats = []
        for i in range(n_tp):
            raw = tif.pages[i].asarray()
            f = tp.locate(raw, diameter, invert=True, topn=1, preprocess=True,
                          engine="numba")
            f["frame"] = i
            feats.append(f)
        import pandas as pd

        feats = pd.concat(feats, ignore_index=True)
        linked = tp.link(feats, search_range=40, memory=3)
        dt_tp = time.perf_counter() - t0
    tp_rate = n_tp / dt_tp
    tp_err = linked.sort_values("frame")[["x", "y"]].to_numpy() - rs.uv_px[:len(linked)]
    print(f"trackpy locate+link on whole frames: {tp_rate:.1f} frames/s over {n_tp} frames; "
          f"lateral RMS {np.sqrt(np.mean(tp_err ** 2)):.3f} px")
    print(f"speed ratio tracking/trackpy: {statistics.median(rates) / tp_rate:.0f}x")
    if not args.keep:
        for p in tmp.iterdir():
            p.unlink()
        tmp.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
