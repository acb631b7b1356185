"""Cost of each pass of the engine's step, called alone on a frozen state.

Builds an engine on a settled bed (``--bed``, as ``bench_engine.py --save-bed`` writes),
turns it for ``--warmup`` steps (15 rpm, the paper's law, smooth or ``--rough`` wall),
then calls one pass (``--kernel``) ``--calls`` times on the engine's own arrays and prints
its CPU time per particle and call. The state is not advanced between calls (the drift
is called with dt = 0; the pair pass and the gather write only scratch arrays and the
tangential springs; the gather kicks copies of the velocities), so every call sees the same
contacts. It calls the private kernels (`sim._kernels`) on the engine's internal arrays: a
profiling tool for the engine's own maintainers.

For instruction counts, which do not depend on the machine's load, run it under
callgrind with ``--callgrind``: instrumentation is switched on only around the
``--calls`` calls (callgrind's client requests, from a four-line C helper compiled with
``cc`` into a temporary folder), so the total it reports, over ``calls * N``, is the
count per particle and call::

    NUMBA_CPU_NAME=haswell NUMBA_NUM_THREADS=1 valgrind --tool=callgrind \\
        --instr-atstart=no --callgrind-out-file=/dev/null \\
        python bench/bench_kernels.py --bed BED.npz --kernel pairs --calls 10 --callgrind

(``python`` must be the interpreter itself, not a shell shim such as pyenv's;
``haswell``: valgrind 3.19 does not decode AVX-512.)
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time

import numpy as np

from sim.contact import ContactLaw
from sim.engine import Engine
from sim.walls import SphereWall
from tumblerlab.frame import rpm_to_rad_s

RHO = 1308.0
RADIUS_M = 0.07


def cut_ball(pos, vel, radii, n_keep):
    """The ``n_keep`` particles nearest the bed's centroid: a piece of the same packing."""
    d2 = np.sum((pos - pos.mean(axis=0)) ** 2, axis=1)
    keep = np.sort(np.argsort(d2, kind="stable")[:n_keep])
    return pos[keep], vel[keep], radii[keep]


def make_engine(bed, rough, frictionless, warmup, skin_d=None, cut=None):
    """Engine on the bed (or a ball of ``cut`` of its particles), turned ``warmup`` steps."""
    with np.load(bed) as f:
        pos, vel, radii = f["pos"], f["vel"], f["radii"]
    if cut:
        pos, vel, radii = cut_ball(pos, vel, radii, cut)
    mu = 0.0 if frictionless else 0.7
    law = ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=mu, mu_wall=mu)
    omega = rpm_to_rad_s(15.0)
    if rough:
        from bench_engine import rough_wall
        walls = [rough_wall(omega)]
    else:
        walls = [SphereWall(RADIUS_M, omega)]
    skin_m = None if skin_d is None else skin_d * 2.0 * float(np.mean(radii))
    eng = Engine(pos, vel, radii, RHO, law, law.t_c_s / 50, walls=walls, threads=1,
                 skin_m=skin_m, profile=False)
    eng.run(warmup)
    return eng


def pass_calls(eng, kernel):
    """A function that runs pass ``kernel`` once on the engine's arrays."""
    from sim import _kernels as k

    e, law = eng, eng.law
    wk = e._kernel_walls(e._angle(e._step))
    sw_kind, sw_par, sw_hist, wrow, widx, wpos, wrad, wom, c, s, whist = wk
    g = e.gravity_m_s2
    if kernel == "drift":
        return lambda: k._drift(e._pos, e._vel, e._vpred, e._angv, e._force, e._torque,
                                e._inv_m, e._inv_i, 0.0, e._ref_pos, e._ref_rot, c, s,
                                e._wgrid is not None, e._fric, e._chunk_max)
    if kernel == "pairs":
        return lambda: k._pair_forces(e._pos, e._vel, e._vpred, e._angv, e._rad, e._mass,
                                      e._row_ptr, e._pair_j, e._col_slot, e._pout, e._touch,
                                      e._hist, e._frow, e._trow, law.stiffness_per_mass,
                                      law.damping_per_mass, law.ks_over_kn, law.mu_particle,
                                      e.dt_s, e._fric)
    if kernel == "gather":
        vel = e._vel.copy()
        angv = e._angv.copy()
        return lambda: k._gather_and_kick(
            e._pos, vel, e._vpred, angv, e._rad, e._mass, e._inv_m, e._inv_i, e._col_ptr,
            e._pout, e._touch, e._frow, e._trow, e._force.copy(), e._torque.copy(),
            float(g[0]), float(g[1]), float(g[2]), sw_kind, sw_par, sw_hist, wrow, widx, wpos,
            wrad, wom, c, s, whist, law.stiffness_per_mass, law.damping_per_mass,
            law.ks_over_kn, law.mu_wall, e.dt_s, e._fric)
    if kernel == "step":
        return lambda: eng.run(1)
    raise SystemExit(f"--kernel: expected drift, pairs, gather or step; got {kernel!r}")


_HELPER_C = """#include <valgrind/callgrind.h>
void instr_on(void) { CALLGRIND_START_INSTRUMENTATION; }
void instr_off(void) { CALLGRIND_STOP_INSTRUMENTATION; }
"""


def callgrind_switch():
    """``(on, off)``: functions that start and stop callgrind's instrumentation."""
    import ctypes
    import tempfile

    folder = tempfile.mkdtemp(prefix="bench_kernels_")
    src = os.path.join(folder, "instr.c")
    lib = os.path.join(folder, "instr.so")
    with open(src, "w") as fh:
        fh.write(_HELPER_C)
    subprocess.run(["cc", "-O1", "-shared", "-fPIC", src, "-o", lib], check=True)
    so = ctypes.CDLL(lib)
    return so.instr_on, so.instr_off


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bed", required=True)
    parser.add_argument("--kernel", default="pairs")
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--rough", action="store_true")
    parser.add_argument("--frictionless", action="store_true")
    parser.add_argument("--skin-d", type=float, help="Verlet skin in mean diameters")
    parser.add_argument("--cut", type=int,
                        help="keep only this many particles, those nearest the bed's centroid "
                             "(the same packing at a smaller size: does the cost per particle "
                             "depend on N itself?)")
    parser.add_argument("--callgrind", action="store_true",
                        help="under callgrind: instrument only the counted calls (one repeat)")
    args = parser.parse_args(argv)
    eng = make_engine(args.bed, args.rough, args.frictionless, args.warmup, args.skin_d,
                      args.cut)
    for kernel in ("drift", "pairs", "gather"):  # compile / load all before counting, so that
        pass_calls(eng, kernel)()                # runs with other --calls differ by the calls
    run = pass_calls(eng, args.kernel)
    n = eng.n_particles
    times = []
    if args.callgrind:
        args.repeats = 1
        instr_on, instr_off = callgrind_switch()
        instr_on()
    for _ in range(args.repeats if args.calls else 0):
        c0 = time.process_time()
        for _ in range(args.calls):
            run()
        times.append((time.process_time() - c0) / (args.calls * n) * 1e9)
    if args.callgrind:
        instr_off()
    if times:
        print(f"{args.kernel}: {np.median(times):.1f} ns CPU per particle and call (median of "
              f"{len(times)} x {args.calls} calls: {', '.join(f'{t:.1f}' for t in times)}); "
              f"N = {n}, listed pairs {eng._pair_j.shape[0] / n:.2f} and contacts "
              f"{eng.n_contacts() / n:.2f} per particle")


if __name__ == "__main__":
    main()
