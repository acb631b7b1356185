"""Numba kernels of the projected Beer-Lambert sphere model and its fit.

Model of one window (pixels ``(u, v)``)::

    m(u, v) = B(u - u_ref, v - v_ref) * S(rho(u, v); r) + c_s
    B(x, y) = c0 + c1 x + c2 y + c3 x^2 + c4 y^2 + c5 x y   (the local background)
    c_s: what the core does not block (scattered X-rays, an offset left by the dark)
    S(rho; r) = 1 - H(rho; r)
    H(rho; r) = int_0^r (1 - exp(-tau sqrt(1 - s^2 / r^2))) K_sigma(rho, s) ds
    K_sigma(rho, s) = s / sigma^2 exp(-(rho - s)^2 / (2 sigma^2)) i0e(rho s / sigma^2)

``H`` is the Gaussian blur (sigma [px]) of the absorbed fraction of a sphere
of apparent radius ``r`` [px] and central optical depth ``tau = mu D`` seen
along its axis (the radial Hankel form of a 2-D Gaussian convolution).
``rho`` is the distance from the shadow's centre ``(uc, vc)`` with the radial
direction (from the principal point) compressed by ``cos(gamma)``: an off-axis
sphere casts an ellipse whose width across the radial direction is ``2 r``.
The integral is taken with ``s = r sin(theta)``, which makes the integrand
smooth, on Gauss-Legendre nodes in ``theta``.

Exposure: the detector integrates intensity while the tracer moves, so a
frame's model is ``B (1 - <H>) + c_s`` with ``<H>`` the mean of ``H`` over
the centre's image path during the exposure, a straight segment
``(uc, vc) + s (sx, sy)``, ``s`` in ``[-1/2, 1/2]``; ``(uc, vc)`` is then the
centre at mid-exposure. Two ways of taking that mean:

* sampled (the reference, and for smears up to ``TABLE_MIN_SMEAR_PX``): one
  sub-position per 0.4 px, each a lookup of ``H`` and its derivatives;
* a table of line integrals (longer smears): in the compressed metric the
  path is a segment of length ``L`` along a unit vector ``e``, so with
  ``alpha, beta`` the pixel's coordinates along and across it,
  ``<H> = (G(alpha + L/2, beta) - G(alpha - L/2, beta)) / L``, where
  ``G(x, beta) = int_0^x H(sqrt(t^2 + beta^2)) dt`` is tabulated once per
  model evaluation (Simpson's rule on a 0.25 px grid; with the integrals of
  ``dH/dr`` and ``dH/dsigma``) and read by bicubic interpolation: two
  lookups per pixel instead of one per 0.4 px of smear. The position
  derivatives are those of the interpolant, so the gradient is exactly that
  of the model evaluated (a fit converges to its chi-square minimum).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

N_PARAMS = 10  # uc, vc, r, c0, c1, c2, c3, c4, c5, offset

#: smears longer than this [px] use the table of line integrals (see the module notes)
TABLE_MIN_SMEAR_PX = 4.0
#: grid step of that table [px]
TABLE_STEP_PX = 0.25

#: status codes of a fit
FIT_OK = 0
FIT_NOT_CONVERGED = 1
FIT_SINGULAR = 2
FIT_OUT_OF_RANGE = 3


@njit(cache=True)
def i0e(x):
    """Exponentially scaled modified Bessel function ``I0(x) exp(-|x|)`` (rel. err < 2e-7)."""
    ax = abs(x)
    if ax < 3.75:
        t = (ax / 3.75) ** 2
        p = 1.0 + t * (3.5156229 + t * (3.0899424 + t * (1.2067492 + t * (
            0.2659732 + t * (0.0360768 + t * 0.0045813)))))
        return p * math.exp(-ax)
    t = 3.75 / ax
    p = 0.39894228 + t * (0.01328592 + t * (0.00225319 + t * (-0.00157565 + t * (
        0.00916281 + t * (-0.02057706 + t * (0.02635537 + t * (-0.01647633 + t * 0.00392377)))))))
    return p / math.sqrt(ax)


@njit(cache=True)
def i1e(x):
    """Exponentially scaled modified Bessel function ``I1(x) exp(-|x|)`` for ``x >= 0``."""
    ax = abs(x)
    if ax < 3.75:
        t = (ax / 3.75) ** 2
        p = ax * (0.5 + t * (0.87890594 + t * (0.51498869 + t * (0.15084934 + t * (
            0.02658733 + t * (0.00301532 + t * 0.00032411))))))
        return p * math.exp(-ax)
    t = 3.75 / ax
    p = 0.39894228 + t * (-0.03988024 + t * (-0.00362018 + t * (0.00163801 + t * (
        -0.01031555 + t * (0.02282967 + t * (-0.02895312 + t * (0.01787654 - t * 0.00420059)))))))
    return p / math.sqrt(ax)


@njit(cache=True, inline="always")
def _i0e_i1e(x):
    """``(i0e(x), i1e(x))`` for ``x >= 0`` with one exponential (or one square root)."""
    if x < 3.75:
        t = (x / 3.75) ** 2
        e = math.exp(-x)
        p0 = 1.0 + t * (3.5156229 + t * (3.0899424 + t * (1.2067492 + t * (
            0.2659732 + t * (0.0360768 + t * 0.0045813)))))
        p1 = x * (0.5 + t * (0.87890594 + t * (0.51498869 + t * (0.15084934 + t * (
            0.02658733 + t * (0.00301532 + t * 0.00032411))))))
        return p0 * e, p1 * e
    t = 3.75 / x
    q = 1.0 / math.sqrt(x)
    p0 = 0.39894228 + t * (0.01328592 + t * (0.00225319 + t * (-0.00157565 + t * (
        0.00916281 + t * (-0.02057706 + t * (0.02635537 + t * (-0.01647633 + t * 0.00392377)))))))
    p1 = 0.39894228 + t * (-0.03988024 + t * (-0.00362018 + t * (0.00163801 + t * (
        -0.01031555 + t * (0.02282967 + t * (-0.02895312 + t * (0.01787654 - t * 0.00420059)))))))
    return p0 * q, p1 * q


@njit(cache=True)
def sphere_profile(r, sigma, tau, h, n_rho, nodes, weights, out_h, out_dh, out_ds):
    """Tables of ``H``, ``dH/dr`` and ``dH/dsigma`` at ``rho = k h`` for ``k < n_rho``.

    ``tau`` is the core's optical depth through its centre, ``mu D``; the
    optical depth at ``s`` is ``tau sqrt(1 - s^2 / r^2)`` whatever the
    magnification. ``nodes``/``weights`` are Gauss-Legendre nodes and weights on
    ``[0, pi/2]``. Writes into ``out_h`` and ``out_dh`` (length >= n_rho).
    """
    inv2s2 = 0.5 / (sigma * sigma)
    invs2 = 1.0 / (sigma * sigma)
    cut = 7.0 * sigma
    nq = nodes.shape[0]
    sn = np.empty(nq)
    cn = np.empty(nq)
    en = np.empty(nq)
    for q in range(nq):
        sn[q] = math.sin(nodes[q])
        cn[q] = math.cos(nodes[q])
        en[q] = math.exp(-tau * cn[q])
    for k in range(n_rho):
        rho = k * h
        acc, dacc, sacc = 0.0, 0.0, 0.0
        for q in range(nq):
            st = sn[q]
            ct = cn[q]
            s = r * st
            d = rho - s
            if abs(d) > cut:
                continue
            x = rho * s * invs2
            b0, b1 = _i0e_i1e(x)
            kern = s * invs2 * math.exp(-d * d * inv2s2) * b0
            e = en[q]
            acc += weights[q] * (1.0 - e) * kern * r * ct
            dacc += weights[q] * tau * e * st * st * kern
            if b0 > 0.0:
                dlog = (-2.0 + d * d * invs2 - 2.0 * x * (b1 / b0 - 1.0)) / sigma
                sacc += weights[q] * (1.0 - e) * kern * dlog * r * ct
        out_h[k] = acc
        out_dh[k] = dacc
        out_ds[k] = sacc


@njit(cache=True, inline="always")
def blur_of_radius(r, bc):
    """Model blur [px] of a core whose shadow has half-width ``r`` [px].

    The focal-spot blur depends on the magnification, hence on the depth
    that ``r`` implies: ``bc = (p cos(gamma) / SDD, D / 2, cos(gamma), SDD,
    focal_spot_sigma / p, detector_blur^2 + 1/12)``.
    """
    tan_a = r * bc[0]
    sin_a = tan_a / math.sqrt(1.0 + tan_a * tan_a)
    w = bc[1] / sin_a * bc[2]
    spot = bc[4] * (bc[3] / w - 1.0)
    return math.sqrt(spot * spot + bc[5])


@njit(cache=True, inline="always")
def _interp(table, n, h, rho):
    """Cubic (Catmull-Rom) interpolation of a table and its derivative at ``rho``."""
    x = rho / h
    k = int(x)
    if k >= n - 2:
        return table[n - 1], 0.0
    f = x - k
    p0 = table[k - 1] if k >= 1 else table[1]  # H is even in rho
    p1, p2, p3 = table[k], table[k + 1], table[k + 2]
    a = -0.5 * p0 + 1.5 * p1 - 1.5 * p2 + 0.5 * p3
    b = p0 - 2.5 * p1 + 2.0 * p2 - 0.5 * p3
    c = -0.5 * p0 + 0.5 * p2
    val = ((a * f + b) * f + c) * f + p1
    der = ((3.0 * a * f + 2.0 * b) * f + c) / h
    return val, der


@njit(cache=True, inline="always")
def n_smear_samples(sx, sy):
    """Sub-positions along the exposure's image path: one per 0.4 px, 1 to 64."""
    return max(1, min(64, int(math.ceil(math.hypot(sx, sy) / 0.4))))


