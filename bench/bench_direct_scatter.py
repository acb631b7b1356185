"""A/B: the engine's force passes against a serial pair pass that adds each pair's force to
both particles at once (LAMMPS's ``newton on`` half-list loop), on one frozen state.

The engine computes each listed pair once (half list, row ``i``), writes the touching
pairs' records (force, torque arm) to per-pair slots and sums the ``j`` side in a second
pass over the transposed list (``_gather_and_kick``), so that every particle's sum is made
by one thread in a fixed order whatever the thread count. LAMMPS's serial
``gran/hooke/history`` instead subtracts the force from ``f[j]`` in the pair loop. This
script measures what the records and the transposed pass cost at one thread: the variant
``direct`` (``chunked_pair_forces`` below with one chunk) uses the engine's own contact law
(``sim._kernels._contact``), writes both sides' sums into the row arrays, and the engine's
``_gather_and_kick`` then runs with an empty transposed list (walls, gravity, closing
half-kick only). The variants start
from copies of the same springs; the forces and torques they give are compared (they differ
by the order of the sums only, i.e. round-off). A profiling tool for the engine's
maintainers (it calls private kernels)::

    NUMBA_NUM_THREADS=1 python bench/bench_direct_scatter.py STATE [--rough] [--rounds 15]

``STATE``: a bed as ``bench_size_flatness.read_bed`` reads it (a run's checkpoint or an
``.npz``). Prints the CPU time per particle and call of each variant and the median of the
per-round ratios. A third variant, ``chunked`` (``--chunk N``), is the form that keeps the
sums independent of the thread count: the direct sums within fixed chunks of ``N``
particles of the cell order, the engine's records and transposed pass for the pairs that
cross chunks.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit, prange

from sim._kernels import _contact

import bench_kernels as bk
from bench_size_flatness import read_bed


@njit(cache=True, parallel=True, error_model="numpy")
def chunked_pair_forces(pos, vel, vpred, angv, rad, mass, row_ptr, pair_j, xslot, chunk,
                        pout, touch, hist, frow, trow, kpm, cpm, ks_ratio, mu, dt, frictional):
    """The direct pass per fixed chunk of ``chunk`` particles (one thread a chunk): a pair
    whose ``j`` lies in ``i``'s chunk is summed into both sides in the loop; any other
    writes its record to slot ``xslot[p]`` of ``pout`` (the engine's layout) for the
    transposed pass. The chunks do not depend on the thread count, nor do the sums."""
    n = pos.shape[0]
    nch = (n + chunk - 1) // chunk
    for c in prange(nch):
        i0 = c * chunk
        i1 = min(n, i0 + chunk)
        for i in range(i0, i1):
            frow[i, 0] = 0.0
            frow[i, 1] = 0.0
            frow[i, 2] = 0.0
            trow[i, 0] = 0.0
            trow[i, 1] = 0.0
            trow[i, 2] = 0.0
        for i in range(i0, i1):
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
                slot = xslot[p]
                dx = xi - pos[j, 0]
                dy = yi - pos[j, 1]
                dz = zi - pos[j, 2]
                d2 = dx * dx + dy * dy + dz * dz
                rs = ri + rad[j]
                if d2 >= rs * rs:
                    if slot >= 0:
                        touch[slot] = 0
                    if frictional and (hist[p, 0] != 0.0 or hist[p, 1] != 0.0
                                       or hist[p, 2] != 0.0):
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
                fx, fy, fz, tx, ty, tz = _contact(nx, ny, nz, delta, vx, vy, vz, vn_pred, meff,
                                                  kpm, cpm, ks_ratio, mu, dt, hist, p, frictional)
                ax += fx
                ay += fy
                az += fz
                qx = 0.0
                qy = 0.0
                qz = 0.0
                if frictional:
                    qx = ny * tz - nz * ty
                    qy = nz * tx - nx * tz
                    qz = nx * ty - ny * tx
                    a = ri - hd
                    bx -= a * qx
                    by -= a * qy
                    bz -= a * qz
                if slot < 0:
                    frow[j, 0] -= fx
                    frow[j, 1] -= fy
                    frow[j, 2] -= fz
                    if frictional:
                        b = rad[j] - hd
                        trow[j, 0] -= b * qx
                        trow[j, 1] -= b * qy
                        trow[j, 2] -= b * qz
                else:
                    touch[slot] = 1
                    pout[slot, 0] = fx
                    pout[slot, 1] = fy
                    pout[slot, 2] = fz
                    if frictional:
                        pout[slot, 3] = qx
                        pout[slot, 4] = qy
                        pout[slot, 5] = qz
                        pout[slot, 6] = hd
            frow[i, 0] += ax
            frow[i, 1] += ay
            frow[i, 2] += az
            trow[i, 0] += bx
            trow[i, 1] += by
            trow[i, 2] += bz


def cross_chunk_lists(row_ptr, pair_j, chunk):
    """Per listed pair its slot among the pairs that cross chunks (-1 within one), and
    the transposed list of those (``col_ptr`` over the partner ``j``, slots in ``j``
    order then ``i`` order, as the engine's): the rebuild-time part of the chunked pass."""
    n = row_ptr.shape[0] - 1
    i = np.repeat(np.arange(n), np.diff(row_ptr))
    cross = np.flatnonzero(i // chunk != pair_j // chunk)
    order = np.lexsort((i[cross], pair_j[cross]))
    xslot = np.full(pair_j.shape[0], -1, dtype=np.int64)
    xslot[cross[order]] = np.arange(cross.size)
    col_ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(pair_j[cross], minlength=n), out=col_ptr[1:])
    return xslot, col_ptr, cross.size


def _variants(eng, chunk):
    """Functions running the force passes on copies of the engine's state: the engine's
    (pair pass + gather), the direct one and the chunked one (``chunk`` particles); each
    returns (force, torque)."""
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

    xslot, col_ptr_x, n_cross = cross_chunk_lists(e._row_ptr, e._pair_j, chunk)
    pout_x = np.zeros((max(n_cross, 1), e._pout.shape[1]))
    touch_x = np.zeros(max(n_cross, 1), dtype=e._touch.dtype)

    def gather(a, col_ptr, pout=None, touch=None):
        pout = e._pout if pout is None else pout
        touch = e._touch if touch is None else touch
        k._gather_and_kick(e._pos, a["vel"], e._vpred, a["angv"], e._rad, e._mass, e._inv_m,
                           e._inv_i, col_ptr, pout, touch, a["frow"], a["trow"],
                           a["force"], a["torque"], g[0], g[1], g[2], sw_kind, sw_par,
                           a["sw_hist"], wrow, widx, wpos, wrad, wom, c, s, a["whist"],
                           law.stiffness_per_mass, law.damping_per_mass, law.ks_over_kn,
                           law.mu_wall, e.dt_s, e._fric)

    ref_state, dir_state, chk_state = copies(), copies(), copies()

    def reference():
        a = ref_state
        k._pair_forces(e._pos, a["vel"], e._vpred, a["angv"], e._rad, e._mass, e._row_ptr,
                       e._pair_j, e._col_slot, e._pout, e._touch, a["hist"], a["frow"],
                       a["trow"], law.stiffness_per_mass, law.damping_per_mass,
                       law.ks_over_kn, law.mu_particle, e.dt_s, e._fric)
        gather(a, e._col_ptr)
        return a["force"], a["torque"]

    all_within = np.full(e._pair_j.shape[0], -1, dtype=np.int64)

    def direct():
        # one chunk holding every particle: every pair summed in the loop, serially
        a = dir_state
        chunked_pair_forces(e._pos, a["vel"], e._vpred, a["angv"], e._rad, e._mass,
                            e._row_ptr, e._pair_j, all_within, max(n, 1), pout_x, touch_x,
                            a["hist"], a["frow"], a["trow"], law.stiffness_per_mass,
                            law.damping_per_mass, law.ks_over_kn, law.mu_particle, e.dt_s,
                            e._fric)
        gather(a, no_cols)
        return a["force"], a["torque"]

    def chunked():
        a = chk_state
        chunked_pair_forces(e._pos, a["vel"], e._vpred, a["angv"], e._rad, e._mass,
                            e._row_ptr, e._pair_j, xslot, chunk, pout_x, touch_x, a["hist"],
                            a["frow"], a["trow"], law.stiffness_per_mass, law.damping_per_mass,
                            law.ks_over_kn, law.mu_particle, e.dt_s, e._fric)
        gather(a, col_ptr_x, pout_x, touch_x)
        return a["force"], a["torque"]

    share = 1.0 - n_cross / max(e._pair_j.shape[0], 1)
    return reference, direct, chunked, (ref_state, dir_state, chk_state), share


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("state", help="bed: a run's checkpoint or an .npz")
    ap.add_argument("--rough", action="store_true", help="a rough wall of bed-sized particles")
    ap.add_argument("--warmup", type=int, default=100, help="engine steps before (100)")
    ap.add_argument("--calls", type=int, default=20, help="calls per variant and round (20)")
    ap.add_argument("--rounds", type=int, default=15, help="interleaved rounds (15)")
    ap.add_argument("--chunk", type=int, default=4096,
                    help="particles per chunk of the chunked variant (4096)")
    args = ap.parse_args(argv)
    pos, vel, radii = read_bed(args.state)
    path = Path(tempfile.mkdtemp(prefix="bench_direct_")) / "bed.npz"
    np.savez(path, pos=pos, vel=vel, radii=radii)
    eng = bk.make_engine(path, args.rough, False, args.warmup)
    reference, direct, chunked, states, share = _variants(eng, args.chunk)
    fns = {"reference": reference, "direct": direct, "chunked": chunked}
    # one call each from the same springs: the same forces up to the order of the sums
    got = {name: tuple(a.copy() for a in fn()) for name, fn in fns.items()}
    fr, tr = got["reference"]
    scale_f, scale_t = np.abs(fr).max(), max(np.abs(tr).max(), 1e-300)
    n = pos.shape[0]
    per = {name: [] for name in fns}
    for r in range(args.rounds):
        names = list(fns) if r % 2 == 0 else list(fns)[::-1]
        for name in names:
            c0 = time.process_time()
            for _ in range(args.calls):
                fns[name]()
            per[name].append((time.process_time() - c0) / args.calls / n * 1e9)
    pairs = eng._pair_j.shape[0] / n
    print(f"{n} particles, {pairs:.2f} listed pairs and {eng.n_contacts() / n:.2f} contacts "
          f"per particle, {'rough' if args.rough else 'smooth'} wall, 1 thread; chunks of "
          f"{args.chunk}: {share:.1%} of the listed pairs within one")
    ref = np.asarray(per["reference"])
    for name in fns:
        fd, td = got[name]
        v = np.asarray(per[name])
        springs = float(np.abs(states[list(fns).index(name)]["hist"] - states[0]["hist"]).max())
        print(f"{name:9s}: {np.median(v):6.1f} CPU-ns per particle and call (quartiles "
              f"{np.percentile(v, 25):.1f}-{np.percentile(v, 75):.1f}); reference / it, median "
              f"of rounds {np.median(ref / v):.3f} (quartiles {np.percentile(ref / v, 25):.3f}-"
              f"{np.percentile(ref / v, 75):.3f}); force {np.abs(fd - fr).max() / scale_f:.1e}, "
              f"torque {np.abs(td - tr).max() / scale_t:.1e} of the largest, springs "
              f"{springs:.1e} m after the rounds")


if __name__ == "__main__":
    main()
