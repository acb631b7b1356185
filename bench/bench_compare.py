"""Benchmark: split, analyse and report 10,000 circulations (issue 6: < 30 s on 2 cores).

A DEM run tagging many particles is stood in for by kinematic tracks
(:func:`compare.kinematic.kinematic_track`, 100 Hz, no noise), written to one track file
per wall kind (smooth and rough, i.e. two cases, plus an experiment-like noisy case for
the agreement table). Timed phases: reading and splitting every track
(:func:`compare.tracks.load_circulations`), then the statistics and the full report
(:func:`compare.report.build_report`, 2000 bootstrap resamples). Generating the files is
not timed.

Run: ``python bench/bench_compare.py [--circulations 10000] [--repeats 3] [--dir DIR]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def make_files(folder: Path, n_circulations: int, per_track: int = 10, seed: int = 0):
    from compare.kinematic import kinematic_metadata, kinematic_track
    from tumblerlab.trackfile import TrackWriter

    rng = np.random.default_rng(seed)
    n_tracks = int(np.ceil(n_circulations / per_track))
    cases = [("simulation", "smooth", 0.5e-3, (3e-3, 8e-3)),
             ("simulation", "rough", 2.0e-3, (1e-3, 3e-3))]
    paths = []
    for source, wall, drift, curv in cases:
        meta = kinematic_metadata(source=source, wall_kind=wall)
        path = folder / f"{source}-{wall}.h5"
        with TrackWriter(path, file_metadata=meta) as w:
            for i in range(n_tracks // len(cases)):
                n = per_track
                k = kinematic_track(n, meta=meta,
                                    start_x_m=rng.choice([-1, 1]) * rng.uniform(0.002, 0.015),
                                    drift_m=rng.normal(drift, 0.8e-3, n + 1),
                                    curvature_m=rng.uniform(*curv, n + 1),
                                    start_rho_m=rng.uniform(0.045, 0.055, n + 2),
                                    t_offset_s=rng.uniform(0, 0.01), rng=rng)
                name = f"tracer{i:05d}"
                w.create_track(name)
                cols = k.columns()
                w.append(name, **cols)
        paths.append(path)
    meta = kinematic_metadata(source="experiment", wall_kind="rough")
    path = folder / "experiment-rough.h5"
    for i in range(3):
        k = kinematic_track(per_track, meta=meta, start_x_m=-0.01, drift_m=2e-3,
                            curvature_m=2e-3, sample_rate_hz=30.0, noise_m=2e-4, rng=i)
        k.write(path, f"xray{i}", mode="w" if i == 0 else "a")
    paths.append(path)
    return paths


def run_once(paths, out: Path):
    from compare.circulations import CirculationOptions
    from compare.report import ReportOptions, build_report
    from compare.tracks import load_circulations

    t0 = time.perf_counter()
    data = load_circulations(paths, CirculationOptions(), segments_per_case=7, rng=0)
    t1 = time.perf_counter()
    build_report(data, out, ReportOptions())
    t2 = time.perf_counter()
    n = int((data.circulations["status"] == "complete").sum())
    return n, t1 - t0, t2 - t1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--circulations", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dir", default=None, help="work directory (default: a temporary one)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.dir or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        paths = make_files(folder, args.circulations)
        print(f"generated {len(paths)} files in {time.perf_counter() - t:.1f} s (not timed)")
        rows = []
        for r in range(args.repeats):
            n, split_s, report_s = run_once(paths, folder / f"report{r}")
            rows.append((split_s, report_s, split_s + report_s))
            print(f"repeat {r}: {n} complete circulations; read+split {split_s:.2f} s, "
                  f"statistics+report {report_s:.2f} s, total {split_s + report_s:.2f} s")
        med = [statistics.median(c) for c in zip(*rows)]
        print(f"median of {args.repeats}: read+split {med[0]:.2f} s, statistics+report "
              f"{med[1]:.2f} s, total {med[2]:.2f} s (target < 30 s)")


if __name__ == "__main__":
    main()