@njit(cache=True, inline="always")
def _profile_at(tab_h, tab_dh, tab_ds, n_rho, h, rho, rho_max):
    """``H``, ``dH/drho``, ``dH/dr``, ``dH/dsigma`` at ``rho`` (beyond ``rho_max``: the
    table's last value and zero derivatives, as the sampled model takes them)."""
    if rho < rho_max:
        hk, dhdrho = _interp(tab_h, n_rho, h, rho)
        dhdr, _ = _interp(tab_dh, n_rho, h, rho)
        dhds, _ = _interp(tab_ds, n_rho, h, rho)
        return hk, dhdrho, dhdr, dhds
    return tab_h[n_rho - 1], 0.0, 0.0, 0.0


@njit(cache=True)
def line_tables(tab_h, tab_dh, tab_ds, n_rho, h, rho_max, hg, ng, g_h, g_r, g_s):
    """Line integrals of the profile along ``x`` at a distance ``beta`` (see module notes).

    For ``x = i hg`` and ``beta = j hg`` (``i, j < ng``) writes
    ``g_h[i, j] = int_0^x H(sqrt(t^2 + beta^2)) dt`` and in ``g_r``, ``g_s`` the
    same integrals of ``dH/dr`` and ``dH/dsigma`` (Simpson's rule per grid step).
    ``(ng - 3) hg`` must reach ``rho_max``.
    """
    c = hg / 6.0
    for j in range(ng):
        b = j * hg
        fh, _, fr, fs = _profile_at(tab_h, tab_dh, tab_ds, n_rho, h, b, rho_max)
        g_h[0, j], g_r[0, j], g_s[0, j] = 0.0, 0.0, 0.0
        for i in range(1, ng):
            tm = (i - 0.5) * hg
            mh, _, mr, ms = _profile_at(tab_h, tab_dh, tab_ds, n_rho, h,
                                        math.sqrt(tm * tm + b * b), rho_max)
            te = i * hg
            eh, _, er_, es = _profile_at(tab_h, tab_dh, tab_ds, n_rho, h,
                                         math.sqrt(te * te + b * b), rho_max)
            g_h[i, j] = g_h[i - 1, j] + c * (fh + 4.0 * mh + eh)
            g_r[i, j] = g_r[i - 1, j] + c * (fr + 4.0 * mr + er_)
            g_s[i, j] = g_s[i - 1, j] + c * (fs + 4.0 * ms + es)
            fh, fr, fs = eh, er_, es


