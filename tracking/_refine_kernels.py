"""Numba kernels of the projected Beer-Lambert sphere model and its fit.

Model of one window (pixels ``(u, v)``)::

    m(u, v) = B(u - u_ref, v - v_ref) * S(rho(u, v); r)
    B(x, y) = c0 + c1 x + c2 y + c3 x^2 + c4 y^2 + c5 x y   (the local background)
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
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

N_PARAMS = 9  # uc, vc, r, c0, c1, c2, c3, c4, c5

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
def sphere_profile(r, sigma, tau, h, n_rho, nodes, weights, out_h, out_dh):
    """Tables of ``H(k h; r)`` and ``dH/dr(k h; r)`` for ``k < n_rho``.

    ``tau`` is the core's optical depth through its centre, ``mu D``; the
    optical depth at ``s`` is ``tau sqrt(1 - s^2 / r^2)`` whatever the
    magnification. ``nodes``/``weights`` are Gauss-Legendre nodes and weights on
    ``[0, pi/2]``. Writes into ``out_h`` and ``out_dh`` (length >= n_rho).
    """
    inv2s2 = 0.5 / (sigma * sigma)
    invs2 = 1.0 / (sigma * sigma)
    cut = 7.0 * sigma
    nq = nodes.shape[0]
    for k in range(n_rho):
        rho = k * h
        acc, dacc = 0.0, 0.0
        for q in range(nq):
            st = math.sin(nodes[q])
            ct = math.cos(nodes[q])
            s = r * st
            d = rho - s
            if abs(d) > cut:
                continue
            kern = s * invs2 * math.exp(-d * d * inv2s2) * i0e(rho * s * invs2)
            e = math.exp(-tau * ct)
            acc += weights[q] * (1.0 - e) * kern * r * ct
            dacc += weights[q] * tau * e * st * st * kern
        out_h[k] = acc
        out_dh[k] = dacc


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


@njit(cache=True)
def model_window(rows, cols, v0, u0, p, sigma, tau, eru, erv, cg, nodes, weights, h,
                 out, tab_h, tab_dh):
    """Evaluate the model (rows, cols) with parameters ``p`` into ``out``."""
    n_rho = min(tab_h.shape[0], int((p[2] + 8.0 * sigma) / h) + 4)
    sphere_profile(p[2], sigma, tau, h, n_rho, nodes, weights, tab_h, tab_dh)
    uref, vref = u0 + 0.5 * (cols - 1), v0 + 0.5 * (rows - 1)
    for i in range(rows):
        for j in range(cols):
            du, dv = u0 + j - p[0], v0 + i - p[1]
            a = du * eru + dv * erv
            q = -du * erv + dv * eru
            rho = math.sqrt(q * q + cg * cg * a * a)
            hv, _ = _interp(tab_h, n_rho, h, rho)
            x, y = u0 + j - uref, v0 + i - vref
            bg = p[3] + p[4] * x + p[5] * y + p[6] * x * x + p[7] * y * y + p[8] * x * y
            out[i, j] = bg * (1.0 - hv)


@njit(cache=True)
def _normal_equations(data, wbase, v0, u0, p, sigma, tau, eru, erv, cg, nodes, weights, h,
                      tab_h, tab_dh, a_mat, g_vec, floor):
    """Build ``J^T W J`` and ``J^T W (data - m)``; return the weighted chi-square."""
    rows, cols = data.shape
    n_rho = min(tab_h.shape[0], int((p[2] + 8.0 * sigma) / h) + 4)
    sphere_profile(p[2], sigma, tau, h, n_rho, nodes, weights, tab_h, tab_dh)
    uref, vref = u0 + 0.5 * (cols - 1), v0 + 0.5 * (rows - 1)
    for a in range(N_PARAMS):
        g_vec[a] = 0.0
        for b in range(N_PARAMS):
            a_mat[a, b] = 0.0
    chi2 = 0.0
    jac = np.empty(N_PARAMS)
    for i in range(rows):
        for j in range(cols):
            x, y = u0 + j - uref, v0 + i - vref
            du, dv = u0 + j - p[0], v0 + i - p[1]
            ar = du * eru + dv * erv
            q = -du * erv + dv * eru
            rho = math.sqrt(q * q + cg * cg * ar * ar)
            hv, dhdrho = _interp(tab_h, n_rho, h, rho)
            dhdr, _ = _interp(tab_dh, n_rho, h, rho)
            s = 1.0 - hv
            bg = p[3] + p[4] * x + p[5] * y + p[6] * x * x + p[7] * y * y + p[8] * x * y
            m = bg * s
            if rho > 1e-9:
                drho_du = (q * (-erv) + cg * cg * ar * eru) / rho
                drho_dv = (q * eru + cg * cg * ar * erv) / rho
            else:
                drho_du, drho_dv = 0.0, 0.0
            jac[0] = bg * dhdrho * drho_du   # d m / d uc = -bg dS/drho * (-drho/du)
            jac[1] = bg * dhdrho * drho_dv
            jac[2] = -bg * dhdr
            jac[3] = s
            jac[4] = s * x
            jac[5] = s * y
            jac[6] = s * x * x
            jac[7] = s * y * y
            jac[8] = s * x * y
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
def fit_one(data, wbase, v0, u0, p, sigma, tau, eru, erv, cg, nodes, weights, h,
            r_min, r_max, max_iter, tab_h, tab_dh, out_err):
    """Levenberg-Marquardt fit of the model to one window; updates ``p`` in place.

    Returns ``(status, reduced chi-square, iterations)``; ``out_err`` gets
    the one-sigma errors of the parameters, scaled by the reduced chi-square.
    """
    rows, cols = data.shape
    a_mat = np.empty((N_PARAMS, N_PARAMS))
    g_vec = np.empty(N_PARAMS)
    a_try = np.empty((N_PARAMS, N_PARAMS))
    g_try = np.empty(N_PARAMS)
    step = np.empty(N_PARAMS)
    trial = np.empty(N_PARAMS)
    floor = 0.02 * abs(p[3]) + 1e-12
    chi2 = _normal_equations(data, wbase, v0, u0, p, sigma, tau, eru, erv, cg, nodes, weights,
                             h, tab_h, tab_dh, a_mat, g_vec, floor)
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
        chi2_try = _normal_equations(data, wbase, v0, u0, trial, sigma, tau, eru, erv, cg, nodes,
                                     weights, h, tab_h, tab_dh, a_try, g_try, floor)
        if chi2_try <= chi2:
            for k in range(N_PARAMS):
                p[k] = trial[k]
            for a in range(N_PARAMS):
                g_vec[a] = g_try[a]
                for b in range(N_PARAMS):
                    a_mat[a, b] = a_try[a, b]
            small = abs(step[0]) < 2e-5 and abs(step[1]) < 2e-5 and abs(step[2]) < 2e-5
            chi2 = chi2_try
            lam = max(lam * 0.2, 1e-7)
            if small:
                status = FIT_OK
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
    if status != FIT_SINGULAR and (p[2] < r_min or p[2] > r_max or p[3] <= 0
                                   or p[0] < u0 - margin or p[0] > u0 + cols - 1 + margin
                                   or p[1] < v0 - margin or p[1] > v0 + rows - 1 + margin):
        status = FIT_OUT_OF_RANGE
    return status, red, it


@njit(cache=True, parallel=True)
def fit_batch(data, wbase, origins, params, sigma, tau, er, cg, nodes, weights, h,
              r_min, r_max, max_iter, n_tab, out_err, out_chi2, out_status, out_iter):
    """Fit every window of a batch in parallel (one window per thread at a time).

    Parameters
    ----------
    data, wbase : ndarray (n, rows, cols)
        Windows of transmission and the base weights (inverse variance up to
        the model factor).
    origins : int64 ndarray (n, 2)
        ``(row0, col0)`` of each window in the frame.
    params : ndarray (n, 9)
        Initial ``uc, vc, r, c0 .. c5``; overwritten by the fit.
    sigma, cg : ndarray (n,)
        Blur [px] and off-axis cosine per window.
    tau : float
        Central optical depth of the core, ``mu D``.
    er : ndarray (n, 2)
        Unit radial direction ``(du, dv)`` from the principal point.
    """
    n = data.shape[0]
    for b in prange(n):
        tab_h = np.empty(n_tab)
        tab_dh = np.empty(n_tab)
        err = np.empty(N_PARAMS)
        p = params[b].copy()
        st, red, it = fit_one(data[b], wbase[b], float(origins[b, 0]), float(origins[b, 1]), p,
                              sigma[b], tau, er[b, 0], er[b, 1], cg[b], nodes, weights, h,
                              r_min, r_max, max_iter, tab_h, tab_dh, err)
        for k in range(N_PARAMS):
            params[b, k] = p[k]
            out_err[b, k] = err[k]
        out_chi2[b] = red
        out_status[b] = st
        out_iter[b] = it
