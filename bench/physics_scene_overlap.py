"""Largest overlap while the physics tests' small scene settles, for several seeds.

The scene of tests/test_sim_tumbler_physics.py (read from that file: SMALL), with its
collision time and step, built as ``sim.run`` builds it, run through the settling only,
the largest overlap / smaller diameter sampled every ``--every`` steps (the engine's own
guard looks every 1000 steps). Prints one line per wall and seed. The engine stops a run
whose overlap passes 10 %; the test scene must stay far below it for every seed and CPU
(run once more with NUMBA_CPU_NAME=generic and a separate NUMBA_CACHE_DIR).

    NUMBA_NUM_THREADS=1 python bench/physics_scene_overlap.py --seeds 1 2 3 4 5 6 7 8
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import time
from pathlib import Path

import numpy as np

from sim import build
from sim.fill import is_settled, settle_time_floor_s
from sim.scene import parse_scene

ROOT = Path(__file__).resolve().parents[1]


def physics_test_module():
    """tests/test_sim_tumbler_physics.py, for its scene text and sizes."""
    spec = importlib.util.spec_from_file_location(
        "physics_scene", ROOT / "tests" / "test_sim_tumbler_physics.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def settling_peak(text, every, t_max_s):
    """(peak overlap ratio, its time [s], settled time [s] or None, wall [s])."""
    sc = parse_scene(text, "physics-scene")
    api = build.engine_api()
    bed = build.initial_bed(sc, np.random.default_rng(sc.seed))
    eng = api.Engine(bed.positions_m, np.zeros_like(bed.positions_m), bed.radii_m,
                     bed.densities_kg_m3, build.make_contact_law(sc, api), sc.time.time_step_s,
                     gravity_m_s2=(0, 0, -sc.tumbler.gravity_m_s2),
                     walls=build.make_walls(sc, 0.0, api), threads=1)
    is_bed = np.ones(len(bed.radii_m), bool)
    is_bed[bed.tracer_rows] = False
    floor = settle_time_floor_s(sc.tumbler.radius_m, sc.tumbler.gravity_m_s2)
    peak, t_peak, t_settled = 0.0, 0.0, None
    check = max(1, int(round(sc.settle.check_interval_s / sc.time.time_step_s)))
    t0 = time.perf_counter()
    for k in range(0, int(round(t_max_s / sc.time.time_step_s)), every):
        try:
            eng.run(every)
        except Exception:            # the engine's guard: report it as past the limit
            return float("inf"), eng.time_s, None, time.perf_counter() - t0
        r = eng.max_overlap_ratio()
        if r > peak:
            peak, t_peak = r, eng.time_s
        if t_settled is None and k % check < every and is_settled(
                eng.velocities_m_s[is_bed], eng.time_s, floor, sc.settle.rms_speed_m_s):
            t_settled = eng.time_s
    return peak, t_peak, t_settled, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 9)))
    ap.add_argument("--walls", nargs="+", default=["smooth", "rough"])
    ap.add_argument("--every", type=int, default=5, help="steps between overlap samples")
    ap.add_argument("--settle-s", type=float, default=0.3, help="simulated settling [s]")
    args = ap.parse_args()
    mod = physics_test_module()
    cpu = os.environ.get("NUMBA_CPU_NAME", "host")
    for wall in args.walls:
        for seed in args.seeds:
            dw = mod.D_BED if wall == "rough" else 0.0
            text = mod.SMALL.format(seed=seed, wall=wall, dw=dw, duration=1.0)
            peak, tp, ts, w = settling_peak(text, args.every, args.settle_s)
            print(f"{wall:6s} seed {seed}  cpu {cpu}: largest overlap {100 * peak:.2f} % of d "
                  f"at t = {tp:.3f} s; settled at {ts if ts is None else round(ts, 3)} s; "
                  f"wall {w:.0f} s", flush=True)


if __name__ == "__main__":
    main()