@njit(cache=True, inline="always")
def _cr(f):
    """Catmull-Rom weights of the four neighbours at fraction ``f``, and their derivatives."""
    f2 = f * f
    f3 = f2 * f
    return (-0.5 * f3 + f2 - 0.5 * f, 1.5 * f3 - 2.5 * f2 + 1.0,
            -1.5 * f3 + 2.0 * f2 + 0.5 * f, 0.5 * f3 - 0.5 * f2,
            -1.5 * f2 + 2.0 * f - 0.5, 4.5 * f2 - 5.0 * f,
            -4.5 * f2 + 4.0 * f + 0.5, 1.5 * f2 - f)


@njit(cache=True, inline="always")
def _line_lookup(g_h, g_r, g_s, hg, ng, tail_h, x, b):
    """``G, dG/dx, dG/dbeta, G_r, G_s`` at ``(x, beta)``, ``beta >= 0``.

    ``G`` is odd in ``x`` and even in ``beta``: bicubic (Catmull-Rom) inside the
    grid, linear in ``x`` beyond it; the derivatives are those of the
    interpolant, so the fit's gradient is the gradient of the model it evaluates.
    """
    lim = (ng - 3) * hg
    if b >= lim:
        return x * tail_h, tail_h, 0.0, 0.0, 0.0
    sgn = 1.0
    if x < 0.0:
        sgn = -1.0
        x = -x
    extra = 0.0
    beyond = x >= lim
    if beyond:
        extra = (x - lim) * tail_h
        x = lim * (1.0 - 1e-12)
    fx = x / hg
    kx = int(fx)
    fx -= kx
    fb = b / hg
    kb = int(fb)
    fb -= kb
    x0, x1, x2, x3, dx0, dx1, dx2, dx3 = _cr(fx)
    b0, b1, b2, b3, db0, db1, db2, db3 = _cr(fb)
    j0 = kb - 1 if kb >= 1 else 1           # even in beta: G(x, -hg) = G(x, hg)
    vh, vx, vb, vr, vs = 0.0, 0.0, 0.0, 0.0, 0.0
    for a in range(4):
        ia = kx - 1 + a
        if a == 0:
            wa, da = x0, dx0
        elif a == 1:
            wa, da = x1, dx1
        elif a == 2:
            wa, da = x2, dx2
        else:
            wa, da = x3, dx3
        if ia < 0:                          # odd in x: G(-hg) = -G(hg)
            ia = 1
            wa, da = -wa, -da
        h0, h1, h2, h3 = g_h[ia, j0], g_h[ia, kb], g_h[ia, kb + 1], g_h[ia, kb + 2]
        rb = b0 * h0 + b1 * h1 + b2 * h2 + b3 * h3
        vh += wa * rb
        vx += da * rb
        vb += wa * (db0 * h0 + db1 * h1 + db2 * h2 + db3 * h3)
        vr += wa * (b0 * g_r[ia, j0] + b1 * g_r[ia, kb] + b2 * g_r[ia, kb + 1]
                    + b3 * g_r[ia, kb + 2])
        vs += wa * (b0 * g_s[ia, j0] + b1 * g_s[ia, kb] + b2 * g_s[ia, kb + 1]
                    + b3 * g_s[ia, kb + 2])
    inv = 1.0 / hg
    dgx = tail_h if beyond else vx * inv
    return sgn * (vh + extra), dgx, sgn * vb * inv, sgn * vr, sgn * vs


