"""A staged pair pass whose contact law runs as one loop over a chunk's touching pairs (SIMD).

Issue 20 item 2's lever (docs/sim.md, "What remains" and "Fourth session"): per chunk of
256 particles, (1) the distance test of every listed pair, the touching ones' pair and
particle indices compacted (unsigned) into scratch, (2) the contact law in one loop over
those contacts, reading the particles' state directly by index (gathers) and writing ten
contiguous output rows, with unsigned indices so that the addresses are affine and, inside
the parallel loop's body (which Numba compiles with ``noalias`` arguments), without runtime
alias checks, (3) the records, springs and row sums scattered in list order. Same arithmetic
in the same order as ``sim._kernels._pair_forces``, so the results are bit-identical.

``python bench/bench_simd_pairs.py --bed BED.npz`` checks bit-identity on the engine's state,
counts ``vsqrtpd``/``vdivpd``/``vgatherqpd`` in the compiled pass, then times the two pair
passes, and the whole frozen step with either, interleaved in one process (``--rounds``
rounds of ``--calls`` calls each, median of the per-round CPU-time ratios, 1 thread).
First, a probe of this machine's hardware gathers (the same indexed loop vectorised with
``vgatherqpd`` and kept scalar). ``--bed`` may be a bed ``.npz``
(``bench_kernels.make_engine``: ``--warmup`` steps turned)
or a run's checkpoint (the bed as it was, with its spins and wall).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit, prange

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

CHUNK = 256


@njit(cache=True, parallel=True, error_model="numpy")
def pair_forces_staged(pos, vel, vpred, angv, rad, mass, row_ptr, pair_j, col_slot, pout, touch,
                       hist, frow, trow, kpm, cpm, ks_ratio, mu, dt, frictional, cp, ci, out,
                       upto=3, chunk=CHUNK):
    """``_pair_forces`` in three stages per chunk (module docstring); scratch ``cp``, ``ci``
    (uint64, one per listed pair) and ``out`` (10 rows, one column per listed pair)."""
    n = rad.shape[0]
    nch = (n + chunk - 1) // chunk
    for c in prange(nch):
        i0 = c * chunk
        i1 = min(i0 + chunk, n)
        q0 = np.uint64(row_ptr[i0])
        nq = np.uint64(0)
        # 1. distance tests; the touching pairs compacted
        for i in range(i0, i1):
            xi, yi, zi = pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]
            ri = rad[i]
            for p in range(row_ptr[i], row_ptr[i + 1]):
                j = pair_j[p]
                dx = xi - pos[3 * j]
                dy = yi - pos[3 * j + 1]
                dz = zi - pos[3 * j + 2]
                d2 = dx * dx + dy * dy + dz * dz
                rs = ri + rad[j]
                slot = col_slot[p]
                if d2 >= rs * rs:
                    touch[slot] = 0
                    if frictional and (hist[3 * p] != 0.0 or hist[3 * p + 1] != 0.0
                                       or hist[3 * p + 2] != 0.0):
                        hist[3 * p] = 0.0
                        hist[3 * p + 1] = 0.0
                        hist[3 * p + 2] = 0.0
                    continue
                touch[slot] = 1
                cp[q0 + nq] = np.uint64(p)
                ci[q0 + nq] = np.uint64(i)
                nq += np.uint64(1)
        # 2. the law, one loop over the chunk's contacts
        if upto < 2:
            continue
        for k in range(nq):
            q = q0 + k
            p = cp[q]
            i = ci[q]
            j = np.uint64(pair_j[p])
            dx = pos[3 * i] - pos[3 * j]
            dy = pos[3 * i + 1] - pos[3 * j + 1]
            dz = pos[3 * i + 2] - pos[3 * j + 2]
            d2 = dx * dx + dy * dy + dz * dz
            ri = rad[i]
            rj = rad[j]
            rs = ri + rj
            d = math.sqrt(d2)
            nx = dx / d
            ny = dy / d
            nz = dz / d
            delta = rs - d
            mi = mass[i]
            mj = mass[j]
            meff = mi * mj / (mi + mj)
            vn_pred = (vpred[3 * i] - vpred[3 * j]) * nx \
                + (vpred[3 * i + 1] - vpred[3 * j + 1]) * ny \
                + (vpred[3 * i + 2] - vpred[3 * j + 2]) * nz
            vx = vel[3 * i] - vel[3 * j]
            vy = vel[3 * i + 1] - vel[3 * j + 1]
            vz = vel[3 * i + 2] - vel[3 * j + 2]
            hd = 0.5 * delta
            kn = meff * kpm
            tx = 0.0
            ty = 0.0
            tz = 0.0
            zx = 0.0
            zy = 0.0
            zz = 0.0
            if frictional:
                ai = ri - hd
                aj = rj - hd
                wx = ai * angv[3 * i] + aj * angv[3 * j]
                wy = ai * angv[3 * i + 1] + aj * angv[3 * j + 1]
                wz = ai * angv[3 * i + 2] + aj * angv[3 * j + 2]
                vx -= wy * nz - wz * ny
                vy -= wz * nx - wx * nz
                vz -= wx * ny - wy * nx
            vn = vx * nx + vy * ny + vz * nz
            fn = kn * delta - meff * cpm * vn_pred
            fx = fn * nx
            fy = fn * ny
            fz = fn * nz
            if frictional:
                sx = vx - vn * nx
                sy = vy - vn * ny
                sz = vz - vn * nz
                zx = hist[3 * p]
                zy = hist[3 * p + 1]
                zz = hist[3 * p + 2]
                zn = zx * nx + zy * ny + zz * nz
                if zn != 0.0:
                    old2 = zx * zx + zy * zy + zz * zz
                    zx -= zn * nx
                    zy -= zn * ny
                    zz -= zn * nz
                    new2 = zx * zx + zy * zy + zz * zz
                    if new2 > 0.0:
                        sc = math.sqrt(old2 / new2)
                        zx *= sc
                        zy *= sc
                        zz *= sc
                zx += sx * dt
                zy += sy * dt
                zz += sz * dt
                ks = ks_ratio * kn
                tx = -ks * zx
                ty = -ks * zy
                tz = -ks * zz
                t2 = tx * tx + ty * ty + tz * tz
                lim = mu * abs(fn)
                if t2 > lim * lim:
                    sc = lim / math.sqrt(t2)
                    tx *= sc
                    ty *= sc
                    tz *= sc
                    zx = -tx / ks
                    zy = -ty / ks
                    zz = -tz / ks
                fx += tx
                fy += ty
                fz += tz
            out[0, q] = fx
            out[1, q] = fy
            out[2, q] = fz
            out[3, q] = ny * tz - nz * ty
            out[4, q] = nz * tx - nx * tz
            out[5, q] = nx * ty - ny * tx
            out[6, q] = hd
            out[7, q] = zx
            out[8, q] = zy
            out[9, q] = zz
        # 3. records, springs and row sums, in list order
        if upto < 3:
            continue
        k = np.uint64(0)
        for i in range(i0, i1):
            ri = rad[i]
            ax = 0.0
            ay = 0.0
            az = 0.0
            bx = 0.0
            by = 0.0
            bz = 0.0
            while k < nq and ci[q0 + k] == np.uint64(i):
                q = q0 + k
                p = cp[q]
                slot = col_slot[p]
                fx = out[0, q]
                fy = out[1, q]
                fz = out[2, q]
                pout[slot, 0] = fx
                pout[slot, 1] = fy
                pout[slot, 2] = fz
                ax += fx
                ay += fy
                az += fz
                if frictional:
                    qx = out[3, q]
                    qy = out[4, q]
                    qz = out[5, q]
                    hd = out[6, q]
                    pout[slot, 3] = qx
                    pout[slot, 4] = qy
                    pout[slot, 5] = qz
                    pout[slot, 6] = hd
                    hist[3 * p] = out[7, q]
                    hist[3 * p + 1] = out[8, q]
                    hist[3 * p + 2] = out[9, q]
                    a = ri - hd
                    bx -= a * qx
                    by -= a * qy
                    bz -= a * qz
                k += np.uint64(1)
            frow[3 * i] = ax
            frow[3 * i + 1] = ay
            frow[3 * i + 2] = az
            trow[3 * i] = bx
            trow[3 * i + 1] = by
            trow[3 * i + 2] = bz


@njit(cache=True, parallel=True, error_model="numpy")
def pair_forces_soa(pos, vel, vpred, angv, rad, mass, row_ptr, pair_j, col_slot, pout, touch,
                       hist, frow, trow, kpm, cpm, ks_ratio, mu, dt, frictional, cp, ci, out,
                       upto=3, chunk=CHUNK, inp=None):
    """As ``pair_forces_staged``, but stage 1 also copies each contact's inputs into
    ``inp`` (23 rows, one column per listed pair; scalar loads, affine stores), so that the
    law's loop reads only contiguous rows (no hardware gathers)."""
    n = rad.shape[0]
    nch = (n + chunk - 1) // chunk
    for c in prange(nch):
        i0 = c * chunk
        i1 = min(i0 + chunk, n)
        q0 = np.uint64(row_ptr[i0])
        nq = np.uint64(0)
        # 1. distance tests; the touching pairs compacted
        for i in range(i0, i1):
            xi, yi, zi = pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]
            ri = rad[i]
            for p in range(row_ptr[i], row_ptr[i + 1]):
                j = pair_j[p]
                dx = xi - pos[3 * j]
                dy = yi - pos[3 * j + 1]
                dz = zi - pos[3 * j + 2]
                d2 = dx * dx + dy * dy + dz * dz
                rs = ri + rad[j]
                slot = col_slot[p]
                if d2 >= rs * rs:
                    touch[slot] = 0
                    if frictional and (hist[3 * p] != 0.0 or hist[3 * p + 1] != 0.0
                                       or hist[3 * p + 2] != 0.0):
                        hist[3 * p] = 0.0
                        hist[3 * p + 1] = 0.0
                        hist[3 * p + 2] = 0.0
                    continue
                touch[slot] = 1
                q = q0 + nq
                cp[q] = np.uint64(p)
                ci[q] = np.uint64(i)
                inp[0, q] = dx
                inp[1, q] = dy
                inp[2, q] = dz
                inp[3, q] = d2
                inp[4, q] = ri
                inp[5, q] = rad[j]
                inp[6, q] = mass[i]
                inp[7, q] = mass[j]
                inp[8, q] = vpred[3 * i] - vpred[3 * j]
                inp[9, q] = vpred[3 * i + 1] - vpred[3 * j + 1]
                inp[10, q] = vpred[3 * i + 2] - vpred[3 * j + 2]
                inp[11, q] = vel[3 * i] - vel[3 * j]
                inp[12, q] = vel[3 * i + 1] - vel[3 * j + 1]
                inp[13, q] = vel[3 * i + 2] - vel[3 * j + 2]
                inp[14, q] = angv[3 * i]
                inp[15, q] = angv[3 * i + 1]
                inp[16, q] = angv[3 * i + 2]
                inp[17, q] = angv[3 * j]
                inp[18, q] = angv[3 * j + 1]
                inp[19, q] = angv[3 * j + 2]
                inp[20, q] = hist[3 * p]
                inp[21, q] = hist[3 * p + 1]
                inp[22, q] = hist[3 * p + 2]
                nq += np.uint64(1)
        # 2. the law, one loop over the chunk's contacts
        if upto < 2:
            continue
        for k in range(nq):
            q = q0 + k
            dx = inp[0, q]
            dy = inp[1, q]
            dz = inp[2, q]
            d2 = inp[3, q]
            ri = inp[4, q]
            rj = inp[5, q]
            rs = ri + rj
            d = math.sqrt(d2)
            nx = dx / d
            ny = dy / d
            nz = dz / d
            delta = rs - d
            mi = inp[6, q]
            mj = inp[7, q]
            meff = mi * mj / (mi + mj)
            vn_pred = inp[8, q] * nx + inp[9, q] * ny + inp[10, q] * nz
            vx = inp[11, q]
            vy = inp[12, q]
            vz = inp[13, q]
            hd = 0.5 * delta
            kn = meff * kpm
            tx = 0.0
            ty = 0.0
            tz = 0.0
            zx = 0.0
            zy = 0.0
            zz = 0.0
            if frictional:
                ai = ri - hd
                aj = rj - hd
                wx = ai * inp[14, q] + aj * inp[17, q]
                wy = ai * inp[15, q] + aj * inp[18, q]
                wz = ai * inp[16, q] + aj * inp[19, q]
                vx -= wy * nz - wz * ny
                vy -= wz * nx - wx * nz
                vz -= wx * ny - wy * nx
            vn = vx * nx + vy * ny + vz * nz
            fn = kn * delta - meff * cpm * vn_pred
            fx = fn * nx
            fy = fn * ny
            fz = fn * nz
            if frictional:
                sx = vx - vn * nx
                sy = vy - vn * ny
                sz = vz - vn * nz
                zx = inp[20, q]
                zy = inp[21, q]
                zz = inp[22, q]
                zn = zx * nx + zy * ny + zz * nz
                if zn != 0.0:
                    old2 = zx * zx + zy * zy + zz * zz
                    zx -= zn * nx
                    zy -= zn * ny
                    zz -= zn * nz
                    new2 = zx * zx + zy * zy + zz * zz
                    if new2 > 0.0:
                        sc = math.sqrt(old2 / new2)
                        zx *= sc
                        zy *= sc
                        zz *= sc
                zx += sx * dt
                zy += sy * dt
                zz += sz * dt
                ks = ks_ratio * kn
                tx = -ks * zx
                ty = -ks * zy
                tz = -ks * zz
                t2 = tx * tx + ty * ty + tz * tz
                lim = mu * abs(fn)
                if t2 > lim * lim:
                    sc = lim / math.sqrt(t2)
                    tx *= sc
                    ty *= sc
                    tz *= sc
                    zx = -tx / ks
                    zy = -ty / ks
                    zz = -tz / ks
                fx += tx
                fy += ty
                fz += tz
            out[0, q] = fx
            out[1, q] = fy
            out[2, q] = fz
            out[3, q] = ny * tz - nz * ty
            out[4, q] = nz * tx - nx * tz
            out[5, q] = nx * ty - ny * tx
            out[6, q] = hd
            out[7, q] = zx
            out[8, q] = zy
            out[9, q] = zz
        # 3. records, springs and row sums, in list order
        if upto < 3:
            continue
        k = np.uint64(0)
        for i in range(i0, i1):
            ri = rad[i]
            ax = 0.0
            ay = 0.0
            az = 0.0
            bx = 0.0
            by = 0.0
            bz = 0.0
            while k < nq and ci[q0 + k] == np.uint64(i):
                q = q0 + k
                p = cp[q]
                slot = col_slot[p]
                fx = out[0, q]
                fy = out[1, q]
                fz = out[2, q]
                pout[slot, 0] = fx
                pout[slot, 1] = fy
                pout[slot, 2] = fz
                ax += fx
                ay += fy
                az += fz
                if frictional:
                    qx = out[3, q]
                    qy = out[4, q]
                    qz = out[5, q]
                    hd = out[6, q]
                    pout[slot, 3] = qx
                    pout[slot, 4] = qy
                    pout[slot, 5] = qz
                    pout[slot, 6] = hd
                    hist[3 * p] = out[7, q]
                    hist[3 * p + 1] = out[8, q]
                    hist[3 * p + 2] = out[9, q]
                    a = ri - hd
                    bx -= a * qx
                    by -= a * qy
                    bz -= a * qz
                k += np.uint64(1)
            frow[3 * i] = ax
            frow[3 * i + 1] = ay
            frow[3 * i + 2] = az
            trow[3 * i] = bx
            trow[3 * i + 1] = by
            trow[3 * i + 2] = bz


