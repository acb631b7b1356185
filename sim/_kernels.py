"""Numba kernels of the engine's time step (private; see :mod:`sim.engine`).

One step of velocity Verlet with half-kicks (translation and rotation):

1. ``_drift``:  v += dt/2 F/m, w += dt/2 T/I (with the forces of time t), then
   x += dt v; returns, per chunk of particles, the largest squared
   displacement since the last neighbour-list rebuild (lab frame and, with a
   rough wall, rotating frame).
2. ``_pair_forces``: forces of the half Verlet list at x(t+dt) with the
   half-step velocities v(t+dt/2) (standard DEM practice: the damping and the
   tangential spring increment use the half-step velocities). Each pair's force
   goes to a per-pair array and is summed into row ``i`` in list order.
3. ``_gather_and_kick``: for each particle, in a fixed order, subtract the
   forces of the pairs where it is ``j`` (transposed list), add walls and
   gravity, then v += dt/2 F/m, w += dt/2 T/I.

Every sum is done by one thread in a fixed order, so results do not depend on
the number of threads (no racy accumulation).
"""

from __future__ import annotations

import math

import numpy as np

from . import _kernels_threading  # noqa: F401  (must precede the first parallel launch)
from numba import njit, objmode, prange

CHUNK = 256  # particles per chunk of the displacement check


@njit(cache=True, inline="always", error_model="numpy")
def _contact(nx, ny, nz, delta, vx, vy, vz, vn_pred, meff, kpm, cpm, ks_ratio, mu, dt, hist, h,
             frictional):
    """Force on ``i`` of one contact, and its tangential part.

    ``n`` points from the partner to ``i``; ``v`` is the half-step velocity
    of ``i``'s contact point relative to the partner's (it increments the
    tangential displacement: midpoint rule over the step); ``vn_pred`` is the
    predicted normal relative velocity at the end of the step (it sets the
    normal damping). Updates ``hist[h]`` (the tangential displacement) when
    frictional.
    """
    kn = meff * kpm
    vn = vx * nx + vy * ny + vz * nz
    fn = kn * delta - meff * cpm * vn_pred
    fx = fn * nx
    fy = fn * ny
    fz = fn * nz
    tx = 0.0
    ty = 0.0
    tz = 0.0
    if frictional:
        sx = vx - vn * nx
        sy = vy - vn * ny
        sz = vz - vn * nz
        zx = hist[h, 0]
        zy = hist[h, 1]
        zz = hist[h, 2]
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
        hist[h, 0] = zx
        hist[h, 1] = zy
        hist[h, 2] = zz
        fx += tx
        fy += ty
        fz += tz
    return fx, fy, fz, tx, ty, tz


@njit(cache=True, inline="always", error_model="numpy")
def _wall_slip_velocity(vel, angv, i, yi, zi, nx, ny, nz, a, om, frictional):
    """Velocity of particle i relative to a wall turning at om about +x, at the contact point.

    Frictionless scenes need only the normal part, which ``vn_pred`` carries, so they
    return the particle's velocity unchanged. Otherwise the contact point is
    c = x - a n: the wall's surface velocity om x_hat x c is subtracted and the spin's
    -a (w x n) added.
    """
    vx = vel[i, 0]
    vy = vel[i, 1]
    vz = vel[i, 2]
    if frictional:
        cy = yi - a * ny
        cz = zi - a * nz
        vy += om * cz
        vz -= om * cy
        wx, wy, wz = angv[i, 0], angv[i, 1], angv[i, 2]
        vx -= a * (wy * nz - wz * ny)
        vy -= a * (wz * nx - wx * nz)
        vz -= a * (wx * ny - wy * nx)
    return vx, vy, vz