@njit(cache=True, inline="always")
def _smeared(g_h, g_r, g_s, hg, ng, tail_h, du, dv, eru, erv, cg, e1, e2, ln):
    """Mean of ``H`` over the exposure's path and its derivatives, by the line tables.

    ``(du, dv)`` is the pixel minus the mid-exposure centre; ``(e1, e2)`` and
    ``ln`` the unit direction and length of the path in the compressed metric.
    Returns ``<H>``, ``d<H>/d(du)``, ``d<H>/d(dv)``, ``<dH/dr>``, ``<dH/dsigma>``.
    """
    x1 = cg * (du * eru + dv * erv)
    x2 = -du * erv + dv * eru
    al = x1 * e1 + x2 * e2
    bs = -x1 * e2 + x2 * e1
    b = abs(bs)
    sb = 1.0 if bs >= 0.0 else -1.0
    half = 0.5 * ln
    ga, gxa, gba, gra, gsa = _line_lookup(g_h, g_r, g_s, hg, ng, tail_h, al + half, b)
    gb, gxb, gbb, grb, gsb = _line_lookup(g_h, g_r, g_s, hg, ng, tail_h, al - half, b)
    inv = 1.0 / ln
    d_al = (gxa - gxb) * inv
    d_bs = sb * (gba - gbb) * inv
    dx1 = d_al * e1 - d_bs * e2
    dx2 = d_al * e2 + d_bs * e1
    return ((ga - gb) * inv, dx1 * cg * eru - dx2 * erv, dx1 * cg * erv + dx2 * eru,
            (gra - grb) * inv, (gsa - gsb) * inv)


@njit(cache=True, inline="always")
def _compressed_path(sx, sy, eru, erv, cg):
    """Unit direction ``(e1, e2)`` and length of the smear in the compressed metric."""
    s1 = cg * (sx * eru + sy * erv)
    s2 = -sx * erv + sy * eru
    ln = math.hypot(s1, s2)
    if ln <= 0.0:
        return 1.0, 0.0, 0.0
    return s1 / ln, s2 / ln, ln


@njit(cache=True, inline="always")
def table_size(n_rho, h):
    """Grid points per side of the line tables for a profile table of ``n_rho``."""
    return int((n_rho - 3) * h / TABLE_STEP_PX) + 5


@njit(cache=True, inline="always")
def uses_table(sx, sy, mode):
    """Whether the exposure mean is taken by the line tables (``mode``: 0 by smear
    length, 1 never -- the sampled reference --, 2 always when smeared)."""
    ln = math.hypot(sx, sy)
    if mode == 1 or ln <= 0.0:
        return False
    return mode == 2 or ln > TABLE_MIN_SMEAR_PX