@njit(cache=True, parallel=True)
def _probe_vector(a, idx, out):
    for _ in prange(1):
        for k in range(idx.shape[0]):
            i = idx[k]
            out[k] = a[3 * i] * a[3 * i + 1] + a[3 * i + 2]


@njit(cache=True, parallel=True)
def _probe_scalar(a, idx, out):
    for _ in prange(1):
        for k in range(idx.shape[0]):
            i = idx[k]
            out[k] = a[3 * i] * a[3 * i + 1] + a[3 * i + 2]
            if out[k] > 1e300:   # an early exit: LLVM leaves this loop scalar
                break


def gather_probe(n=10_000, m=200_000, calls=50):
    """CPU ns per element of ``out[k] = a[3i] a[3i+1] + a[3i+2]``, ``i = idx[k]`` random:
    the loop vectorised with hardware gathers against the same loop kept scalar."""
    rng = np.random.default_rng(0)
    a = rng.random(3 * n) + 1.0
    idx = rng.integers(0, n, m).astype(np.uint64)
    out = np.zeros(m)
    res = {}
    for name, f in (("vector (gathers)", _probe_vector), ("scalar", _probe_scalar)):
        f(a, idx, out)
        c0 = time.process_time()
        for _ in range(calls):
            f(a, idx, out)
        res[name] = (time.process_time() - c0) / (calls * m) * 1e9
    return res


