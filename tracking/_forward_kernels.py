"""Numba kernels of the X-ray renderer: cone-beam ray casting through spheres."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _ray(u, v, up, vp, pix_over_sdd, eu, ev, b, out):
    """Unit direction of the ray through image point (u, v) into ``out`` (3,)."""
    a = (u - up) * pix_over_sdd
    c = (v - vp) * pix_over_sdd
    n2 = 0.0
    for k in range(3):
        out[k] = b[k] + a * eu[k] + c * ev[k]
        n2 += out[k] * out[k]
    n = math.sqrt(n2)
    for k in range(3):
        out[k] /= n


@njit(cache=True, inline="always")
def _sphere_interval(s, d, cx, cy, cz, radius):
    """Entry and exit parameters of the ray s + t d through a sphere (NaN if missed)."""
    mx, my, mz = s[0] - cx, s[1] - cy, s[2] - cz
    bb = mx * d[0] + my * d[1] + mz * d[2]
    cc = mx * mx + my * my + mz * mz - radius * radius
    disc = bb * bb - cc
    if disc <= 0.0:
        return math.nan, math.nan
    r = math.sqrt(disc)
    return -bb - r, -bb + r


@njit(cache=True, inline="always")
def _log_cosh(x):
    ax = abs(x)
    return ax + math.log1p(math.exp(-2.0 * ax)) - math.log(2.0)


@njit(cache=True, inline="always")
def _bed_length(ns, nd, t0, t1, plane_h, width):
    """Integral over ``t0 < t < t1`` of the bed's solid fraction along a ray.

    The fraction is ``(1 - tanh(s / width)) / 2`` at signed height ``s`` above
    the free surface: a surface rough and dilated over about ``width``.
    """
    if width <= 0.0:
        lo, hi = t0, t1
        if abs(nd) < 1e-15:
            return (t1 - t0) if ns <= plane_h else 0.0
        tc = (plane_h - ns) / nd
        if nd > 0:
            hi = min(hi, tc)
        else:
            lo = max(lo, tc)
        return max(hi - lo, 0.0)
    a0 = (ns + nd * t0 - plane_h) / width
    a1 = (ns + nd * t1 - plane_h) / width
    if abs(a1 - a0) < 1e-9:
        return (t1 - t0) * 0.5 * (1.0 - math.tanh(0.5 * (a0 + a1)))
    return 0.5 * (t1 - t0) - 0.5 * (t1 - t0) * (_log_cosh(a1) - _log_cosh(a0)) / (a1 - a0)


@njit(cache=True, parallel=True)
def background_attenuation(rows, cols, up, vp, pix_over_sdd, eu, ev, b, s,
                           radius_m, wall_m, mu_wall, mu_bed, plane_n, plane_h, surface_width_m):
    """Attenuation ``-ln T`` (rows, cols) of the container wall and the bed.

    The bed is the part of the inner sphere below the plane
    ``plane_n . p = plane_h`` (the free surface, softened over
    ``surface_width_m``), of effective attenuation ``mu_bed`` [1/m]; the wall
    is the shell between ``radius_m`` and ``radius_m + wall_m``.
    """
    out = np.zeros((rows, cols))
    for i in prange(rows):
        d = np.empty(3)
        for j in range(cols):
            _ray(float(j), float(i), up, vp, pix_over_sdd, eu, ev, b, d)
            t0, t1 = _sphere_interval(s, d, 0.0, 0.0, 0.0, radius_m + wall_m)
            if math.isnan(t0):
                continue
            a = mu_wall * (t1 - t0)
            i0, i1 = _sphere_interval(s, d, 0.0, 0.0, 0.0, radius_m)
            if not math.isnan(i0):
                a -= mu_wall * (i1 - i0)
                ns = plane_n[0] * s[0] + plane_n[1] * s[1] + plane_n[2] * s[2]
                nd = plane_n[0] * d[0] + plane_n[1] * d[1] + plane_n[2] * d[2]
                a += mu_bed * _bed_length(ns, nd, i0, i1, plane_h, surface_width_m)
            out[i, j] = a
    return out


@njit(cache=True)
def core_transmission(u0, v0, n_u, n_v, sub, up, vp, pix_over_sdd, eu, ev, b, s,
                      centre, radius_m, mu_core):
    """Transmission of the tracer core on a sub-sampled patch.

    The patch covers pixels ``u0 .. u0 + n_u - 1`` and ``v0 .. v0 + n_v - 1``;
    each pixel is sampled by ``sub x sub`` rays at the centres of its
    sub-pixels. Returns an array of shape ``(n_v * sub, n_u * sub)``.
    """
    out = np.ones((n_v * sub, n_u * sub))
    d = np.empty(3)
    step = 1.0 / sub
    first = -0.5 + 0.5 * step
    for i in range(n_v * sub):
        v = v0 + first + i * step
        for j in range(n_u * sub):
            u = u0 + first + j * step
            _ray(u, v, up, vp, pix_over_sdd, eu, ev, b, d)
            t0, t1 = _sphere_interval(s, d, centre[0], centre[1], centre[2], radius_m)
            if not math.isnan(t0):
                out[i, j] = math.exp(-mu_core * (t1 - t0))
    return out