@njit(cache=True)
def model_window(rows, cols, v0, u0, p, bc, tau, eru, erv, cg, nodes, weights, h,
                 out, tab_h, tab_dh, tab_ds, sx=0.0, sy=0.0, mode=0):
    """Evaluate the model (rows, cols) with parameters ``p`` into ``out``.

    ``(sx, sy)`` [px] is the image path of the centre during the exposure
    (centred on ``p[0:2]``): the absorbed fraction is averaged over it,
    sampled or by the line tables (``mode``, see :func:`uses_table`).
    """
    sigma = blur_of_radius(p[2], bc)
    n_rho = min(tab_h.shape[0], int((p[2] + 8.0 * sigma) / h) + 4)
    sphere_profile(p[2], sigma, tau, h, n_rho, nodes, weights, tab_h, tab_dh, tab_ds)
    rho_max = (n_rho - 3) * h
    uref, vref = u0 + 0.5 * (cols - 1), v0 + 0.5 * (rows - 1)
    ns = n_smear_samples(sx, sy)
    table = uses_table(sx, sy, mode)
    ng = table_size(n_rho, h)
    g_h = np.empty((ng, ng)) if table else np.empty((1, 1))
    g_r, g_s = np.empty_like(g_h), np.empty_like(g_h)
    e1, e2, ln = _compressed_path(sx, sy, eru, erv, cg)
    if table:
        line_tables(tab_h, tab_dh, tab_ds, n_rho, h, rho_max, TABLE_STEP_PX, ng, g_h, g_r, g_s)
    for i in range(rows):
        for j in range(cols):
            if table:
                hv, _, _, _, _ = _smeared(g_h, g_r, g_s, TABLE_STEP_PX, ng, tab_h[n_rho - 1],
                                          u0 + j - p[0], v0 + i - p[1], eru, erv, cg, e1, e2,
                                          ln)
                x, y = u0 + j - uref, v0 + i - vref
                bg = p[3] + p[4] * x + p[5] * y + p[6] * x * x + p[7] * y * y + p[8] * x * y
                out[i, j] = bg * (1.0 - hv) + p[9]
                continue
            hv = 0.0
            for kk in range(ns):
                sk = (kk + 0.5) / ns - 0.5
                du, dv = u0 + j - p[0] - sk * sx, v0 + i - p[1] - sk * sy
                a = du * eru + dv * erv
                q = -du * erv + dv * eru
                rho = math.sqrt(q * q + cg * cg * a * a)
                hk, _ = _interp(tab_h, n_rho, h, rho)
                hv += hk
            hv /= ns
            x, y = u0 + j - uref, v0 + i - vref
            bg = p[3] + p[4] * x + p[5] * y + p[6] * x * x + p[7] * y * y + p[8] * x * y
            out[i, j] = bg * (1.0 - hv) + p[9]


@njit(cache=True)
def _far_sums(data, wbase, v0, u0, near, floor, af, bf):
    """Constant sums of the pixels far from the tracer (where the model is the background).

    Fills ``af`` (6, 6) with ``sum w b b^T`` and ``bf`` (6,) with ``sum w b d`` over
    the background basis ``b = (1, x, y, x^2, y^2, x y)``; returns ``sum w d^2``.
    Weights ``w = wbase / max(d, floor)`` depend on the data only, so these sums
    hold for every iteration.
    """
    rows, cols = data.shape
    uref, vref = u0 + 0.5 * (cols - 1), v0 + 0.5 * (rows - 1)
    for a in range(6):
        bf[a] = 0.0
        for c in range(6):
            af[a, c] = 0.0
    cf = 0.0
    jb = np.empty(6)
    for i in range(rows):
        for j in range(cols):
            if near[i, j]:
                continue
            x, y = u0 + j - uref, v0 + i - vref
            jb[0], jb[1], jb[2], jb[3], jb[4], jb[5] = 1.0, x, y, x * x, y * y, x * y
            d = data[i, j]
            w = wbase[i, j] / max(d, floor)
            cf += w * d * d
            for a in range(6):
                bf[a] += w * jb[a] * d
                for c in range(a, 6):
                    af[a, c] += w * jb[a] * jb[c]
    for a in range(6):
        for c in range(a):
            af[a, c] = af[c, a]
    return cf