def scratch(eng):
    """``cp``, ``ci``, ``out`` and ``inp`` for the engine's current lists."""
    p = eng._pair_j.shape[0]
    return (np.zeros(p, np.uint64), np.zeros(p, np.uint64), np.zeros((10, p)),
            np.zeros((23, p)))


def staged_call(eng, sc, upto=3, chunk=CHUNK, soa=False):
    """The staged pass on the engine's arrays; ``upto`` < 3 stops after stage 1 or 2
    (timing of the stages; the results are then incomplete); ``soa``: ``pair_forces_soa``."""
    e, law = eng, eng.law
    cp, ci, out, inp = sc
    kernel = pair_forces_soa if soa else pair_forces_staged
    extra = (inp,) if soa else ()
    flat = [a.reshape(-1) for a in (e._pos, e._vel, e._vpred, e._angv)]
    hist, frow, trow = (a.reshape(-1) for a in (e._hist, e._frow, e._trow))
    return lambda: kernel(
        *flat, e._rad, e._mass, e._row_ptr, e._pair_j,
        e._col_slot, e._pout, e._touch, hist, frow, trow, law.stiffness_per_mass,
        law.damping_per_mass, law.ks_over_kn, law.mu_particle, e.dt_s, e._fric, cp, ci, out,
        upto, chunk, *extra)


