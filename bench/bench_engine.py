"""Throughput of the DEM engine on a dense random packing of 4 mm spheres.

A bed of ``--n`` spheres (4 mm, uniform 0.95-1.05 d, cellulose acetate) is
settled in the 14 cm spherical tumbler with a soft contact law, then run with
the paper's law (t_c = 1e-4 s, e = 0.87, mu = 0.7, dt = t_c/50) in the
smooth rotating sphere (15 rpm). For each thread count the engine is compiled
and warmed up first, then timed over ``--steps`` steps, ``--repeats`` times;
medians are reported, with the split between neighbour search, forces
(pair forces + gather + closing half-kick) and integration (first half-kick,
drift, displacement check).

Usage::

    python bench/bench_engine.py --n 8000 --steps 2000 --repeats 3 --threads 1 2
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from sim.contact import ContactLaw
from sim.engine import Engine
from sim.walls import ParticleWall, SphereWall
from tumblerlab.frame import rpm_to_rad_s

RADIUS_M = 0.07
D_M = 4e-3
RHO = 1308.0


def settled_bed(n, rng, threads):
    """Positions of ``n`` beads settled at the bottom of the tumbler [m]."""
    spacing = 1.08 * D_M
    g = np.arange(-RADIUS_M, RADIUS_M, spacing)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    grid = grid[np.linalg.norm(grid, axis=1) < RADIUS_M - 0.6 * D_M]
    grid = grid[np.argsort(grid[:, 2], kind="stable")][:n]
    if len(grid) < n:
        raise SystemExit(f"only {len(grid)} beads fit in the tumbler")
    pos = grid + rng.uniform(-0.02, 0.02, grid.shape) * D_M
    radii = 0.5 * D_M * rng.uniform(0.95, 1.05, n)
    # settle with a soft law, then stiffen it gradually (overlaps shrink without
    # blowing the bed apart) up to the paper's collision time
    vel = np.zeros_like(pos)
    for t_c, steps in ((1e-3, 6000), (5e-4, 2000), (2.5e-4, 2000), (1.25e-4, 2000), (1e-4, 6000)):
        law = ContactLaw(t_c_s=t_c, restitution=0.3, mu_particle=0.3, mu_wall=0.3)
        eng = Engine(pos, vel, radii, RHO, law, t_c / 50, walls=[SphereWall(RADIUS_M)],
                     threads=threads)
        eng.run(steps)
        pos, vel = eng.positions_m, eng.velocities_m_s
    return pos, vel, radii


def rough_wall(omega_rad_s):
    """A monolayer of 4 mm wall beads whose inner surfaces are at the tumbler radius."""
    r_w = 0.5 * D_M
    shell = RADIUS_M + r_w
    n = int(4 * math.pi * shell ** 2 / (0.87 * D_M ** 2))
    k = np.arange(n) + 0.5
    x = 1 - 2 * k / n
    phi = math.pi * (1 + 5 ** 0.5) * k
    s = np.sqrt(1 - x * x)
    centres = shell * np.stack([x, s * np.cos(phi), s * np.sin(phi)], axis=1)
    return ParticleWall(centres, r_w, omega_rad_s)


def timed_runs(pos, vel, radii, law, threads, steps, repeats, rough=False, skin_m=None):
    omega = rpm_to_rad_s(15.0)
    walls = [rough_wall(omega)] if rough else [SphereWall(RADIUS_M, omega)]
    eng = Engine(pos, vel, radii, RHO, law, law.t_c_s / 50, walls=walls, threads=threads,
                 skin_m=skin_m, profile=True)
    eng.run(200)  # compile and warm up
    results = []
    for _ in range(repeats):
        before = dict(eng.timings_s)
        rebuilds = eng.n_rebuilds
        t0 = time.perf_counter()
        c0 = time.process_time()
        eng.run(steps)
        wall_s = time.perf_counter() - t0
        cpu_s = time.process_time() - c0
        split = {k: eng.timings_s[k] - before[k] for k in ("neighbour_search", "forces",
                                                           "integration", "pair_forces")}
        results.append((wall_s, split, eng.n_rebuilds - rebuilds, cpu_s))
    return eng, results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=8000)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--frictionless", action="store_true")
    parser.add_argument("--rough", action="store_true",
                        help="rough wall of 4 mm fixed beads instead of the smooth sphere")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--skin-d", type=float, help="Verlet skin in diameters (engine default)")
    parser.add_argument("--save-bed", help="write the settled bed to this .npz file")
    parser.add_argument("--bed", help="read a settled bed from this .npz file instead")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    if args.bed:
        with np.load(args.bed) as f:
            pos, vel, radii = f["pos"], f["vel"], f["radii"]
        args.n = len(pos)
    else:
        pos, vel, radii = settled_bed(args.n, rng, max(args.threads))
        print(f"settled {args.n} beads in {time.perf_counter() - t0:.1f} s")
    if args.save_bed:
        np.savez(args.save_bed, pos=pos, vel=vel, radii=radii)
    mu = 0.0 if args.frictionless else 0.7
    law = ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=mu, mu_wall=mu)
    print("| threads | M particle-steps/s (median of wall-clock runs) | per thread | "
          "per CPU-second | neighbour % | forces % (of which pair pass %) | integration % | "
          "rebuilds / 1000 steps |")
    print("|---|---|---|---|---|---|---|---|")
    for threads in args.threads:
        eng, res = timed_runs(pos, vel, radii, law, threads, args.steps, args.repeats,
                              rough=args.rough,
                              skin_m=None if args.skin_d is None else args.skin_d * D_M)
        walls = np.array([r[0] for r in res])
        k = int(np.argsort(walls)[len(walls) // 2])
        wall_s, split, rebuilds, cpu_s = res[k]
        rate = args.n * args.steps / wall_s / 1e6
        cpu_rate = args.n * args.steps / np.median([r[3] for r in res]) / 1e6
        pct = {key: 100 * v / wall_s for key, v in split.items()}
        print(f"| {threads} | {rate:.2f} (runs: {', '.join(f'{args.n * args.steps / w / 1e6:.2f}' for w in walls)}) "
              f"| {rate / threads:.2f} | {cpu_rate:.2f} | {pct['neighbour_search']:.0f} | "
              f"{pct['forces']:.0f} ({pct['pair_forces']:.0f}) | "
              f"{pct['integration']:.0f} | {1000 * rebuilds / args.steps:.1f} |")
    n = eng.n_particles
    pairs = eng._pair_j.shape[0]
    print(f"\nlisted pairs per particle {pairs / n:.2f}, contacts per particle "
          f"{eng.n_contacts() / n:.2f}, skin {eng.skin_m * 1e3:.2f} mm, max overlap "
          f"{100 * eng.max_overlap_ratio():.2f} % of d")


if __name__ == "__main__":
    main()