@njit(cache=True)
def _normal_equations(data, wbase, v0, u0, p, bc, tau, eru, erv, cg, nodes, weights, h,
                      tab_h, tab_dh, tab_ds, a_mat, g_vec, floor, near_i, near_j, af, bf, cf,
                      sx, sy, table, g_h, g_r, g_s):
    """Build ``J^T W J`` and ``J^T W (data - m)``; return the weighted chi-square.

    Only the pixels listed in ``near_i, near_j`` are evaluated; the others
    enter through their constant sums ``af, bf, cf`` (see :func:`_far_sums`).
    ``table``: the exposure mean by the line tables ``g_*`` (filled here), else
    sampled.
    """
    sigma = blur_of_radius(p[2], bc)
    eps = 1e-4 * p[2]
    dsdr = (blur_of_radius(p[2] + eps, bc) - blur_of_radius(p[2] - eps, bc)) / (2.0 * eps)
    rows, cols = data.shape
    n_rho = min(tab_h.shape[0], int((p[2] + 8.0 * sigma) / h) + 4)
    sphere_profile(p[2], sigma, tau, h, n_rho, nodes, weights, tab_h, tab_dh, tab_ds)
    rho_max = (n_rho - 3) * h
    uref, vref = u0 + 0.5 * (cols - 1), v0 + 0.5 * (rows - 1)
    for a in range(N_PARAMS):
        g_vec[a] = 0.0
        for b in range(N_PARAMS):
            a_mat[a, b] = 0.0
    # far pixels: the model is B(x, y) + c_s = b . q with q = (c0 + c_s, c1 .. c5);
    # parameters 3..8 and 9 (c_s, on the constant basis) take their rows from (af, bf)
    q = np.empty(6)
    q[0] = p[3] + p[9]
    for a in range(1, 6):
        q[a] = p[3 + a]
    acc = np.zeros(6)
    chi2 = cf
    for a in range(6):
        for c in range(6):
            acc[a] += af[a, c] * q[c]
        chi2 += -2.0 * q[a] * bf[a] + q[a] * acc[a]
    for a in range(7):
        ba = a if a < 6 else 0
        pa = 3 + a
        g_vec[pa] = bf[ba] - acc[ba]
        for c in range(7):
            bc_ = c if c < 6 else 0
            a_mat[pa, 3 + c] = af[ba, bc_]
    jac = np.empty(N_PARAMS)
    ns = n_smear_samples(sx, sy)
    inv_ns = 1.0 / ns
    ng = min(g_h.shape[0], table_size(n_rho, h))
    e1, e2, ln = _compressed_path(sx, sy, eru, erv, cg)
    if table:
        line_tables(tab_h, tab_dh, tab_ds, n_rho, h, rho_max, TABLE_STEP_PX, ng, g_h, g_r, g_s)
        inv_ns = 1.0    # the table gives the mean itself
    for k in range(near_i.shape[0]):
        i, j = near_i[k], near_j[k]
        x, y = u0 + j - uref, v0 + i - vref
        # the exposure: the absorbed fraction averaged over the centre's image path
        hv, ju, jv, jr = 0.0, 0.0, 0.0, 0.0
        if table:
            hv, ju, jv, mr, ms = _smeared(g_h, g_r, g_s, TABLE_STEP_PX, ng, tab_h[n_rho - 1],
                                          u0 + j - p[0], v0 + i - p[1], eru, erv, cg, e1, e2,
                                          ln)
            jr = mr + ms * dsdr
        else:
            for kk in range(ns):
                sk = (kk + 0.5) / ns - 0.5
                du, dv = u0 + j - p[0] - sk * sx, v0 + i - p[1] - sk * sy
                ar = du * eru + dv * erv
                q = -du * erv + dv * eru
                rho = math.sqrt(q * q + cg * cg * ar * ar)
                if rho < rho_max:
                    hk, dhdrho = _interp(tab_h, n_rho, h, rho)
                    dhdr, _ = _interp(tab_dh, n_rho, h, rho)
                    dhds, _ = _interp(tab_ds, n_rho, h, rho)
                    jr += dhdr + dhds * dsdr      # the blur follows the depth r implies
                    if rho > 1e-9:
                        ju += dhdrho * (q * (-erv) + cg * cg * ar * eru) / rho
                        jv += dhdrho * (q * eru + cg * cg * ar * erv) / rho
                else:
                    hk = tab_h[n_rho - 1]
                hv += hk
        hv *= inv_ns
        s = 1.0 - hv
        bg = p[3] + p[4] * x + p[5] * y + p[6] * x * x + p[7] * y * y + p[8] * x * y
        m = bg * s + p[9]
        jac[0] = bg * ju * inv_ns   # d m / d uc = -bg dS/drho * (-drho/du)
        jac[1] = bg * jv * inv_ns
        jac[2] = -bg * jr * inv_ns
        jac[3] = s
        jac[4] = s * x
        jac[5] = s * y
        jac[6] = s * x * x
        jac[7] = s * y * y
        jac[8] = s * x * y
        jac[9] = 1.0
        w = wbase[i, j] / max(data[i, j], floor)
        res = data[i, j] - m
        chi2 += w * res * res
        for a in range(N_PARAMS):
            wa = w * jac[a]
            g_vec[a] += wa * res
            for b in range(a, N_PARAMS):
                a_mat[a, b] += wa * jac[b]
    for a in range(N_PARAMS):
        for b in range(a):
            a_mat[a, b] = a_mat[b, a]
    return chi2


