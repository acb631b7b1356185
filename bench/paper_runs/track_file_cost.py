"""What a run part's track file costs with every bed tracked (issue 21: the 2 mm runs).

One :class:`sim.output.RunOutput` of ``--tracks`` bed tracks (the 2 mm paper scene's
metadata), ``--samples`` random samples each, flushed once (creating the tracks), then
``--append`` more samples per track flushed again: bytes per track and the times of both
flushes, for the chunk of a continued part (64 samples, ``sim.run.PART_CHUNK_SAMPLES``)
and of a 25 s run (501). Scale to 61,586 tracks by hand (the script prints it).

Run: ``PYTHONPATH=. nice -n 5 python bench/paper_runs/track_file_cost.py``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
N_BED_2MM = 61_586


def measure(folder: Path, chunk: int, n_tracks: int, n_samples: int, n_append: int) -> dict:
    """Sizes [B per track] and flush times [s] of one part file."""
    from sim import build
    from sim.output import RunOutput, provenance
    from sim.scene import load_scene, scene_to_toml

    sc = load_scene(HERE / "paper_smooth_seed21.toml")
    toml = scene_to_toml(sc)
    path = folder / f"part_{chunk}.h5"
    out = RunOutput.create(path, build.track_metadata(sc, toml), toml, sc.title, provenance(1))
    names = [f"bed_{i:07d}" for i in range(n_tracks)]
    for n in names:
        out.add_track(n, {"tracer_diameter_m": 0.002, "tracer_density_kg_m3": 1308.0,
                          "extra.particle_id": 1}, expected_samples=chunk)
    rng = np.random.default_rng(1)

    def add(count, t0, step0):
        for k in range(count):
            out.add_samples(names, t0 + k * 0.05, step0 + k * 25_000,
                            rng.uniform(-0.05, 0.05, (n_tracks, 3)),
                            rng.normal(0, 0.1, (n_tracks, 3)))

    add(n_samples, 10.0, 5_000_000)
    t = time.perf_counter()
    out.flush({})
    first = time.perf_counter() - t
    size = os.path.getsize(path) / n_tracks
    add(n_append, 20.0, 10_000_000)
    t = time.perf_counter()
    out.flush({})
    return {"bytes_per_track": size, "first_flush_s": first,
            "append_flush_s": time.perf_counter() - t}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=46, help="a 2.3 s part at 20 Hz (46)")
    ap.add_argument("--append", type=int, default=12)
    ap.add_argument("--chunks", type=int, nargs="+", default=[64, 501])
    args = ap.parse_args(argv)
    scale = N_BED_2MM / args.tracks
    with tempfile.TemporaryDirectory() as tmp:
        for chunk in args.chunks:
            r = measure(Path(tmp), chunk, args.tracks, args.samples, args.append)
            print(f"chunk {chunk}: {r['bytes_per_track'] / 1e3:.1f} kB per track "
                  f"({args.samples} samples; column data {8 * 8 * args.samples / 1e3:.1f} kB), "
                  f"first flush {r['first_flush_s']:.1f} s, append flush of {args.append} "
                  f"samples {r['append_flush_s']:.1f} s for {args.tracks:,} tracks; for "
                  f"{N_BED_2MM:,}: {r['bytes_per_track'] * N_BED_2MM / 1e9:.2f} GB, "
                  f"{r['append_flush_s'] * scale / 60:.0f} min per flush", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
