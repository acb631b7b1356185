"""A/B: the engine's force passes against a serial pair pass that adds each pair's force to
both particles at once (LAMMPS's ``newton on`` half-list loop), on one frozen state.

The engine computes each listed pair once (half list, row ``i``), writes the touching
pairs' records (force, torque arm) to per-pair slots and sums the ``j`` side in a second
pass over the transposed list (``_gather_and_kick``), so that every particle's sum is made
by one thread in a fixed order whatever the thread count. LAMMPS's serial
``gran/hooke/history`` instead subtracts the force from ``f[j]`` in the pair loop. This
script measures what the records and the transposed pass cost at one thread: the variant
(``direct_pair_forces`` below) uses the engine's own contact law (``sim._kernels._contact``),
writes both sides' sums into the row arrays, and the engine's ``_gather_and_kick`` then runs
with an empty transposed list (walls, gravity, closing half-kick only). Both variants start
from copies of the same springs; the forces and torques they give are compared (they differ
by the order of the sums only, i.e. round-off). A profiling tool for the engine's
maintainers (it calls private kernels)::

    NUMBA_NUM_THREADS=1 python bench/bench_direct_scatter.py STATE [--rough] [--rounds 15]

``STATE``: a bed as ``bench_size_flatness.read_bed`` reads it (a run's checkpoint or an
``.npz``). Prints the CPU time per particle and call of each variant and the median of the
per-round ratios.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit

from sim._kernels import _contact

import bench_kernels as bk
from bench_size_flatness import read_bed


@njit(cache=True, error_model="numpy")
def direct_pair_forces(pos, vel, vpred, angv, rad, mass, row_ptr, pair_j, hist, frow, trow,
                       kpm, cpm, ks_ratio, mu, dt, frictional):
    """The engine's pair pass (``_pair_forces``) with both sides summed in the loop."""
    n = pos.shape[0]
    for i in range(n):
        frow[i, 0] = 0.0
        frow[i, 1] = 0.0
        frow[i, 2] = 0.0
        trow[i, 0] = 0.0
        trow[i, 1] = 0.0
        trow[i, 2] = 0.0
    for i in range(n):
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        ri = rad[i]
        mi = mass[i]
        ax = 0.0
        ay = 0.0
        az = 0.0
        bx = 0.0
        by = 0.0
        bz = 0.0
        for p in range(row_ptr[i], row_ptr[i + 1]):
            j = pair_j[p]
            dx = xi - pos[j, 0]
            dy = yi - pos[j, 1]
            dz = zi - pos[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            rs = ri + rad[j]
            if d2 >= rs * rs:
                if frictional and (hist[p, 0] != 0.0 or hist[p, 1] != 0.0 or hist[p, 2] != 0.0):
                    hist[p, 0] = 0.0
                    hist[p, 1] = 0.0
                    hist[p, 2] = 0.0
                continue
            d = np.sqrt(d2)
            nx = dx / d
            ny = dy / d
            nz = dz / d
            delta = rs - d
            mj = mass[j]
            meff = mi * mj / (mi + mj)
            vn_pred = (vpred[i, 0] - vpred[j, 0]) * nx + (vpred[i, 1] - vpred[j, 1]) * ny \
                + (vpred[i, 2] - vpred[j, 2]) * nz
            vx = vel[i, 0] - vel[j, 0]
            vy = vel[i, 1] - vel[j, 1]
            vz = vel[i, 2] - vel[j, 2]
            hd = 0.5 * delta
            if frictional:
                ai = ri - hd
                aj = rad[j] - hd
                wx = ai * angv[i, 0] + aj * angv[j, 0]
                wy = ai * angv[i, 1] + aj * angv[j, 1]
                wz = ai * angv[i, 2] + aj * angv[j, 2]
                vx -= wy * nz - wz * ny
                vy -= wz * nx - wx * nz
                vz -= wx * ny - wy * nx
            fx, fy, fz, tx, ty, tz = _contact(nx, ny, nz, delta, vx, vy, vz, vn_pred, meff, kpm,
                                              cpm, ks_ratio, mu, dt, hist, p, frictional)
            ax += fx
            ay += fy
            az += fz
            frow[j, 0] -= fx
            frow[j, 1] -= fy
            frow[j, 2] -= fz
            if frictional:
                qx = ny * tz - nz * ty
                qy = nz * tx - nx * tz
                qz = nx * ty - ny * tx
                a = ri - hd
                bx -= a * qx
                by -= a * qy
                bz -= a * qz
                b = rad[j] - hd
                trow[j, 0] -= b * qx
                trow[j, 1] -= b * qy
                trow[j, 2] -= b * qz
        frow[i, 0] += ax
        frow[i, 1] += ay
        frow[i, 2] += az
        trow[i, 0] += bx
        trow[i, 1] += by
        trow[i, 2] += bz


def _variants(eng):
    """Two functions running the force passes on copies of the engine's state: the engine's
    (pair pass + gather) and the direct one; each returns (force, torque)."""
    from sim import _kernels as k

    e, law = eng, eng.law
    sw_kind, sw_par, sw_hist, wrow, widx, wpos, wrad, wom, c, s, whist = \
        e._kernel_walls(e._angle(e._step))
    g = [float(v) for v in e.gravity_m_s2]
    n = e._pos.shape[0]
    no_cols = np.zeros(n + 1, dtype=e._col_ptr.dtype)

    def copies():
        return dict(vel=e._vel.copy(), angv=e._angv.copy(), force=e._force.copy(),
                    torque=e._torque.copy(), hist=e._hist.copy(), sw_hist=sw_hist.copy(),
                    whist=whist.copy(), frow=np.zeros_like(e._frow), trow=np.zeros_like(e._trow))

    def gather(a, col_ptr):
        k._gather_and_kick(e._pos, a["vel"], e._vpred, a["angv"], e._rad, e._mass, e._inv_m,
                           e._inv_i, col_ptr, e._pout, e._touch, a["frow"], a["trow"],
                           a["force"], a["torque"], g[0], g[1], g[2], sw_kind, sw_par,
                           a["sw_hist"], wrow, widx, wpos, wrad, wom, c, s, a["whist"],
                           law.stiffness_per_mass, law.damping_per_mass, law.ks_over_kn,
                           law.mu_wall, e.dt_s, e._fric)

    ref_state, dir_state = copies(), copies()

    def reference():
        a = ref_state
        k._pair_forces(e._pos, a["vel"], e._vpred, a["angv"], e._rad, e._mass, e._row_ptr,
                       e._pair_j, e._col_slot, e._pout, e._touch, a["hist"], a["frow"],
                       a["trow"], law.stiffness_per_mass, law.damping_per_mass,
                       law.ks_over_kn, law.mu_particle, e.dt_s, e._fric)
        gather(a, e._col_ptr)
        return a["force"], a["torque"]

    def direct():
        a = dir_state
        direct_pair_forces(e._pos, a["vel"], e._vpred, a["angv"], e._rad, e._mass, e._row_ptr,
                           e._pair_j, a["hist"], a["frow"], a["trow"],
                           law.stiffness_per_mass, law.damping_per_mass, law.ks_over_kn,
                           law.mu_particle, e.dt_s, e._fric)
        gather(a, no_cols)
        return a["force"], a["torque"]

    return reference, direct, ref_state, dir_state


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("state", help="bed: a run's checkpoint or an .npz")
    ap.add_argument("--rough", action="store_true", help="a rough wall of bed-sized particles")
    ap.add_argument("--warmup", type=int, default=100, help="engine steps before (100)")
    ap.add_argument("--calls", type=int, default=20, help="calls per variant and round (20)")
    ap.add_argument("--rounds", type=int, default=15, help="interleaved rounds (15)")
    args = ap.parse_args(argv)
    pos, vel, radii = read_bed(args.state)
    path = Path(tempfile.mkdtemp(prefix="bench_direct_")) / "bed.npz"
    np.savez(path, pos=pos, vel=vel, radii=radii)
    eng = bk.make_engine(path, args.rough, False, args.warmup)
    reference, direct, ref_state, dir_state = _variants(eng)
    # one call each from the same springs: the same forces up to the order of the sums
    fr, tr = (a.copy() for a in reference())
    fd, td = (a.copy() for a in direct())
    scale_f, scale_t = np.abs(fr).max(), np.abs(tr).max()
    err_f = float(np.abs(fd - fr).max() / scale_f)
    err_t = float(np.abs(td - tr).max() / max(scale_t, 1e-300))
    springs = float(np.abs(dir_state["hist"] - ref_state["hist"]).max())
    n = pos.shape[0]
    per = {"reference": [], "direct": []}
    ratios = []
    for r in range(args.rounds):
        order = ("reference", "direct") if r % 2 == 0 else ("direct", "reference")
        got = {}
        for name in order:
            fn = reference if name == "reference" else direct
            c0 = time.process_time()
            for _ in range(args.calls):
                fn()
            got[name] = (time.process_time() - c0) / args.calls / n * 1e9
            per[name].append(got[name])
        ratios.append(got["reference"] / got["direct"])
    pairs = eng._pair_j.shape[0] / n
    print(f"{n} particles, {pairs:.2f} listed pairs and {eng.n_contacts() / n:.2f} contacts "
          f"per particle, {'rough' if args.rough else 'smooth'} wall, 1 thread")
    print(f"largest difference: force {err_f:.1e}, torque {err_t:.1e} of the largest; "
          f"springs {springs:.1e} m")
    for name in ("reference", "direct"):
        v = np.asarray(per[name])
        print(f"{name:9s}: {np.median(v):6.1f} CPU-ns per particle and call "
              f"(quartiles {np.percentile(v, 25):.1f}-{np.percentile(v, 75):.1f})")
    q = np.asarray(ratios)
    print(f"reference / direct: median {np.median(q):.3f} (quartiles {np.percentile(q, 25):.3f}"
          f"-{np.percentile(q, 75):.3f}) over {args.rounds} rounds")


if __name__ == "__main__":
    main()