@njit(cache=True)
def _solve(a_mat, g_vec, lam, out):
    """Solve ``(A + lam diag(A)) x = g`` by Gaussian elimination; False if singular."""
    n = N_PARAMS
    m = np.empty((n, n + 1))
    for i in range(n):
        for j in range(n):
            m[i, j] = a_mat[i, j]
        m[i, i] += lam * a_mat[i, i]
        m[i, n] = g_vec[i]
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if abs(m[piv, c]) < 1e-300:
            return False
        if piv != c:
            for j in range(n + 1):
                m[c, j], m[piv, j] = m[piv, j], m[c, j]
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            for j in range(c, n + 1):
                m[r, j] -= f * m[c, j]
    for i in range(n - 1, -1, -1):
        acc = m[i, n]
        for j in range(i + 1, n):
            acc -= m[i, j] * out[j]
        out[i] = acc / m[i, i]
    return True


@njit(cache=True)
def _invert_diag(a_mat, out_diag):
    """Diagonal of ``A^-1`` (by solving for unit vectors); False if singular."""
    e = np.zeros(N_PARAMS)
    x = np.empty(N_PARAMS)
    for k in range(N_PARAMS):
        for i in range(N_PARAMS):
            e[i] = 0.0
        e[k] = 1.0
        if not _solve(a_mat, e, 0.0, x):
            return False
        out_diag[k] = x[k]
    return True


@njit(cache=True)
def fit_one(data, wbase, v0, u0, p, bc, tau, eru, erv, cg, nodes, weights, h,
            r_min, r_max, max_iter, tab_h, tab_dh, tab_ds, out_err, sx=0.0, sy=0.0, mode=0,
            tol_px=1e-4, wander_px=0.0):
    """Levenberg-Marquardt fit of the model to one window; updates ``p`` in place.

    Returns ``(status, reduced chi-square, iterations)``; ``out_err`` gets
    the one-sigma errors of the parameters, scaled by the reduced chi-square.
    ``mode``: how the exposure mean is taken (:func:`uses_table`). Converged when an
    accepted step moves ``uc, vc, r`` by less than ``tol_px``; stopped as out of range
    once the centre is more than ``wander_px`` from its start (0: never).
    """
    rows, cols = data.shape
    a_mat = np.empty((N_PARAMS, N_PARAMS))
    g_vec = np.empty(N_PARAMS)
    a_try = np.empty((N_PARAMS, N_PARAMS))
    g_try = np.empty(N_PARAMS)
    step = np.empty(N_PARAMS)
    trial = np.empty(N_PARAMS)
    floor = 0.02 * abs(p[3]) + 1e-12
    # pixels that can see the tracer during the fit: within r + 8 sigma (+ margin for the
    # centre's and the radius' moves) of the start, in the compressed metric
    r_near = 1.3 * p[2] + 8.0 * blur_of_radius(0.8 * p[2], bc) + 2.5
    near = np.zeros((rows, cols), np.bool_)
    n_near = 0
    s2 = sx * sx + sy * sy
    for i in range(rows):
        for j in range(cols):
            du, dv = u0 + j - p[0], v0 + i - p[1]
            if s2 > 0.0:   # distance to the exposure's image path
                f = max(-0.5, min(0.5, (du * sx + dv * sy) / s2))
                du, dv = du - f * sx, dv - f * sy
            if du * du + dv * dv < (r_near / cg) ** 2:
                near[i, j] = True
                n_near += 1
    near_i = np.empty(n_near, np.int64)
    near_j = np.empty(n_near, np.int64)
    k = 0
    for i in range(rows):
        for j in range(cols):
            if near[i, j]:
                near_i[k], near_j[k] = i, j
                k += 1
    af = np.empty((6, 6))
    bf = np.empty(6)
    cf = _far_sums(data, wbase, v0, u0, near, floor, af, bf)
    table = uses_table(sx, sy, mode)
    ng = table_size(tab_h.shape[0], h) if table else 1
    g_h = np.empty((ng, ng))
    g_r, g_s = np.empty_like(g_h), np.empty_like(g_h)
    p_start0, p_start1 = p[0], p[1]
    chi2 = _normal_equations(data, wbase, v0, u0, p, bc, tau, eru, erv, cg, nodes, weights,
                             h, tab_h, tab_dh, tab_ds, a_mat, g_vec, floor, near_i, near_j,
                             af, bf, cf, sx, sy, table, g_h, g_r, g_s)
    lam = 1e-3
    status = FIT_NOT_CONVERGED
    it = 0
    for it in range(1, max_iter + 1):
        if not _solve(a_mat, g_vec, lam, step):
            status = FIT_SINGULAR
            break
        for k in range(N_PARAMS):
            trial[k] = p[k] + step[k]
        if trial[2] < 0.3 * r_min:
            trial[2] = 0.3 * r_min
        chi2_try = _normal_equations(data, wbase, v0, u0, trial, bc, tau, eru, erv, cg, nodes,
                                     weights, h, tab_h, tab_dh, tab_ds, a_try, g_try, floor,
                                     near_i, near_j, af, bf, cf, sx, sy, table, g_h, g_r,
                                     g_s)
        if chi2_try <= chi2:
            for k in range(N_PARAMS):
                p[k] = trial[k]
            for a in range(N_PARAMS):
                g_vec[a] = g_try[a]
                for b in range(N_PARAMS):
                    a_mat[a, b] = a_try[a, b]
            small = abs(step[0]) < tol_px and abs(step[1]) < tol_px and abs(step[2]) < tol_px
            chi2 = chi2_try
            lam = max(lam * 0.2, 1e-7)
            if small:
                status = FIT_OK
                break
            if wander_px > 0.0 and math.hypot(p[0] - p_start0, p[1] - p_start1) > wander_px:
                status = FIT_OUT_OF_RANGE    # gone far from the start: it will not come back
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                status = FIT_OK if chi2 < math.inf else FIT_NOT_CONVERGED
                break
    dof = max(rows * cols - N_PARAMS, 1)
    red = chi2 / dof
    diag = np.empty(N_PARAMS)
    if status != FIT_SINGULAR:
        # refresh A at the final parameters (already there) and invert
        if not _invert_diag(a_mat, diag):
            status = FIT_SINGULAR
    if status == FIT_SINGULAR:
        for k in range(N_PARAMS):
            out_err[k] = math.inf
    else:
        for k in range(N_PARAMS):
            out_err[k] = math.sqrt(max(diag[k], 0.0) * max(red, 1e-12))
    margin = 1.0
    moved = math.hypot(p[0] - p_start0, p[1] - p_start1)
    if status != FIT_SINGULAR and (moved > 2.0 or p[2] < r_min or p[2] > r_max or p[3] <= 0
                                   or p[0] < u0 - margin or p[0] > u0 + cols - 1 + margin
                                   or p[1] < v0 - margin or p[1] > v0 + rows - 1 + margin):
        status = FIT_OUT_OF_RANGE
    return status, red, it


