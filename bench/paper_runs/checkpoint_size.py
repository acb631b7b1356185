"""How large a checkpoint of a 2 mm run is, compressed and plain (issue 21: what a session
commits to continue a run elsewhere).

Two measurements, neither a long run:

- ``--scene FILE``: the scene's engine as ``tumbler sim --check`` builds it (a lattice bed of
  the scene's count, its walls and law: :func:`sim.run.lattice_bed`), run ``--steps`` steps
  under gravity, with the loop state of a rotating run tracking every bed; saved by
  :func:`sim.checkpoint.save_checkpoint` (gzip + shuffle) and once more with compression off.
  A lattice is more regular than a flowing bed (its positions compress better, it has
  fewer contacts), so the flowing-bed figure comes from the next measurement.
- ``--checkpoint FILE``: an existing checkpoint of a flowing bed (any scale), re-saved both
  ways: bytes per particle, to scale to the 2 mm bed.

Run: ``nice -n 5 python bench/paper_runs/checkpoint_size.py --scene bench/paper_runs/paper_smooth_seed21.toml``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def _save_both(engine_state, run_state, folder: Path) -> dict:
    """Sizes [bytes] and times [s] of the checkpoint saved compressed and plain."""
    import sim.checkpoint as ck

    out = {}
    for label, filters in (("compressed", ck.COMPRESSION), ("plain", {})):
        saved = ck.COMPRESSION
        ck.COMPRESSION = filters
        try:
            path = folder / f"{label}.checkpoint"
            t0 = time.perf_counter()
            ck.save_checkpoint(path, engine_state, run_state)
            t1 = time.perf_counter()
            ck.load_checkpoint(path)
            out[label] = (path.stat().st_size, t1 - t0, time.perf_counter() - t1)
        finally:
            ck.COMPRESSION = saved
    return out


def scene_state(scene_path: Path, steps: int, threads: int):
    """(engine state, run state, particle count) of a scene's lattice bed after ``steps``."""
    import sim.tumbler
    from sim import build
    from sim.run import lattice_bed
    from sim.scene import load_scene
    from sim.state import RunState
    from sim.fill import bed_particle_count

    sc = load_scene(scene_path)
    api = sim.tumbler.engine_api()
    b = sc.bed
    n = bed_particle_count(sc.tumbler.radius_m, sc.tumbler.fill_fraction, b.diameter_m,
                           b.diameter_spread, b.packing_fraction, 0.0)
    pos, rad = lattice_bed(sc, n, np.random.default_rng([sc.seed, 2]), True)
    centres = build.wall_centres(sc)
    eng = api.Engine(pos, np.zeros_like(pos), rad, np.full(len(rad), b.density_kg_m3),
                     build.make_contact_law(sc, api), sc.dt_s,
                     gravity_m_s2=(0.0, 0.0, -sc.tumbler.gravity_m_s2),
                     walls=build.make_walls(sc, sc.tumbler.omega_rad_s, api, centres),
                     threads=threads)
    eng.run(int(steps))
    m = len(rad)
    state = RunState(scene_key=build.physics_key(sc), phase="rotate", step=int(steps),
                     settle_steps=0, settled=True, radii_m=rad,
                     densities_kg_m3=np.full(m, b.density_kg_m3),
                     tracer_rows=np.zeros(0, np.int64), bed_track_ids=np.arange(m),
                     steady=None, counts={"tracks": {}, "diagnostics": 0, "snapshots": 0},
                     results={}, threads=threads)
    return eng.get_state(), state, m, eng.n_contacts(), 0 if centres is None else len(centres)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, nargs="*", default=[])
    ap.add_argument("--checkpoint", type=Path, nargs="*", default=[])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    from sim.checkpoint import load_checkpoint

    with tempfile.TemporaryDirectory() as tmp:
        for path in args.scene:
            t0 = time.perf_counter()
            engine, run, n, contacts, n_wall = scene_state(path, args.steps, args.threads)
            built = time.perf_counter() - t0
            sizes = _save_both(engine, run, Path(tmp))
            _print(f"{path.name} (lattice bed, {args.steps} steps, {contacts} contacts, "
                   f"{n_wall} wall particles; built and run in {built:.0f} s)", n, sizes)
        for path in args.checkpoint:
            engine, run = load_checkpoint(path)
            sizes = _save_both(engine, run, Path(tmp))
            _print(f"{path} (re-saved)", len(run.radii_m), sizes)
    return 0


def _print(what, n, sizes):
    c, p = sizes["compressed"], sizes["plain"]
    print(f"{what}: {n:,} particles; compressed {c[0] / 1e6:.2f} MB ({c[0] / n:.0f} B per "
          f"particle; save {c[1]:.2f} s, load {c[2]:.2f} s), plain {p[0] / 1e6:.2f} MB "
          f"({p[0] / n:.0f} B per particle; save {p[1]:.2f} s, load {p[2]:.2f} s), ratio "
          f"{p[0] / c[0]:.2f}", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