def asm_counts(kernel):
    """Vector roots, divisions and gathers in a compiled pass (all its kernels; needs a
    fresh compilation: Numba does not inspect cached code, so run with an empty
    ``NUMBA_CACHE_DIR``)."""
    text = "\n".join(kernel.inspect_asm().values())
    return {w: len(re.findall(w, text)) for w in ("vsqrtpd", "vdivpd", "vgatherqpd",
                                                  "vgatherdpd", "sqrtsd", "divsd")}


def identical(eng, sc, soa=False):
    """Both passes from one state: are records, flags, springs and row sums bit-identical?"""
    from bench_kernels import pass_calls

    saved = {k: getattr(eng, k).copy() for k in ("_pout", "_touch", "_hist", "_frow", "_trow")}
    pass_calls(eng, "pairs")()
    ref = {k: getattr(eng, k).copy() for k in saved}
    for k, v in saved.items():
        getattr(eng, k)[...] = v
    staged_call(eng, sc, soa=soa)()
    got = {k: getattr(eng, k).copy() for k in saved}
    touch = ref["_touch"].astype(bool)
    same = {k: bool(np.array_equal(ref[k][touch] if k == "_pout" else ref[k],
                                   got[k][touch] if k == "_pout" else got[k]))
            for k in saved}
    for k, v in saved.items():
        getattr(eng, k)[...] = v
    return same


