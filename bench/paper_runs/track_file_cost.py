"""What a run part's track file costs with every bed tracked (issue 21: the 2 mm runs).

One :class:`sim.output.RunOutput` of ``--tracks`` bed tracks (the 2 mm paper scene's
metadata; one track set since track-file format 3), ``--samples`` random samples each,
flushed once (creating the set), then ``--append`` more samples flushed again: bytes per
track, the times of both flushes, and the time to read every track back
(``tumblerlab.trackfile.iter_tracks``), for the chunk of a continued part (64 samples,
``sim.run.PART_CHUNK_SAMPLES``) and of a 25 s run (501). Printed also scaled to 61,586
tracks (exact when ``--tracks 61586``).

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
    """Sizes [B per track], flush, read and join times [s] of one part file."""
    one = _part(folder / f"part_{chunk}a.h5", chunk, n_tracks, n_samples, n_append, 10.0)
    _part(folder / f"part_{chunk}b.h5", chunk, n_tracks, n_samples, n_append, 40.0)
    one["join_s"] = _join(folder, chunk)
    return one


def _join(folder: Path, chunk: int) -> float:
    """The track part of ``tumbler sim --join`` of the two parts (its /sim part is small):
    each part's set read whole and appended to a new file's set."""
    from sim.output import _join_set
    from tumblerlab.trackfile import TrackWriter, read_metadata

    parts = [folder / f"part_{chunk}a.h5", folder / f"part_{chunk}b.h5"]
    t = time.perf_counter()
    with TrackWriter(folder / "joined.h5", "w", file_metadata=read_metadata(parts[0])) as w:
        _join_set(w, "beds", parts, [None, None], [-1, -1], {"bed": 1, "tracer": 1},
                  [0, 0], {})
    return time.perf_counter() - t


def _part(path: Path, chunk: int, n_tracks: int, n_samples: int, n_append: int,
          t0: float) -> dict:
    """Write one part file; its size [B per track] and flush times [s]."""
    from sim import build
    from sim.output import RunOutput, provenance
    from sim.scene import load_scene, scene_to_toml
    from tumblerlab.trackfile import iter_tracks

    sc = load_scene(HERE / "paper_smooth_seed21.toml")
    toml = scene_to_toml(sc)
    out = RunOutput.create(path, build.track_metadata(sc, toml), toml, sc.title, provenance(1))
    names = [f"bed_{i:07d}" for i in range(n_tracks)]
    rng = np.random.default_rng(1)
    out.add_track_set("beds", names, {
        "tracer_diameter_m": rng.uniform(1.9e-3, 2.1e-3, n_tracks),
        "tracer_density_kg_m3": np.full(n_tracks, 1308.0),
        "extra.particle_id": np.arange(n_tracks)}, expected_samples=chunk)

    def add(count, t0, step0):
        for k in range(count):
            out.add_samples("beds", names, t0 + k * 0.05, step0 + k * 25_000,
                            rng.uniform(-0.05, 0.05, (n_tracks, 3)),
                            rng.normal(0, 0.1, (n_tracks, 3)))

    add(n_samples, t0, 5_000_000)
    t = time.perf_counter()
    out.flush({})
    first = time.perf_counter() - t
    size = os.path.getsize(path) / n_tracks
    add(n_append, t0 + 10.0, 10_000_000)
    t = time.perf_counter()
    out.flush({})
    append = time.perf_counter() - t
    t = time.perf_counter()
    n_read = sum(1 for _ in iter_tracks(path))
    assert n_read == n_tracks
    return {"bytes_per_track": size, "first_flush_s": first, "append_flush_s": append,
            "read_all_s": time.perf_counter() - t}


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
            for f in Path(tmp).glob("*.h5"):
                f.unlink()
            print(f"chunk {chunk}: {r['bytes_per_track'] / 1e3:.1f} kB per track "
                  f"({args.samples} samples; column data {8 * 7 * args.samples / 1e3:.1f} kB), "
                  f"first flush {r['first_flush_s']:.1f} s, append flush of {args.append} "
                  f"samples {r['append_flush_s']:.1f} s, every track read back "
                  f"{r['read_all_s']:.1f} s, for {args.tracks:,} tracks; for "
                  f"{N_BED_2MM:,}: {r['bytes_per_track'] * N_BED_2MM / 1e9:.2f} GB, "
                  f"{r['append_flush_s'] * scale:.1f} s per append flush, "
                  f"{r['read_all_s'] * scale:.0f} s to read, "
                  f"{r['join_s'] * scale:.0f} s to join two such parts' tracks", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
