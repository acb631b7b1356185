"""Numba kernels of the flowing-layer passage search (:meth:`tracking.pipeline._Run.recover_layer`).

The search scores every combination of exit, entry and dip on a grid (a few thousand)
at some 15 times per frame of the gap. :func:`trail_uv` forms the image path of
every combination (what :func:`tracking.motion.layer_trail_paths` forms with numpy
from the same end points, the reference) and :func:`mean_response` averages the
matched filter's response along each frame's smear (what
:func:`tracking.motion.sample_response` samples, the reference), without the
temporary arrays of the vectorised versions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def trail_uv(te, tn, ue, we, un, wn, dip, alpha, nrm, tq, uv_a, uv_b, pp):
    """Image points ``(m, q, 2)`` of ``m`` passages at the times ``tq (q,)``.

    Passage ``k`` follows the arc ``a`` (images ``uv_a (q, 2)``) until ``te[k]``, runs
    straight from the 3-D exit point (image ``ue[k]``, depth ``we[k]``) to the entry
    point (``un[k]``, ``wn[k]``) until ``tn[k]``, covering the fraction
    ``f = tau + alpha[k] tau (tau - 1)`` of it at the time fraction ``tau`` (constant
    acceleration; constant speed for ``alpha = 0``), offset by ``dip[k] sin(pi f)``
    along the image normal ``nrm[k]``, and follows the arc ``b`` (``uv_b``) after. The
    run's point at ``f`` images at the mean of the ends' images weighted by
    ``(1 - f) we`` and ``f wn``.
    """
    m, q = te.shape[0], tq.shape[0]
    out = np.empty((m, q, 2))
    for k in range(m):
        span = tn[k] - te[k]
        de0, de1 = ue[k, 0] - pp[0], ue[k, 1] - pp[1]
        dn0, dn1 = un[k, 0] - pp[0], un[k, 1] - pp[1]
        for j in range(q):
            t = tq[j]
            if t < te[k]:
                out[k, j, 0], out[k, j, 1] = uv_a[j, 0], uv_a[j, 1]
                continue
            if t > tn[k]:
                out[k, j, 0], out[k, j, 1] = uv_b[j, 0], uv_b[j, 1]
                continue
            tau = min(max((t - te[k]) / span, 0.0), 1.0)
            f = tau + alpha[k] * tau * (tau - 1.0)
            a = (1.0 - f) * we[k]
            b = f * wn[k]
            inv = 1.0 / (a + b)
            a *= inv
            b *= inv
            s = dip[k] * math.sin(math.pi * f)
            out[k, j, 0] = pp[0] + a * de0 + b * dn0 + s * nrm[k, 0]
            out[k, j, 1] = pp[1] + a * de1 + b * dn1 + s * nrm[k, 1]
    return out


@njit(cache=True)
def points_box(uv, n_sub):
    """Per frame ``i`` the smallest and largest ``(u, v)`` over every passage's first
    ``n_sub`` points ``uv[:, i, :n_sub]`` of ``uv (m, n_frames, nq, 2)``, NaN skipped:
    ``(n_frames, 4)`` as ``u_min, v_min, u_max, v_max``."""
    m, nf = uv.shape[0], uv.shape[1]
    out = np.empty((nf, 4))
    for i in range(nf):
        lo0 = lo1 = np.inf
        hi0 = hi1 = -np.inf
        for k in range(m):
            for j in range(n_sub):
                u, v = uv[k, i, j, 0], uv[k, i, j, 1]
                if not math.isnan(u):
                    lo0, hi0 = min(lo0, u), max(hi0, u)
                if not math.isnan(v):
                    lo1, hi1 = min(lo1, v), max(hi1, v)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = lo0, lo1, hi0, hi1
    return out


@njit(cache=True)
def mean_response(resp, origin_r, origin_c, uv, n_sub):
    """Mean over ``j < n_sub`` of the bilinear samples of ``resp`` at ``uv[k, j]`` for
    every passage ``k`` of ``uv (m, nq, 2)`` (one frame): ``(m,)``.

    ``resp[i, j]`` belongs to pixel ``(origin_r + i, origin_c + j)``; a point outside
    the map takes the map's minimum (as :func:`tracking.motion.sample_response`).
    """
    rows, cols = resp.shape
    low = resp[0, 0]
    for i in range(rows):
        for j in range(cols):
            low = min(low, resp[i, j])
    m = uv.shape[0]
    out = np.empty(m)
    for k in range(m):
        acc = 0.0
        for j in range(n_sub):
            r = uv[k, j, 1] - origin_r
            c = uv[k, j, 0] - origin_c
            if not (r >= 0 and r <= rows - 1 and c >= 0 and c <= cols - 1):
                acc += low
                continue
            r = min(r, rows - 1.000001)
            c = min(c, cols - 1.000001)
            i0, j0 = int(math.floor(r)), int(math.floor(c))
            fr, fc = r - i0, c - j0
            acc += (resp[i0, j0] * (1 - fr) * (1 - fc) + resp[i0 + 1, j0] * fr * (1 - fc)
                    + resp[i0, j0 + 1] * (1 - fr) * fc + resp[i0 + 1, j0 + 1] * fr * fc)
        out[k] = acc / n_sub
    return out