def engine_of(args):
    if args.bed.endswith(".npz"):
        from bench_kernels import make_engine

        return make_engine(args.bed, args.rough, False, args.warmup)
    from bench_size_walls import build, read_state, scene_of

    wall = "rough" if args.rough else "smooth"
    return build(read_state(args.bed), scene_of(str(Path(args.bed).parent / "scene.toml")),
                 wall, 1, 0.2, 1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bed", required=True)
    parser.add_argument("--rough", action="store_true")
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--chunk", type=int, default=CHUNK, help="particles per chunk")
    args = parser.parse_args(argv)
    print("gather probe, CPU ns per element:",
          {k: round(v, 1) for k, v in gather_probe().items()})
    from bench_kernels import pass_calls

    eng = engine_of(args)
    sc = scratch(eng)
    drift, ref_pairs, gather = (pass_calls(eng, k) for k in ("drift", "pairs", "gather"))
    variants = {}
    for name, soa in (("gathers", False), ("SoA inputs", True)):
        print(f"{name}: bit-identical:", identical(eng, sc, soa))
        kernel = pair_forces_soa if soa else pair_forces_staged
        print(f"{name}: compiled pass:", asm_counts(kernel))
        new_pairs = staged_call(eng, sc, 3, args.chunk, soa)
        variants[f"{name}: pair pass"] = (ref_pairs, new_pairs)
        variants[f"{name}: stage 1 alone"] = (ref_pairs, staged_call(eng, sc, 1, args.chunk, soa))
        variants[f"{name}: stages 1-2"] = (ref_pairs, staged_call(eng, sc, 2, args.chunk, soa))
        variants[f"{name}: whole frozen step"] = (
            lambda: (drift(), ref_pairs(), gather()),
            lambda new_pairs=new_pairs: (drift(), new_pairs(), gather()))
    n = eng.n_particles
    print(f"N = {n}, listed pairs {eng._pair_j.shape[0] / n:.2f}, contacts "
          f"{eng.n_contacts() / n:.2f} per particle")
    for name, (a, b) in variants.items():
        a()
        b()
        ta, tb = [], []
        for _ in range(args.rounds):
            for f, acc in ((a, ta), (b, tb)):
                c0 = time.process_time()
                for _ in range(args.calls):
                    f()
                acc.append((time.process_time() - c0) / (args.calls * n) * 1e9)
        ratio = np.array(ta) / np.array(tb)
        q1, med, q3 = np.percentile(ratio, [25, 50, 75])
        print(f"{name}: reference {np.median(ta):.0f} ns, staged {np.median(tb):.0f} ns CPU per "
              f"particle; speed-up {med:.2f}x ({q1:.2f}-{q3:.2f}), {args.rounds} x "
              f"{args.calls} calls")


if __name__ == "__main__":
    main()