@njit(cache=True, parallel=True, nogil=True)
def fit_batch(data, wbase, origins, params, bc, tau, er, cg, nodes, weights, h,
              r_min, r_max, max_iter, n_tab, out_err, out_chi2, out_status, out_iter, smear,
              mode=0, tol_px=1e-4, wander_px=0.0):
    """Fit every window of a batch in parallel (one window per thread at a time).

    Parameters
    ----------
    data, wbase : ndarray (n, rows, cols)
        Windows of transmission and the base weights (inverse variance up to
        the model factor).
    origins : int64 ndarray (n, 2)
        ``(row0, col0)`` of each window in the frame.
    params : ndarray (n, 10)
        Initial ``uc, vc, r, c0 .. c5, c_s``; overwritten by the fit.
    bc : ndarray (n, 6)
        Blur coefficients per window (see :func:`blur_of_radius`).
    cg : ndarray (n,)
        Off-axis cosine per window.
    tau : float
        Central optical depth of the core, ``mu D``.
    er : ndarray (n, 2)
        Unit radial direction ``(du, dv)`` from the principal point.
    smear : ndarray (n, 2)
        Image path ``(du, dv)`` [px] of the centre during each exposure (the
        fitted centre is its middle); zeros for a sharp frame.
    mode : int
        How the exposure mean is taken (:func:`uses_table`; 1 = the sampled
        reference).
    tol_px, wander_px : float
        Convergence tolerance and early-stop distance [px] (see :func:`fit_one`).
    """
    n = data.shape[0]
    for b in prange(n):
        tab_h = np.empty(n_tab)
        tab_dh = np.empty(n_tab)
        tab_ds = np.empty(n_tab)
        err = np.empty(N_PARAMS)
        p = params[b].copy()
        st, red, it = fit_one(data[b], wbase[b], float(origins[b, 0]), float(origins[b, 1]), p,
                              bc[b], tau, er[b, 0], er[b, 1], cg[b], nodes, weights, h,
                              r_min, r_max, max_iter, tab_h, tab_dh, tab_ds, err,
                              smear[b, 0], smear[b, 1], mode, tol_px, wander_px)
        for k in range(N_PARAMS):
            params[b, k] = p[k]
            out_err[b, k] = err[k]
        out_chi2[b] = red
        out_status[b] = st
        out_iter[b] = it
