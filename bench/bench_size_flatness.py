"""Cost per particle-step against the number of particles, at one and the same packing.

Issue 20 item 3 asks whether the engine's cost per particle-step is flat from 8k to 250k
beds. Beds settled separately differ in their contacts per particle (the committed scaling
table's 4 mm and 2 mm beds: 0.37 against 0.85), and a contact costs several times a listed
pair that does not touch, so their ratio mixes size with packing. Here every engine holds a
piece of one bed (``--bed``, as ``bench_scaling.py`` writes them), without walls: balls of
``--cuts`` particles around its centroid, the whole bed, and ``--tiles`` copies of it (one
engine per count given) side by side along x (0.2 m apart, so they never touch). The state
is frozen, as in ``bench_kernels.py`` (a piece left to move would relax at its own pace:
freed from the wall and gravity, a ball of the bed lost 90 % of its contacts in 3,500
steps): each call runs the three passes of a step (drift at dt = 0, pair forces, gather and
kick; no neighbour rebuild, about 1-3 % of a real step). The engines are called in turn,
round after round, in one process at one thread, and each round's CPU time
(``time.process_time``) per particle-step is divided by the smallest piece's of the same
round: the medians of those ratios, with quartiles, say how the cost grows with N alone.
Beside them: listed pairs and contacts per particle (the model of ``docs/sim.md``: a contact
costs about 110 ns, a listed pair that does not touch about 17 ns) and the bytes the
engine's arrays hold per particle.

``--bed`` may also be a run's checkpoint (``tumbler sim`` writes ``OUT.h5.checkpoint``): its
bed as it was then, e.g. a turning bed in steady flow.

Usage::

    NUMBA_NUM_THREADS=1 python bench/bench_size_flatness.py --bed bench/out/scaling/bed_2mm.npz \\
        --cuts 7700 20000 --tiles 4 --rounds 9
    NUMBA_NUM_THREADS=1 python bench/bench_size_flatness.py \\
        --bed bench/out/crossval_v2/smooth/tumblerlab.h5.checkpoint --cuts --tiles 3 8 32
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench_kernels import pass_calls
from sim.contact import ContactLaw
from sim.engine import Engine

RHO_KG_M3 = 1308.0
TILE_SPACING_M = 0.2


def pieces(pos, vel, radii, cuts, tiles):
    """``(label, pos, vel, radii)``: balls of ``cuts`` particles, the bed, ``tiles`` copies."""
    centre = pos.mean(axis=0)
    order = np.argsort(np.sum((pos - centre) ** 2, axis=1), kind="stable")
    out = []
    for n in sorted(cuts):
        keep = np.sort(order[:n])
        out.append((f"ball of {n}", pos[keep], vel[keep], radii[keep]))
    out.append(("whole bed", pos, vel, radii))
    for k in sorted(t for t in tiles if t > 1):
        shift = np.zeros((k, 1, 3))
        shift[:, 0, 0] = TILE_SPACING_M * np.arange(k)
        out.append((f"{k} copies", (pos[None] + shift).reshape(-1, 3),
                    np.tile(vel, (k, 1)), np.tile(radii, k)))
    return out


def read_bed(path):
    """Positions, velocities and radii from a bed ``.npz`` or a run's checkpoint."""
    try:
        if str(path).endswith(".npz"):
            with np.load(path) as f:
                return f["pos"], f["vel"], f["radii"]
        import h5py

        with h5py.File(path, "r") as f:
            return f["engine/pos"][()], f["engine/vel"][()], f["engine/rad"][()]
    except (OSError, KeyError, ValueError) as exc:
        raise SystemExit(f"--bed {path}: expected an .npz with pos, vel and radii or a "
                         f"checkpoint with engine/pos, vel and rad ({exc})") from None


def engine_bytes(eng) -> int:
    """Bytes held by the engine's numpy arrays."""
    return sum(v.nbytes for v in vars(eng).values() if isinstance(v, np.ndarray))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bed", required=True)
    parser.add_argument("--cuts", type=int, nargs="*", default=[7700, 20000])
    parser.add_argument("--tiles", type=int, nargs="*", default=[4])
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--particle-steps", type=float, default=3e6,
                        help="particle-steps per engine and round")
    args = parser.parse_args(argv)
    pos, vel, radii = read_bed(args.bed)
    law = ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=0.7, mu_wall=0.7)
    engines = []
    for label, p, v, r in pieces(pos, vel, radii, args.cuts, args.tiles):
        eng = Engine(p, v, r, RHO_KG_M3, law, law.t_c_s / 50, threads=1, profile=False)
        calls = [pass_calls(eng, kernel) for kernel in ("drift", "pairs", "gather")]
        for call in calls:  # compile
            call()
        steps = max(2, int(round(args.particle_steps / eng.n_particles)))
        engines.append((label, eng, calls, steps))
    cost = np.empty((args.rounds, len(engines)))
    for k in range(args.rounds):
        for e, (_, eng, calls, steps) in enumerate(engines):
            c0 = time.process_time()
            for _ in range(steps):
                for call in calls:
                    call()
            cost[k, e] = (time.process_time() - c0) / (steps * eng.n_particles) * 1e9
    ratio = cost / cost[:, :1]
    print("| piece | N | listed pairs, contacts per particle | CPU ns per particle-step "
          "(median) | cost / smallest piece's, same round: median (quartiles) | "
          "engine arrays [B per particle] |")
    print("| --- | --- | --- | --- | --- | --- |")
    for e, (label, eng, _, _) in enumerate(engines):
        n = eng.n_particles
        q1, med, q3 = np.percentile(ratio[:, e], [25, 50, 75])
        print(f"| {label} | {n:,} | {eng._pair_j.shape[0] / n:.2f}, {eng.n_contacts() / n:.2f} | "
              f"{np.median(cost[:, e]):.0f} | {med:.2f} ({q1:.2f}-{q3:.2f}) | "
              f"{engine_bytes(eng) / n:.0f} |")


if __name__ == "__main__":
    main()