@njit(cache=True, parallel=True, error_model="numpy")
def _drift(pos, vel, vpred, angv, force, torque, inv_m, inv_i, dt, ref_pos, ref_rot, cos_t,
           sin_t, use_rot, frictional, chunk_max):
    n = pos.shape[0]
    nch = chunk_max.shape[0]
    hdt = 0.5 * dt
    for c in prange(nch):
        m = 0.0
        for i in range(c * CHUNK, min((c + 1) * CHUNK, n)):
            im = inv_m[i]
            vx = vel[i, 0] + hdt * force[i, 0] * im
            vy = vel[i, 1] + hdt * force[i, 1] * im
            vz = vel[i, 2] + hdt * force[i, 2] * im
            vel[i, 0] = vx
            vel[i, 1] = vy
            vel[i, 2] = vz
            vpred[i, 0] = vx + hdt * force[i, 0] * im
            vpred[i, 1] = vy + hdt * force[i, 1] * im
            vpred[i, 2] = vz + hdt * force[i, 2] * im
            x = pos[i, 0] + dt * vx
            y = pos[i, 1] + dt * vy
            z = pos[i, 2] + dt * vz
            pos[i, 0] = x
            pos[i, 1] = y
            pos[i, 2] = z
            if frictional:
                ii = inv_i[i]
                angv[i, 0] += hdt * torque[i, 0] * ii
                angv[i, 1] += hdt * torque[i, 1] * ii
                angv[i, 2] += hdt * torque[i, 2] * ii
            dx = x - ref_pos[i, 0]
            dy = y - ref_pos[i, 1]
            dz = z - ref_pos[i, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if not d2 <= m:  # also catches NaN
                m = d2 if d2 == d2 else np.inf
            if use_rot:
                ry = cos_t * y + sin_t * z
                rz = -sin_t * y + cos_t * z
                dx = x - ref_rot[i, 0]
                dy = ry - ref_rot[i, 1]
                dz = rz - ref_rot[i, 2]
                d2 = dx * dx + dy * dy + dz * dz
                if d2 > m:
                    m = d2
        chunk_max[c] = m


@njit(cache=True, parallel=True, error_model="numpy")
def _pair_forces(pos, vel, vpred, angv, rad, mass, row_ptr, pair_j, col_slot, pout, touch, hist,
                 frow, trow, kpm, cpm, ks_ratio, mu, dt, frictional):
    n = pos.shape[0]
    for i in prange(n):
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
            slot = col_slot[p]
            if d2 >= rs * rs:
                touch[slot] = 0
                if frictional and (hist[p, 0] != 0.0 or hist[p, 1] != 0.0 or hist[p, 2] != 0.0):
                    hist[p, 0] = 0.0  # the contact ended: forget it
                    hist[p, 1] = 0.0
                    hist[p, 2] = 0.0
                continue
            touch[slot] = 1
            d = math.sqrt(d2)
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
                # v_rel -= (a_i w_i + a_j w_j) x n
                vx -= wy * nz - wz * ny
                vy -= wz * nx - wx * nz
                vz -= wx * ny - wy * nx
            fx, fy, fz, tx, ty, tz = _contact(nx, ny, nz, delta, vx, vy, vz, vn_pred, meff, kpm,
                                              cpm, ks_ratio, mu, dt, hist, p, frictional)
            pout[slot, 0] = fx
            pout[slot, 1] = fy
            pout[slot, 2] = fz
            ax += fx
            ay += fy
            az += fz
            if frictional:
                qx = ny * tz - nz * ty
                qy = nz * tx - nx * tz
                qz = nx * ty - ny * tx
                pout[slot, 3] = qx
                pout[slot, 4] = qy
                pout[slot, 5] = qz
                pout[slot, 6] = hd
                a = ri - hd
                bx -= a * qx
                by -= a * qy
                bz -= a * qz
        frow[i, 0] = ax
        frow[i, 1] = ay
        frow[i, 2] = az
        trow[i, 0] = bx
        trow[i, 1] = by
        trow[i, 2] = bz


@njit(cache=True, parallel=True, error_model="numpy")
def _gather_and_kick(pos, vel, vpred, angv, rad, mass, inv_m, inv_i, col_ptr, pout,
                     touch, frow, trow, force, torque, gx, gy, gz,
                     sw_kind, sw_par, sw_hist,
                     wrow_ptr, wall_idx, wpos, wrad, w_omega, cos_t, sin_t, whist,
                     kpm, cpm, ks_ratio, mu_wall, dt, frictional):
    n = pos.shape[0]
    hdt = 0.5 * dt
    n_sw = sw_kind.shape[0]
    for i in prange(n):
        fx = frow[i, 0]
        fy = frow[i, 1]
        fz = frow[i, 2]
        bx = trow[i, 0]
        by = trow[i, 1]
        bz = trow[i, 2]
        ri = rad[i]
        for k in range(col_ptr[i], col_ptr[i + 1]):
            if not touch[k]:
                continue
            fx -= pout[k, 0]
            fy -= pout[k, 1]
            fz -= pout[k, 2]
            if frictional:
                a = ri - pout[k, 6]
                bx -= a * pout[k, 3]
                by -= a * pout[k, 4]
                bz -= a * pout[k, 5]
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        mi = mass[i]
        # smooth walls
        for w in range(n_sw):
            delta = -1.0
            nx = 0.0
            ny = 0.0
            nz = 0.0
            om = 0.0
            if sw_kind[w] == 0:
                rw = sw_par[w, 0]
                om = sw_par[w, 1]
                d2 = xi * xi + yi * yi + zi * zi
                lim = rw - ri
                if lim <= 0.0 or d2 > lim * lim:
                    d = math.sqrt(d2)
                    if d > 0.0:
                        delta = d + ri - rw
                        nx = -xi / d
                        ny = -yi / d
                        nz = -zi / d
            else:
                nx = sw_par[w, 3]
                ny = sw_par[w, 4]
                nz = sw_par[w, 5]
                dist = (xi - sw_par[w, 0]) * nx + (yi - sw_par[w, 1]) * ny + \
                    (zi - sw_par[w, 2]) * nz
                delta = ri - dist
            if delta <= 0.0:
                if frictional and (sw_hist[w, i, 0] != 0.0 or sw_hist[w, i, 1] != 0.0
                                   or sw_hist[w, i, 2] != 0.0):
                    sw_hist[w, i, 0] = 0.0
                    sw_hist[w, i, 1] = 0.0
                    sw_hist[w, i, 2] = 0.0
                continue
            a = ri - 0.5 * delta
            vn_pred = vpred[i, 0] * nx + vpred[i, 1] * ny + vpred[i, 2] * nz
            vx, vy, vz = _wall_slip_velocity(vel, angv, i, yi, zi, nx, ny, nz, a, om,
                                             frictional)
            cfx, cfy, cfz, tx, ty, tz = _contact(nx, ny, nz, delta, vx, vy, vz, vn_pred, mi, kpm,
                                                 cpm, ks_ratio, mu_wall, dt, sw_hist[w], i,
                                                 frictional)
            fx += cfx
            fy += cfy
            fz += cfz
            if frictional:
                bx -= a * (ny * tz - nz * ty)
                by -= a * (nz * tx - nx * tz)
                bz -= a * (nx * ty - ny * tx)
        # rough wall particles (lab position: rotate the rotating-frame centre by +omega t)
        for p in range(wrow_ptr[i], wrow_ptr[i + 1]):
            w = wall_idx[p]
            cx = wpos[w, 0]
            cy = cos_t * wpos[w, 1] - sin_t * wpos[w, 2]
            cz = sin_t * wpos[w, 1] + cos_t * wpos[w, 2]
            dx = xi - cx
            dy = yi - cy
            dz = zi - cz
            d2 = dx * dx + dy * dy + dz * dz
            rs = ri + wrad[w]
            if d2 >= rs * rs:
                if frictional and (whist[p, 0] != 0.0 or whist[p, 1] != 0.0
                                   or whist[p, 2] != 0.0):
                    whist[p, 0] = 0.0
                    whist[p, 1] = 0.0
                    whist[p, 2] = 0.0
                continue
            d = math.sqrt(d2)
            nx = dx / d
            ny = dy / d
            nz = dz / d
            delta = rs - d
            a = ri - 0.5 * delta
            vn_pred = vpred[i, 0] * nx + (vpred[i, 1] + w_omega * cz) * ny \
                + (vpred[i, 2] - w_omega * cy) * nz
            vx, vy, vz = _wall_slip_velocity(vel, angv, i, yi, zi, nx, ny, nz, a, w_omega,
                                             frictional)
            cfx, cfy, cfz, tx, ty, tz = _contact(nx, ny, nz, delta, vx, vy, vz, vn_pred, mi, kpm,
                                                 cpm, ks_ratio, mu_wall, dt, whist, p, frictional)
            fx += cfx
            fy += cfy
            fz += cfz
            if frictional:
                bx -= a * (ny * tz - nz * ty)
                by -= a * (nz * tx - nx * tz)
                bz -= a * (nx * ty - ny * tx)
        fx += mi * gx
        fy += mi * gy
        fz += mi * gz
        force[i, 0] = fx
        force[i, 1] = fy
        force[i, 2] = fz
        im = inv_m[i]
        vel[i, 0] += hdt * fx * im
        vel[i, 1] += hdt * fy * im
        vel[i, 2] += hdt * fz * im
        if frictional:
            torque[i, 0] = bx
            torque[i, 1] = by
            torque[i, 2] = bz
            ii = inv_i[i]
            angv[i, 0] += hdt * bx * ii
            angv[i, 1] += hdt * by * ii
            angv[i, 2] += hdt * bz * ii


@njit(cache=True)
def _max_of(a):
    m = 0.0
    for k in range(a.shape[0]):
        if not a[k] <= m:
            m = a[k] if a[k] == a[k] else np.inf
    return m


@njit(cache=True)
def _wall_angle(w_omega, t0, step, dt):
    t = t0 + step * dt
    return math.cos(w_omega * t), math.sin(w_omega * t)


@njit(cache=True)
def _now():
    with objmode(t="f8"):
        t = _perf_counter()
    return t


def _perf_counter():
    import time
    return time.perf_counter()


@njit(cache=True)
def advance(n_steps, start_mid_step, step0, t0, dt, skin2_quarter,
            pos, vel, vpred, angv, force, torque, frow, trow, rad, mass, inv_m, inv_i,
            ref_pos, ref_rot, use_rot, chunk_max,
            row_ptr, pair_j, col_ptr, col_slot, pout, touch, hist,
            gx, gy, gz, sw_kind, sw_par, sw_hist,
            wrow_ptr, wall_idx, wpos, wrad, w_omega, whist,
            kpm, cpm, ks_ratio, mu_p, mu_w, frictional, timed, timings):
    """Advance up to ``n_steps`` steps; stop early when the list must be rebuilt.

    Returns
    -------
    done : int
        Completed steps.
    mid_step : bool
        True when it stopped after the drift of step ``done`` (positions at
        ``t + dt``): the caller rebuilds the lists and calls again with
        ``start_mid_step=True``.

    With ``timed``, adds wall seconds to ``timings``: [0] pair forces + gather, walls and
    closing half-kick, [1] opening half-kick and drift, [2] the pair forces alone.
    """
    t_a = 0.0
    t_b = 0.0
    for s in range(n_steps):
        step = step0 + s
        c1, s1 = _wall_angle(w_omega, t0, step + 1, dt)
        if not (s == 0 and start_mid_step):
            if timed:
                t_a = _now()
            _drift(pos, vel, vpred, angv, force, torque, inv_m, inv_i, dt, ref_pos, ref_rot, c1,
                   s1, use_rot, frictional, chunk_max)
            m = _max_of(chunk_max)
            if timed:
                timings[1] += _now() - t_a
            if not m <= skin2_quarter:
                return s, True
        if timed:
            t_a = _now()
        _pair_forces(pos, vel, vpred, angv, rad, mass, row_ptr, pair_j, col_slot, pout, touch, hist,
                     frow, trow,
                     kpm, cpm, ks_ratio, mu_p, dt, frictional)
        if timed:
            t_b = _now()
            timings[2] += t_b - t_a
        _gather_and_kick(pos, vel, vpred, angv, rad, mass, inv_m, inv_i, col_ptr, pout,
                         touch, frow, trow, force, torque, gx, gy, gz, sw_kind, sw_par, sw_hist,
                         wrow_ptr, wall_idx, wpos, wrad, w_omega, c1, s1, whist,
                         kpm, cpm, ks_ratio, mu_w, dt, frictional)
        if timed:
            timings[0] += _now() - t_a
    return n_steps, False


def compute_forces(pos, vel, angv, force, torque, frow, trow, rad, mass, inv_m, inv_i,
                   row_ptr, pair_j, col_ptr, col_slot, pout, touch, hist,
                   gx, gy, gz, sw_kind, sw_par, sw_hist,
                   wrow_ptr, wall_idx, wpos, wrad, w_omega, cos_t, sin_t, whist,
                   kpm, cpm, ks_ratio, mu_p, mu_w, frictional):
    """Forces and torques at the current state, without changing velocities (dt = 0 kick).

    Used to initialise the engine: the damping uses the current velocities and
    the tangential springs are advanced by ``V_s * 0``, i.e. left unchanged.
    """
    _pair_forces(pos, vel, vel, angv, rad, mass, row_ptr, pair_j, col_slot, pout, touch, hist,
                 frow, trow,
                 kpm, cpm, ks_ratio, mu_p, 0.0, frictional)
    _gather_and_kick(pos, vel, vel, angv, rad, mass, inv_m, inv_i, col_ptr, pout, touch,
                     frow, trow, force, torque, gx, gy, gz, sw_kind, sw_par, sw_hist,
                     wrow_ptr, wall_idx, wpos, wrad, w_omega, cos_t, sin_t, whist,
                     kpm, cpm, ks_ratio, mu_w, 0.0, frictional)


@njit(cache=True)
def max_overlap_ratio(pos, rad, row_ptr, pair_j, sw_kind, sw_par, wrow_ptr, wall_idx, wpos, wrad,
                      cos_t, sin_t):
    """Largest ``overlap / smaller diameter`` over current contacts (0 if none)."""
    m = 0.0
    n = pos.shape[0]
    for i in range(n):
        ri = rad[i]
        for p in range(row_ptr[i], row_ptr[i + 1]):
            j = pair_j[p]
            d = math.sqrt((pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2
                          + (pos[i, 2] - pos[j, 2]) ** 2)
            delta = ri + rad[j] - d
            if delta > 0.0:
                r = delta / (2.0 * min(ri, rad[j]))
                if not r <= m:
                    m = r
        for w in range(sw_kind.shape[0]):
            if sw_kind[w] == 0:
                d = math.sqrt(pos[i, 0] ** 2 + pos[i, 1] ** 2 + pos[i, 2] ** 2)
                delta = d + ri - sw_par[w, 0]
            else:
                delta = ri - ((pos[i, 0] - sw_par[w, 0]) * sw_par[w, 3]
                              + (pos[i, 1] - sw_par[w, 1]) * sw_par[w, 4]
                              + (pos[i, 2] - sw_par[w, 2]) * sw_par[w, 5])
            if delta > 0.0:
                r = delta / (2.0 * ri)
                if not r <= m:
                    m = r
        for p in range(wrow_ptr[i], wrow_ptr[i + 1]):
            w = wall_idx[p]
            cy = cos_t * wpos[w, 1] - sin_t * wpos[w, 2]
            cz = sin_t * wpos[w, 1] + cos_t * wpos[w, 2]
            d = math.sqrt((pos[i, 0] - wpos[w, 0]) ** 2 + (pos[i, 1] - cy) ** 2
                          + (pos[i, 2] - cz) ** 2)
            delta = ri + wrad[w] - d
            if delta > 0.0:
                r = delta / (2.0 * min(ri, wrad[w]))
                if not r <= m:
                    m = r
    return m


@njit(cache=True)
def elastic_energy(pos, rad, mass, row_ptr, pair_j, sw_kind, sw_par, wrow_ptr, wall_idx, wpos,
                   wrad, cos_t, sin_t, kpm, ks_ratio, hist, sw_hist, whist, frictional):
    """Energy stored in the normal and tangential springs of current contacts [J]."""
    e = 0.0
    n = pos.shape[0]
    for i in range(n):
        ri = rad[i]
        mi = mass[i]
        for p in range(row_ptr[i], row_ptr[i + 1]):
            j = pair_j[p]
            d = math.sqrt((pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2
                          + (pos[i, 2] - pos[j, 2]) ** 2)
            delta = ri + rad[j] - d
            if delta > 0.0:
                kn = kpm * mi * mass[j] / (mi + mass[j])
                e += 0.5 * kn * delta * delta
                if frictional:
                    e += 0.5 * ks_ratio * kn * (hist[p, 0] ** 2 + hist[p, 1] ** 2 + hist[p, 2] ** 2)
        for w in range(sw_kind.shape[0]):
            if sw_kind[w] == 0:
                d = math.sqrt(pos[i, 0] ** 2 + pos[i, 1] ** 2 + pos[i, 2] ** 2)
                delta = d + ri - sw_par[w, 0]
            else:
                delta = ri - ((pos[i, 0] - sw_par[w, 0]) * sw_par[w, 3]
                              + (pos[i, 1] - sw_par[w, 1]) * sw_par[w, 4]
                              + (pos[i, 2] - sw_par[w, 2]) * sw_par[w, 5])
            if delta > 0.0:
                e += 0.5 * kpm * mi * delta * delta
                if frictional:
                    e += 0.5 * ks_ratio * kpm * mi * (sw_hist[w, i, 0] ** 2 + sw_hist[w, i, 1] ** 2
                                                      + sw_hist[w, i, 2] ** 2)
        for p in range(wrow_ptr[i], wrow_ptr[i + 1]):
            w = wall_idx[p]
            cy = cos_t * wpos[w, 1] - sin_t * wpos[w, 2]
            cz = sin_t * wpos[w, 1] + cos_t * wpos[w, 2]
            d = math.sqrt((pos[i, 0] - wpos[w, 0]) ** 2 + (pos[i, 1] - cy) ** 2
                          + (pos[i, 2] - cz) ** 2)
            delta = ri + wrad[w] - d
            if delta > 0.0:
                e += 0.5 * kpm * mi * delta * delta
                if frictional:
                    e += 0.5 * ks_ratio * kpm * mi * (whist[p, 0] ** 2 + whist[p, 1] ** 2
                                                      + whist[p, 2] ** 2)
    return e


@njit(cache=True)
def count_contacts(pos, rad, row_ptr, pair_j, sw_kind, sw_par, wrow_ptr, wall_idx, wpos, wrad,
                   cos_t, sin_t):
    """Number of current contacts (pairs, smooth walls and wall particles)."""
    count = 0
    n = pos.shape[0]
    for i in range(n):
        ri = rad[i]
        for p in range(row_ptr[i], row_ptr[i + 1]):
            j = pair_j[p]
            d2 = (pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2 \
                + (pos[i, 2] - pos[j, 2]) ** 2
            if d2 < (ri + rad[j]) ** 2:
                count += 1
        for w in range(sw_kind.shape[0]):
            if sw_kind[w] == 0:
                d = math.sqrt(pos[i, 0] ** 2 + pos[i, 1] ** 2 + pos[i, 2] ** 2)
                delta = d + ri - sw_par[w, 0]
            else:
                delta = ri - ((pos[i, 0] - sw_par[w, 0]) * sw_par[w, 3]
                              + (pos[i, 1] - sw_par[w, 1]) * sw_par[w, 4]
                              + (pos[i, 2] - sw_par[w, 2]) * sw_par[w, 5])
            if delta > 0.0:
                count += 1
        for p in range(wrow_ptr[i], wrow_ptr[i + 1]):
            w = wall_idx[p]
            cy = cos_t * wpos[w, 1] - sin_t * wpos[w, 2]
            cz = sin_t * wpos[w, 1] + cos_t * wpos[w, 2]
            d2 = (pos[i, 0] - wpos[w, 0]) ** 2 + (pos[i, 1] - cy) ** 2 + (pos[i, 2] - cz) ** 2
            if d2 < (ri + wrad[w]) ** 2:
                count += 1
    return count
