"""The tracer's motion: exposure smear, solid-body segments from the image path, depth.

Exposure smear
    A detector integrates intensity over the exposure ``T``, during which the
    tracer moves; its shadow is smeared along its image velocity. The smear
    of frame ``i`` is ``v_i T`` with ``v_i`` [px/s] the image velocity from a
    local linear fit to the neighbouring frames (:func:`exposure_smear`);
    the fit then models the shadow averaged over that segment
    (:mod:`tracking._refine_kernels`).

Solid-body segments from the image motion
    A point of the fixed bed turns rigidly about the known axis at the bed's
    rate ``omega``: ``P(t) = (x0, rho cos(phi), rho sin(phi))``,
    ``phi = phi_c + omega (t - t_c)``. Its image path is one of a known
    family of curves, three parameters ``(x0, rho, phi_c)`` per point. Over
    a short window (about 0.25 rad of rotation) every frame's image position
    is fitted with that family (:func:`solid_body_windows`; the apparent size
    enters only as a weak prior, ten times its error); a window is solid-body
    when the image residuals are at the noise level of the track and the
    fitted point lies inside the tumbler. This uses no depth from size: in a
    top view the depth follows from the lateral speed (``dy/dt = -omega z``),
    and a flowing tracer, running down the surface several times faster
    than the bed, fits no point inside the tumbler.

Segments and depth
    Runs of solid-body frames are segments; each segment's ``(x0, rho,
    phi0)`` -- and ``omega`` when it spans at least 1 rad -- is fitted to all
    its image positions (:func:`fit_arc`), the size depth entering with its
    own empirically scaled error. Between two segments (the flowing layer)
    the depth prior is the straight run from the exit point of one to the
    entry point of the next, with an uncertainty growing to the dip below the
    surface seen in the data, combined with the size depth (inverse-variance;
    :func:`layer_depth`).
"""

from __future__ import annotations

import math

import numpy as np

from tumblerlab.errors import TumblerError

from .geometry import Geometry

__all__ = ["local_velocity", "exposure_smear", "solid_body_windows", "solid_body_frames",
           "fit_arc", "layer_depth", "scan_omega", "physical_flags",
           "size_noise_scale", "rattle_variance", "depth_per_px"]


def local_velocity(values, valid, half=2, min_points=3):
    """Derivative per frame of ``values`` (n, k) by a local linear fit over +-``half`` frames.

    NaN where fewer than ``min_points`` valid frames are in the window.
    """
    y = np.asarray(values, float)
    if y.ndim == 1:
        y = y[:, None]
    n = len(y)
    out = np.full(y.shape, np.nan)
    w = np.asarray(valid, bool) & np.all(np.isfinite(y), axis=1)
    yz = np.where(w[:, None], y, 0.0)
    k = np.arange(-half, half + 1, dtype=float)
    wf = w.astype(float)

    def conv(a, kern):   # centred sums over +-half ("same", also for n < 2 half + 1)
        return np.convolve(a, kern[::-1], mode="full")[half:half + n]
    s0, s1, s2 = conv(wf, np.ones_like(k)), conv(wf, k), conv(wf, k * k)
    det = s0 * s2 - s1 * s1
    ok = (s0 >= min_points) & (det > 1e-9)
    for c in range(y.shape[1]):
        y0, y1 = conv(yz[:, c], np.ones_like(k)), conv(yz[:, c], k)
        out[ok, c] = (s0 * y1 - s1 * y0)[ok] / det[ok]
    return out if n else out


def exposure_smear(uv_px, valid, exposure_frames, half=2):
    """Image path (n, 2) [px] of the tracer during each frame's exposure.

    ``exposure_frames`` is the exposure in frame periods; the velocity is the
    local linear fit over +-``half`` frames (0 where unknown).
    """
    vel = local_velocity(uv_px, valid, half)
    return np.nan_to_num(vel * float(exposure_frames))


def _circle(x0, rho, phi):
    return np.stack([np.broadcast_to(x0, phi.shape), rho * np.cos(phi), rho * np.sin(phi)],
                    axis=-1)


def segment_point(seg, t_s):
    """3-D point(s) [m] of a fixed-bed segment (``x0_m, rho_m, phi0_rad, t_ref_s,
    omega_rad_s``) at time(s) ``t_s``: shape ``(..., 3)``."""
    phi = seg["phi0_rad"] + seg["omega_rad_s"] * (np.asarray(t_s, float) - seg["t_ref_s"])
    return _circle(seg["x0_m"], seg["rho_m"], phi)


def project_jacobian(geometry: Geometry, points_m):
    """Cone-beam projection and its derivative: ``uv`` (..., 2), ``w`` (...) and
    ``d(u, v, w) / dP`` (..., 3, 3) [px/m, px/m, 1].

    ``u = u0 + F (d . e_u) / (p w)``, ``w = d . b`` with ``d = P - S`` (``F`` the
    source-to-detector distance, ``p`` the pixel size), so
    ``du/dP = F / (p w) (e_u - (d . e_u) / w b)``, and likewise ``v``.
    """
    g = geometry
    e_u, e_v, b = g.basis
    d = np.asarray(points_m, float) - g.source_position_m
    w = d @ b
    k = g.source_to_detector_m / (w * g.pixel_size_m)
    du, dv = d @ e_u, d @ e_v
    pp = g.principal_point
    uv = np.stack([pp[0] + du * k, pp[1] + dv * k], axis=-1)
    jac = np.empty(d.shape[:-1] + (3, 3))
    jac[..., 0, :] = k[..., None] * (e_u - (du / w)[..., None] * b)
    jac[..., 1, :] = k[..., None] * (e_v - (dv / w)[..., None] * b)
    jac[..., 2, :] = b
    return uv, w, jac


def arc_jacobian(geometry: Geometry, x0_m, rho_m, phi_rad):
    """Projection of the arc points ``(x0, rho cos(phi), rho sin(phi))`` and the derivative
    of ``(u, v, w)`` with respect to ``(x0, rho, phi)``: ``uv``, ``w``, ``jac (..., 3, 3)``
    (a rate ``omega`` enters as ``dt`` times the ``phi`` column)."""
    phi = np.asarray(phi_rad, float)
    c, s = np.cos(phi), np.sin(phi)
    uv, w, jp = project_jacobian(geometry, _circle(x0_m, rho_m, phi))
    jac = np.empty_like(jp)
    jac[..., 0] = jp[..., 0]
    jac[..., 1] = jp[..., 1] * c[..., None] + jp[..., 2] * s[..., None]
    jac[..., 2] = np.asarray(rho_m, float)[..., None] * (
        -jp[..., 1] * s[..., None] + jp[..., 2] * c[..., None])
    return uv, w, jac


def solid_body_windows(geometry: Geometry, t_s, uv_px, sigma_uv_px, depth_prior_m,
                       sigma_prior_m, valid, omega_rad_s, window_frames, *, iterations=10,
                       max_missing=None, analytic=True):
    """Fit every window of ``window_frames`` frames with a rigid rotation about the axis.

    Parameters
    ----------
    t_s : ndarray (n,)
    uv_px, sigma_uv_px : ndarray (n, 2)
    depth_prior_m, sigma_prior_m : ndarray (n,)
        A weak prior on the depth (e.g. from size, its error inflated).
    valid : ndarray of bool (n,)
    omega_rad_s : float
        Rate of the rotation tried.
    window_frames : int
    max_missing : int, optional
        Invalid frames a window may hold (default a quarter), never its first
        or last.
    analytic : bool
        Levenberg-Marquardt steps with the analytic Jacobian (:func:`arc_jacobian`);
        ``False`` takes forward differences (the reference, four projections a step).

    Returns
    -------
    starts : ndarray of int (m,)
        First frame of each fitted window (all its frames valid).
    red_chi2 : ndarray (m,)
        Reduced chi-square of the image residuals.
    points : ndarray (m, 3)
        Fitted position at the window's centre time [m].
    """
    g = geometry
    t = np.asarray(t_s, float)
    uv = np.asarray(uv_px, float)
    su = np.maximum(np.asarray(sigma_uv_px, float), 1e-3)
    wp = np.asarray(depth_prior_m, float)
    sw = np.maximum(np.asarray(sigma_prior_m, float), 1e-6)
    valid = np.asarray(valid, bool) & np.all(np.isfinite(uv), axis=1) & np.isfinite(wp)
    n, L = len(t), int(window_frames)
    if max_missing is None:
        max_missing = L // 4
    if n < L or L < 3:
        return np.zeros(0, int), np.zeros(0), np.zeros((0, 3))
    # a window may miss a quarter of its frames (lost ones), not its first or last
    cs = np.concatenate([[0], np.cumsum(~valid)])
    missing = cs[L:] - cs[:-L]
    starts = np.flatnonzero((missing <= max_missing) & valid[:n - L + 1] & valid[L - 1:])
    if len(starts) == 0:
        return starts, np.zeros(0), np.zeros((0, 3))
    idx = starts[:, None] + np.arange(L)[None, :]            # (m, L)
    V = valid[idx].astype(float)
    nv = V.sum(axis=1)
    tc = np.sum(t[idx] * V, axis=1) / nv
    dt = t[idx] - tc[:, None]
    U = np.nan_to_num(uv[idx])
    S, W, SW = su[idx], np.nan_to_num(wp[idx]), sw[idx]
    m = len(starts)
    om = float(omega_rad_s)
    # start: the depth along the centre ray whose rigid rotation best matches the image velocity
    uvc = np.sum(U * V[:, :, None], axis=1) / nv[:, None]
    vel = (np.sum((V * dt)[:, :, None] * (U - uvc[:, None, :]), axis=1)
           / np.sum(V * dt ** 2, axis=1)[:, None])
    depths = np.linspace(g.source_to_axis_m - g.tumbler_radius_m,
                         g.source_to_axis_m + g.tumbler_radius_m, 29)
    h = 1e-3
    # every depth of the grid at once (axis 0), the first of equal costs kept
    P = g.deproject(np.broadcast_to(uvc, (len(depths), m, 2)),
                    np.broadcast_to(depths[:, None], (len(depths), m)))
    dP = np.zeros_like(P)
    dP[..., 1], dP[..., 2] = -om * P[..., 2], om * P[..., 1]
    up, _ = g.project(P + h * dP)
    um, _ = g.project(P - h * dP)
    vpred = (up - um) / (2 * h)
    cost = np.sum(((vpred - vel[None]) * np.sqrt(L)) ** 2
                  / np.mean(S, axis=1)[None] ** 2, axis=2)
    wprior = np.sum(W * V, axis=1) / nv
    cost += ((depths[:, None] - wprior[None]) / np.mean(SW, axis=1)[None]) ** 2
    cost = np.where(np.isnan(cost), np.inf, cost)
    Pb = P[np.argmin(cost, axis=0), np.arange(m)]
    p_init = np.column_stack([Pb[:, 0], np.hypot(Pb[:, 1], Pb[:, 2]),
                              np.arctan2(Pb[:, 2], Pb[:, 1])])
    p_init[~np.isfinite(cost).any(axis=0)] = 0.0

    def resid(p):
        pts = _circle(p[:, None, 0], p[:, None, 1], p[:, None, 2] + om * dt)
        uvm, wm = g.project(pts)
        r_img = ((uvm - U) / S * V[:, :, None]).reshape(m, 2 * L)
        r_w = (wm - W) / SW * V
        return np.concatenate([r_img, r_w], axis=1)

    def jacobian(p):
        _, _, jac = arc_jacobian(g, p[:, None, 0], p[:, None, 1], p[:, None, 2] + om * dt)
        j_img = (jac[:, :, :2, :] / S[:, :, :, None] * V[:, :, None, None]).reshape(m, 2 * L, 3)
        j_w = jac[:, :, 2, :] / SW[:, :, None] * V[:, :, None]
        return np.concatenate([j_img, j_w], axis=1)

    p = p_init.copy()
    lam = np.full(m, 1e-3)
    r = resid(p)
    cost = np.sum(r * r, axis=1)
    steps = np.array([1e-5, 1e-5, 1e-5])
    for _ in range(iterations):
        if analytic:
            J = jacobian(p)
        else:
            J = np.empty((m, r.shape[1], 3))
            for k in range(3):
                dp = np.zeros(3)
                dp[k] = steps[k]
                J[:, :, k] = (resid(p + dp) - r) / steps[k]
        A = np.einsum("mik,mil->mkl", J, J)
        gvec = -np.einsum("mik,mi->mk", J, r)
        A_d = A + lam[:, None, None] * np.eye(3) * np.maximum(np.diagonal(A, axis1=1, axis2=2),
                                                                1e-12)[:, :, None]
        try:
            step = np.linalg.solve(A_d, gvec[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        p_try = p + step
        r_try = resid(p_try)
        c_try = np.sum(r_try * r_try, axis=1)
        ok = c_try < cost
        p[ok], r[ok], cost[ok] = p_try[ok], r_try[ok], c_try[ok]
        lam = np.where(ok, lam * 0.3, lam * 10)
    red = np.sum(r[:, :2 * L] ** 2, axis=1) / np.maximum(2 * nv - 3, 1)
    pts = _circle(p[:, 0], np.abs(p[:, 1]), p[:, 2])
    return starts, red, pts


def _below_surface(geometry, pts, margin_m=3e-3):
    """Points (m, 3) below the steepest free surface the fill allows (all when the case
    gives no fill fraction): the fixed bed lies under the surface, so a rigid point above
    it is the flowing layer's motion fitted by a point mirrored through the axis."""
    from tumblerlab.sphere import fill_level_z

    fill = geometry.case.get("fill_fraction")
    if not fill:
        return np.ones(len(pts), bool)
    h = fill_level_z(float(fill), geometry.tumbler_radius_m)
    limit = h + np.abs(pts[:, 1]) * math.tan(math.radians(50)) + margin_m
    return pts[:, 2] < limit


def _consistent_windows(t, starts, pts, good, L, omega, jump_m):
    """Windows whose fitted point, turned to the next (or previous) window's time, lands
    within ``jump_m`` of that window's point.

    A short window fits some rigid rotation almost anywhere -- a flowing tracer running
    against the bed's direction fits the point mirrored below the axis -- but the points of
    consecutive windows of one rigid segment are one point turning; a window straddling
    the bed and the layer is not. The distance is taken across the axis (``y, z``).
    """
    n = len(starts)
    ok = np.zeros(n, bool)
    if n == 0:
        return ok
    tc = np.array([t[s:s + L].mean() for s in starts])
    idx = np.flatnonzero(good)
    for a, b in zip(idx[:-1], idx[1:]):
        if starts[b] - starts[a] > 2:
            continue
        phi = omega * (tc[b] - tc[a])
        c, s_ = math.cos(phi), math.sin(phi)
        p = pts[a]
        q = np.array([p[0], c * p[1] - s_ * p[2], s_ * p[1] + c * p[2]])
        # across the axis only: along it a side view's depth is the size's, noisy
        if np.linalg.norm(q[1:] - pts[b, 1:]) < jump_m:
            ok[a] = ok[b] = True
    return ok


def solid_body_frames(geometry: Geometry, t_s, uv_px, sigma_uv_px, depth_prior_m,
                      sigma_prior_m, valid, omega_rad_s, *, window_rad=0.25, chi2_factor=10.0,
                      floor_px=0.2, window_frames=None, jump_m=None, analytic=True):
    """Frames in solid-body motion, from the image path alone (see module notes).

    A window counts when its image residuals are within ``chi2_factor`` of the
    track's median, its point lies inside the tumbler and below the steepest free
    surface (:func:`_below_surface`), and it agrees with a
    neighbouring window's point turned to that window's time within ``jump_m``
    (default a tenth of the radius; :func:`_consistent_windows`).

    Returns
    -------
    solid : ndarray of bool (n,)
    info : dict
        ``window_frames``, ``chi2_reference`` (median reduced chi-square of the
        windows inside the tumbler: the track's noise level in units of its
        errors), ``n_windows``, ``fraction`` (of valid frames that are solid).
    """
    t = np.asarray(t_s, float)
    n = len(t)
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    L = int(min(60, max(5, round(window_rad / max(abs(omega_rad_s) * dt, 1e-9))))) \
        if window_frames is None else int(window_frames)
    # a floor on the image errors: a textured bed moves fits by a few tenths of a pixel
    s_uv = np.hypot(np.asarray(sigma_uv_px, float), floor_px)
    starts, red, pts = solid_body_windows(geometry, t, uv_px, s_uv, depth_prior_m,
                                          sigma_prior_m, valid, omega_rad_s, L,
                                          analytic=analytic)
    solid = np.zeros(n, bool)
    info = dict(window_frames=L, n_windows=int(len(starts)), chi2_reference=math.nan,
                fraction=0.0)
    if len(starts) == 0:
        return solid, info
    r_max = geometry.tumbler_radius_m - 0.5 * geometry.tracer_diameter_m
    inside = np.linalg.norm(pts, axis=1) < r_max + 2e-3
    inside &= _below_surface(geometry, pts)
    if not inside.any():
        return solid, info
    ref = float(max(np.median(red[inside]), 1.0))
    good = inside & (red < chi2_factor * ref)
    if jump_m is None:
        jump_m = 0.1 * geometry.tumbler_radius_m
    good &= _consistent_windows(t, starts, pts, good, L, omega_rad_s, jump_m)
    for s in starts[good]:
        solid[s:s + L] = True
    solid &= np.asarray(valid, bool)
    info.update(chi2_reference=ref,
                fraction=float(solid.sum() / max(np.asarray(valid, bool).sum(), 1)))
    return solid, info


def scan_omega(geometry, t_s, uv_px, sigma_uv_px, depth_prior_m, sigma_prior_m, valid,
               candidates_rad_s, max_frames=1500, window_s=0.8, analytic=True):
    """Fraction of frames in solid-body motion for each candidate rate (first frames only).

    Every candidate is tried on windows of the same duration ``window_s`` (a
    short window fits any rate; over 0.8 s the path's curvature tells).

    Returns
    -------
    ndarray (len(candidates),)
    """
    sl = slice(0, min(len(t_s), max_frames))
    dt = float(np.median(np.diff(np.asarray(t_s)[sl]))) if len(t_s) > 1 else 1.0
    L = int(min(60, max(5, round(window_s / dt))))
    out = []
    for om in candidates_rad_s:
        solid, info = solid_body_frames(geometry, np.asarray(t_s)[sl], np.asarray(uv_px)[sl],
                                        np.asarray(sigma_uv_px)[sl],
                                        np.asarray(depth_prior_m)[sl],
                                        np.asarray(sigma_prior_m)[sl], np.asarray(valid)[sl],
                                        om, window_frames=L, analytic=analytic)
        out.append(info["fraction"])
    return np.asarray(out)


def fit_arc(geometry: Geometry, t, uv, s_uv, w, s_w, omega, fit_omega=False, *,
            analytic=True):
    """Fit one segment's rigid rotation ``(x0, rho, phi0[, omega])`` to its image path.

    The image residuals are weighted by ``s_uv`` raised to their own scatter
    (the bed creeps, the tracer rattles); ``w, s_w`` enter as a prior on the
    depth. Returns a dict (``x0_m, rho_m, phi0_rad, t_ref_s, omega_rad_s,
    omega_err_rad_s, rms_uv_px, reduced_chi2, depth_fit, sigma_depth_fit,
    points``) or ``None`` when the fit is singular. ``analytic`` gives the
    least-squares fit and the depth errors the analytic Jacobian
    (:func:`arc_jacobian`); ``False`` is the reference (finite differences).

    The fitted depth's error has two parts. ``sigma_depth_cov``: the fitted
    rotation's, from the frames' own residuals (the sandwich covariance
    ``H (sum_t g_t g_t^T) H n / (n - p)``, ``g_t`` a frame's score, ``H`` the
    inverse normal matrix): the residuals' scatter differs from frame to frame
    (the smear, the bed's thickness along the ray), which the model
    covariance, scaled by the mean scatter, does not follow. ``sigma_depth_dev``:
    the residuals' excess over the frames' own errors ``s_uv``, taken as a 3-D
    deviation of the tracer from the circle (a rattle, a creep), as large along
    the depth as across it. That excess also holds measurement noise the fit's
    own errors miss (a textured bed), so ``sigma_depth_fit`` (both in
    quadrature) is an upper bound; :func:`tracking.correct.solid_body_depth`
    keeps only the part of the excess that :func:`rattle_variance` attributes to
    the tracer's motion.
    """
    from scipy.optimize import least_squares

    g = geometry
    t = np.asarray(t, float)
    t_ref = float(t[0])
    nf = len(t)
    tc = float(np.mean(t))
    # start from the windows' depth-by-velocity: the depth whose rotation matches the path
    _, _, pts = solid_body_windows(g, t, uv, s_uv, w, s_w * 10, np.ones(nf, bool), omega,
                                   min(nf, max(5, nf)), analytic=analytic)
    if len(pts) == 0:
        return None
    p_c = pts[0]
    rho0 = float(np.hypot(p_c[1], p_c[2]))
    phi0 = float(np.arctan2(p_c[2], p_c[1]) - omega * (tc - t_ref))
    p0 = [float(p_c[0]), rho0, phi0] + ([float(omega)] if fit_omega else [])

    def model(p):
        om = p[3] if fit_omega else omega
        return _circle(p[0], p[1], p[2] + om * (t - t_ref))

    def resid(p, s_img):
        uvp, wp = g.project(model(p))
        return np.concatenate([((uvp - uv) / s_img).ravel(), (wp - w) / s_w])

    def param_jac(p):
        """d(u, v, w) / d(x0, rho, phi0[, omega]), (nf, 3, n_p)."""
        om = p[3] if fit_omega else omega
        _, _, jac = arc_jacobian(g, p[0], p[1], p[2] + om * (t - t_ref))
        if fit_omega:
            jac = np.concatenate([jac, jac[..., 2:3] * (t - t_ref)[:, None, None]], axis=2)
        return jac

    def jac_resid(p, s_img):
        jac = param_jac(p)
        return np.concatenate([(jac[:, :2, :] / s_img[:, :, None]).reshape(2 * nf, -1),
                               jac[:, 2, :] / s_w[:, None]])

    s_eff = np.maximum(s_uv, 1e-3)
    jac_opt = jac_resid if analytic else "2-point"
    sol = least_squares(resid, p0, jac=jac_opt, args=(s_eff,), method="lm")
    rms = np.sqrt(np.mean(((resid(sol.x, s_eff)[:2 * nf]).reshape(-1, 2) * s_eff) ** 2, axis=0))
    s_eff = np.maximum(s_eff, rms[None, :])
    sol = least_squares(resid, sol.x, jac=jac_opt, args=(s_eff,), method="lm")
    r = resid(sol.x, s_eff)
    dof = max(len(r) - len(sol.x), 1)
    red = float(np.sum(r ** 2) / dof)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * max(red, 1.0)
    except np.linalg.LinAlgError:
        return None
    pts = model(sol.x)
    uvp, wp = g.project(pts)
    if analytic:
        jw = param_jac(sol.x)[:, 2, :]
    else:
        jw = np.empty((nf, len(sol.x)))
        for k in range(len(sol.x)):
            dp = np.zeros(len(sol.x))
            dp[k] = 1e-6 * max(abs(sol.x[k]), 1e-3)
            _, w1 = g.project(model(sol.x + dp))
            _, w2 = g.project(model(sol.x - dp))
            jw[:, k] = (w1 - w2) / (2 * dp[k])
    s_wfit = _sandwich_sigma(sol.jac, r, nf, jw)
    # creep and rattle about the circle are seen laterally; taken as large along the depth
    # (an upper bound: a textured bed's measurement noise beyond the fit's own errors
    # counts here too; see rattle_variance)
    lateral_px = np.sqrt(np.maximum(np.mean((uvp - uv) ** 2) - np.mean(s_uv ** 2), 0.0))
    s_dev = lateral_px * depth_per_px(g, wp)
    out = dict(x0_m=float(sol.x[0]), rho_m=float(abs(sol.x[1])), phi0_rad=float(sol.x[2]),
               t_ref_s=t_ref, rms_uv_px=float(np.sqrt(np.mean((uvp - uv) ** 2))),
               reduced_chi2=red, depth_fit=wp, sigma_depth_fit=np.sqrt(s_wfit ** 2 + s_dev ** 2),
               points=pts, image_residual_px=uvp - uv,
               sigma_depth_cov=s_wfit, sigma_depth_dev=s_dev,
               omega_rad_s=float(sol.x[3]) if fit_omega else float(omega),
               omega_err_rad_s=float(math.sqrt(cov[3, 3])) if fit_omega else math.nan)
    return out


def depth_per_px(geometry: Geometry, depth_m):
    """Size [m] in the object, at ``depth_m`` from the source, of one detector pixel."""
    return geometry.pixel_size_m * np.asarray(depth_m, float) / geometry.source_to_detector_m


def _sandwich_sigma(jac, resid, nf, jw):
    """Per-frame error of a fitted quantity with gradient ``jw`` (nf, p) from the
    sandwich covariance of a fit whose weighted residuals ``resid`` are ``nf`` frames'
    two image rows (frame-major) followed by ``nf`` prior rows, ``jac`` their Jacobian."""
    p = jac.shape[1]
    score = (jac[:2 * nf] * resid[:2 * nf, None]).reshape(nf, 2, p).sum(axis=1) \
        + jac[2 * nf:] * resid[2 * nf:, None]
    try:
        h = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return np.full(len(jw), np.inf)
    cov = h @ (score.T @ score) @ h * (nf / max(nf - p, 1))
    return np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", jw, cov, jw), 0))


def rattle_variance(resid_px, sigma_px, *, k_se=2.0, min_samples=20):
    """The part of the residuals' variance about rigid rotations that is not noise.

    Each residual ``r`` about a segment's fitted rotation holds measurement noise,
    which scales with that frame's own fit error ``s`` (Poisson noise and a textured
    bed's misfit both enter it, through the image fit's reduced chi-square; the fit's
    error understates it by a factor ``a`` on a textured bed), and the tracer's own
    deviation from the circle (a rattle, a creep), which does not:
    ``E[r^2] = a^2 s^2 + b^2``. ``b^2`` is fitted by least squares over every frame and
    both image axes (heteroscedasticity-consistent errors) and taken at its upper
    bound, ``b^2 + k_se`` standard errors, clipped to ``[0, excess]`` (the mean of
    ``r^2 - s^2``): where the frames' own errors vary too little to tell the two apart,
    the whole excess counts as motion (the conservative reading).

    Parameters
    ----------
    resid_px, sigma_px : ndarray (m, 2)
        Residuals and the frames' own errors, pooled over the segments.

    Returns
    -------
    b2_px2 : float
        Upper bound of the deviation's variance per image axis [px^2].
    info : dict
        ``noise_scale`` (``a``, NaN when not fitted), ``b2_px2`` and ``b2_err_px2`` (the
        fit), ``excess_px2``, ``samples``.
    """
    y = np.asarray(resid_px, float).ravel() ** 2
    x = np.asarray(sigma_px, float).ravel() ** 2
    ok = np.isfinite(y) & np.isfinite(x)
    y, x = y[ok], x[ok]
    excess = max(float(np.mean(y - x)), 0.0) if y.size else 0.0
    info = dict(noise_scale=math.nan, b2_px2=math.nan, b2_err_px2=math.nan,
                excess_px2=excess, samples=int(y.size))
    if y.size < min_samples or np.ptp(x) <= 0:
        return excess, info
    X = np.column_stack([x, np.ones_like(x)])
    try:
        h = np.linalg.inv(X.T @ X)
    except np.linalg.LinAlgError:
        return excess, info
    c = h @ (X.T @ y)
    e = y - X @ c
    cov = h @ ((X * e[:, None] ** 2).T @ X) @ h
    info.update(noise_scale=math.sqrt(max(c[0], 0.0)), b2_px2=float(c[1]),
                b2_err_px2=float(math.sqrt(max(cov[1, 1], 0.0))))
    if c[0] < 1.0:          # noise below the fit's own errors: no split, all excess
        return excess, info
    return min(max(float(c[1]) + k_se * info["b2_err_px2"], 0.0), excess), info


def layer_depth(geometry: Geometry, t_s, uv_px, w_size, s_size, segment, seg_points, *,
                max_chord_offset_m=8e-3):
    """Depth through the flowing layer: entry/exit of the fixed bed and the apparent size.

    Between two segments the prior is the straight run (uniform in time)
    from the last point of one to the first point of the next, along each
    frame's measured ray; its uncertainty ``c sin(pi f)`` (``f`` the fraction
    of the run) is the dip below that chord, ``c`` measured from the size
    depths' scatter about it beyond their own errors (at least 1 mm). The
    result is the inverse-variance mean with the size depth.

    Parameters
    ----------
    segment : ndarray of int (n,)
        Segment index per frame, -1 outside.
    seg_points : dict of int to (first_point (3,), last_point (3,), first, last)
    max_chord_offset_m : float
        A run whose measured rays pass farther than this from the chord is not
        one passage of the layer and keeps the size depth.

    Returns
    -------
    depth_m, sigma_depth_m : ndarray (n,)
        Where a frame lies between two segments; NaN elsewhere.
    info : dict
        ``dip_scale_m`` (``c``) and ``n_runs``.
    """
    g = geometry
    n = len(t_s)
    t = np.asarray(t_s, float)
    dep, sig = np.full(n, np.nan), np.full(n, np.nan)
    ids = sorted(seg_points)
    runs = []
    for a, b in zip(ids[:-1], ids[1:]):
        pa, la = seg_points[a][1], seg_points[a][3]
        pb, fb = seg_points[b][0], seg_points[b][2]
        if fb - la < 2:
            continue
        runs.append((la, fb, pa, pb))
    interp = np.full(n, np.nan)
    frac = np.full(n, np.nan)
    dev = np.zeros(n)
    n_used = 0
    for la, fb, pa, pb in runs:
        sl = slice(la + 1, fb)
        f = (t[sl] - t[la]) / (t[fb] - t[la])
        pts = pa + f[:, None] * (pb - pa)
        uv_line, w_line = g.project(pts)
        # how far the measured ray passes from the chord [m]: a run that is not one
        # passage of the layer (a lost stretch of bed, a stop) leaves it far behind
        d = np.hypot(*(np.asarray(uv_px)[sl] - uv_line).T) * g.pixel_size_m * w_line \
            / g.source_to_detector_m
        if np.nanmax(d, initial=0.0) > max_chord_offset_m:
            continue
        n_used += 1
        interp[sl] = w_line
        frac[sl] = f
        dev[sl] = np.nan_to_num(d)
    have = np.isfinite(interp) & np.isfinite(w_size) & np.isfinite(uv_px[:, 0])
    shape = np.sin(np.pi * np.nan_to_num(frac))
    c2 = 1e-6
    if have.sum() >= 3:
        ex = (w_size[have] - interp[have]) ** 2 - s_size[have] ** 2
        c2 = max(float(np.sum(ex) / max(np.sum(shape[have] ** 2), 1e-9)), 1e-6)
    c = math.sqrt(c2)
    # a deviation seen across the beam is taken as large along it
    s_int = np.sqrt((c * shape) ** 2 + dev ** 2 + (0.3e-3) ** 2)
    use = np.isfinite(interp)
    wi = 1.0 / s_int[use] ** 2
    ws = np.where(np.isfinite(w_size[use]), 1.0 / np.maximum(s_size[use], 1e-6) ** 2, 0.0)
    dep[use] = (wi * interp[use] + ws * np.nan_to_num(w_size[use])) / (wi + ws)
    # the weights are the fixed bed's size errors; in the layer the size is noisier (the
    # smear): the error of that weighted mean with the layer's own size noise
    k_size, n_d2 = size_noise_scale(w_size, s_size, use)
    sig[use] = np.sqrt(wi + k_size ** 2 * ws) / (wi + ws)
    return dep, sig, dict(dip_scale_m=c, n_runs=n_used, layer_size_noise_scale=k_size,
                          layer_size_noise_samples=n_d2)


def size_noise_scale(w_size, s_size, sel, *, min_samples=10):
    """Scale of the size depths' errors over ``sel``, from their frame-to-frame scatter.

    Over three consecutive selected frames the true depth is close to a straight
    line in time (its curvature over two frame periods is a fraction of a mm,
    the size depth's noise tens of mm), so the second difference
    ``w[i-1] - 2 w[i] + w[i+1]`` is noise of variance
    ``s[i-1]^2 + 4 s[i]^2 + s[i+1]^2``. Returns ``(k, n)``: the RMS of the
    normalised second differences (at least 1; 1 with fewer than
    ``min_samples`` of them) and their count.
    """
    w = np.asarray(w_size, float)
    s = np.asarray(s_size, float)
    ok = np.asarray(sel, bool) & np.isfinite(w) & np.isfinite(s)
    trip = ok[:-2] & ok[1:-1] & ok[2:]
    i = np.flatnonzero(trip) + 1
    if len(i) < min_samples:
        return 1.0, int(len(i))
    d2 = w[i - 1] - 2 * w[i] + w[i + 1]
    var = s[i - 1] ** 2 + 4 * s[i] ** 2 + s[i + 1] ** 2
    return float(max(1.0, math.sqrt(np.mean(d2 ** 2 / var)))), int(len(i))


def physical_flags(geometry: Geometry, t_s, positions_m, sigmas_m, fixed_bed, *,
                   fill_fraction=None, max_speed_m_s=1.5):
    """Samples that break the physics: outside the tumbler, above the surface, too fast.

    Returns
    -------
    bad : ndarray of bool (n,)
        Above the free surface in the fixed bed, or too fast (low confidence).
    counts : dict
        ``outside``, ``above_surface``, ``too_fast``.
    outside : ndarray of bool (n,)
        Farther from the centre than the tracer can be, beyond its errors
        (to be rejected).
    """
    from tumblerlab.sphere import fill_level_z

    p = np.asarray(positions_m, float)
    s = np.nan_to_num(np.asarray(sigmas_m, float))
    ok = np.all(np.isfinite(p), axis=1)
    r_max = geometry.tumbler_radius_m - 0.5 * geometry.tracer_diameter_m
    radius = np.linalg.norm(np.where(ok[:, None], p, 0.0), axis=1)
    outside = ok & (radius > r_max + 2 * np.linalg.norm(s, axis=1) + 0.5e-3)
    above = np.zeros(len(p), bool)
    fill = geometry.case.get("fill_fraction") if fill_fraction is None else fill_fraction
    if fill:
        h = fill_level_z(float(fill), geometry.tumbler_radius_m)
        # the free surface rises towards +y by at most ~50 degrees
        limit = h + np.abs(np.nan_to_num(p[:, 1])) * math.tan(math.radians(50)) + 3 * s[:, 2] + 3e-3
        above = ok & np.asarray(fixed_bed, bool) & (p[:, 2] > limit)
    t = np.asarray(t_s, float)
    fast = np.zeros(len(p), bool)
    idx = np.flatnonzero(ok)
    if len(idx) >= 3:
        d = np.linalg.norm(np.diff(p[idx], axis=0), axis=1) / np.maximum(np.diff(t[idx]), 1e-12)
        jump = d > max_speed_m_s
        # a lone outlier breaks both its links: flag the sample that is off its neighbours
        both = np.zeros(len(idx), bool)
        both[1:-1] = jump[:-1] & jump[1:]
        fast[idx[both]] = True
        lone = jump & ~both[:-1] & ~both[1:]
        fast[idx[:-1][lone]] = True
    bad = (above | fast) & ~outside
    return bad, dict(outside=int(outside.sum()), above_surface=int(above.sum()),
                     too_fast=int(fast.sum())), outside


def check_omega(given, estimate, where):
    """A given rate far from the recording's own estimate is an error naming both."""
    if given is None or not np.isfinite(estimate) or estimate <= 0:
        return
    ratio = given / estimate
    # the bed may turn slower than the wall (a smooth wall: down to 0.4 times), not faster
    if ratio > 2.6 or ratio < 1 / 1.6:
        hint = ""
        if abs(ratio - 60 / (2 * math.pi)) / (60 / (2 * math.pi)) < 0.15:
            hint = " (rpm written as rad/s?)"
        elif abs(ratio * 60 / (2 * math.pi) - 1) < 0.15:
            hint = " (rad/s written as rpm?)"
        elif abs(ratio - 2 * math.pi) / (2 * math.pi) < 0.15:
            hint = " (rev/s written as rad/s?)"
        raise TumblerError(f"{where}: omega_rad_s = {given:.4g} rad/s but the recording's fixed "
                           f"bed turns at {estimate:.4g} rad/s ({estimate * 60 / (2 * math.pi):.3g}"
                           f" rpm){hint}; fix [tumbler] omega_rad_s or rotation_rate_rpm")


def layer_trail_paths(geometry: Geometry, arc_a, arc_b, t_exit_s, t_entry_s, dip_px,
                      t_query_s, *, alpha=(0.0,), max_speed_m_s=None, fast=False):
    """Image paths of a passage of the flowing layer, for a grid of exits, entries and dips.

    The tracer follows segment ``a``'s rotation until ``t_exit``, runs straight to
    segment ``b``'s rotation at ``t_entry`` (in 3-D, projected), dipping by ``dip_px`` (a
    perpendicular image offset, ``sin(pi f)`` along the run), and follows ``b`` from then
    on. Along the run the fraction covered is ``f = tau + alpha tau (tau - 1)`` of the
    time fraction ``tau``: constant speed for ``alpha = 0``, a constant acceleration
    ``2 alpha L / (t_entry - t_exit)^2`` otherwise (``|alpha| <= 1`` keeps it moving on).

    Parameters
    ----------
    arc_a, arc_b : dict
        Segments (``x0_m, rho_m, phi0_rad, t_ref_s, omega_rad_s``).
    t_exit_s, t_entry_s, dip_px, alpha : ndarray
        Grid axes; every combination is one candidate.
    t_query_s : ndarray (q,)
        Times at which the path is wanted.
    max_speed_m_s : float, optional
        Combinations whose run is anywhere faster are left out (e.g. ``2 sqrt(g R)``;
        the peak speed is ``(1 + |alpha|) L / (t_entry - t_exit)``).
    fast : bool
        The paths formed by the numba kernel :func:`tracking._layer_kernels.trail_uv`
        (the same formula point by point) instead of numpy's arrays (the reference).

    Returns
    -------
    uv : ndarray (m, q, 2)
        Image positions of the ``m`` kept combinations.
    combos : ndarray (m, 4)
        Their ``t_exit, t_entry, dip_px, alpha``.
    ends : ndarray (m, 2, 3)
        The 3-D exit and entry points [m].
    """
    g = geometry
    tq = np.asarray(t_query_s, float)

    te, tn, dp, al = np.meshgrid(np.asarray(t_exit_s, float), np.asarray(t_entry_s, float),
                                 np.asarray(dip_px, float), np.asarray(alpha, float),
                                 indexing="ij")
    te, tn, dp, al = te.ravel(), tn.ravel(), dp.ravel(), al.ravel()
    keep = tn > te + 1e-6
    pe, pn = segment_point(arc_a, te), segment_point(arc_b, tn)
    if max_speed_m_s is not None:
        keep &= (np.linalg.norm(pn - pe, axis=1) * (1.0 + np.abs(al))
                 <= max_speed_m_s * np.maximum(tn - te, 1e-9))
    te, tn, dp, al, pe, pn = te[keep], tn[keep], dp[keep], al[keep], pe[keep], pn[keep]
    ue, we = g.project(pe)
    un, wn = g.project(pn)
    d = un - ue
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.hypot(*d.T), 1e-9)[:, None]
    uv_a, _ = g.project(segment_point(arc_a, tq))
    uv_b, _ = g.project(segment_point(arc_b, tq))
    if fast:
        from ._layer_kernels import trail_uv

        uv = trail_uv(te, tn, ue, we, un, wn, dp, al, np.ascontiguousarray(nrm), tq,
                      np.ascontiguousarray(uv_a), np.ascontiguousarray(uv_b),
                      np.asarray(g.principal_point, float))
        return uv, np.column_stack([te, tn, dp, al]), np.stack([pe, pn], axis=1)
    tau = np.clip((tq[None, :] - te[:, None]) / (tn - te)[:, None], 0.0, 1.0)    # (m, q)
    f = tau + al[:, None] * tau * (tau - 1.0)
    uv = _projected_run(g.principal_point, ue, we, un, wn, f)
    uv += (dp[:, None] * np.sin(np.pi * f))[..., None] * nrm[:, None, :]
    before = np.broadcast_to(tq[None, :] < te[:, None], f.shape)
    after = np.broadcast_to(tq[None, :] > tn[:, None], f.shape)
    uv[before] = np.broadcast_to(uv_a[None], uv.shape)[before]
    uv[after] = np.broadcast_to(uv_b[None], uv.shape)[after]
    return uv, np.column_stack([te, tn, dp, al]), np.stack([pe, pn], axis=1)


def _projected_run(pp, ue, we, un, wn, f):
    """Image points (m, q, 2) of the 3-D points ``E + f (N - E)`` of ``m`` straight runs.

    A cone-beam projection maps a straight line to a straight line, the point at
    fraction ``f`` to the weighted mean of the ends' images (weights ``(1 - f) w_E``
    and ``f w_N``, their depths along the beam): the same as projecting each point
    (:meth:`Geometry.project`), without forming them.
    """
    a = (1.0 - f) * we[:, None]
    b = f * wn[:, None]
    inv = 1.0 / (a + b)
    a *= inv
    b *= inv
    de, dn = ue - pp, un - pp
    uv = np.empty(f.shape + (2,))
    for c in range(2):
        uv[..., c] = pp[c] + a * de[:, None, c] + b * dn[:, None, c]
    return uv


def sample_response(resp, origin_rc, uv_px):
    """Bilinear samples of a response map at image positions ``uv_px`` (..., 2).

    ``resp[i, j]`` belongs to pixel ``(row, col) = origin_rc + (i, j)``; outside the map
    the value is the map's minimum.
    """
    r = np.asarray(uv_px[..., 1], float) - origin_rc[0]
    c = np.asarray(uv_px[..., 0], float) - origin_rc[1]
    rows, cols = resp.shape
    inside = (r >= 0) & (r <= rows - 1) & (c >= 0) & (c <= cols - 1)
    r = np.clip(r, 0, rows - 1.000001)
    c = np.clip(c, 0, cols - 1.000001)
    i, j = np.floor(r).astype(int), np.floor(c).astype(int)
    fr, fc = r - i, c - j
    v = (resp[i, j] * (1 - fr) * (1 - fc) + resp[i + 1, j] * fr * (1 - fc)
         + resp[i, j + 1] * (1 - fr) * fc + resp[i + 1, j + 1] * fr * fc)
    return np.where(inside, v, float(np.min(resp)))


def passage_depth(geometry: Geometry, t_s, uv_px, exposure_s, frame_start_s, passages,
                  w_size, s_size, *, dip_m, use_size=None, sigma_ends_m=None):
    """Depth across the flowing layer from passages found by their smears (see pipeline).

    Each passage leaves segment ``a``'s rotation at ``t_exit`` and joins ``b``'s at
    ``t_entry`` on a straight run (``exit_m`` to ``entry_m``). A frame between them whose
    mid-exposure time falls on the run gets the point of the run nearest its measured ray,
    read along the ray; one still on an arc (before the exit, after the entry) the arc's
    point. The tracer runs below the free surface, so below the run: its depth is
    ``w_run + D sin(pi f)`` (``f`` the fraction of the run), one dip ``D`` for the
    recording, estimated from the size depths of the layer frames (inverse-variance)
    with the prior ``D = dip_m / 2 +- dip_m / sqrt(12)`` (anywhere from 0 to ``dip_m``);
    its error is kept at least the prior's (passages dip each their own way).
    The error adds the dip's error times ``sin(pi f)``, the distance between ray and run,
    the ends' own depth errors and 0.3 mm; a frame whose exposure holds the exit or
    the entry also the path's depth span over the exposure over ``sqrt(12)`` (its
    mid-exposure point lies anywhere along it, as across the beam).

    Parameters
    ----------
    use_size : ndarray of bool (n,), optional
        Frames whose size depth may estimate the dip (default: every finite one).
    sigma_ends_m : list of (float, float), optional
        Per passage, the depth errors of the segments at its exit and entry (the run's
        ends are known no better; e.g. along the axis in a side view), interpolated
        linearly along the run (their systematic part is common).

    Returns
    -------
    depth_m, sigma_depth_m : ndarray (n,)
        NaN outside the passages.
    transition : ndarray of bool (n,)
        Frames whose exposure holds the exit or the entry (not wholly in the fixed bed).
    info : dict
        ``dip_m`` and ``dip_err_m`` (the estimate), ``n_size`` (frames used).
    """
    g = geometry
    n = len(t_s)
    t = np.asarray(t_s, float)
    uv = np.asarray(uv_px, float)
    dep, sig = np.full(n, np.nan), np.full(n, np.nan)
    w_run, shape, dev_run = np.full(n, np.nan), np.zeros(n), np.zeros(n)
    s_end, s_span = np.zeros(n), np.zeros(n)
    trans = np.zeros(n, bool)
    src = g.source_position_m
    for j, p in enumerate(passages):
        la, fb = p["frames"]
        te, tn = p["t_exit_s"], p["t_entry_s"]
        sa, sb = sigma_ends_m[j] if sigma_ends_m is not None else (0.0, 0.0)
        idx = np.arange(la, fb + 1)
        s0 = np.asarray(frame_start_s, float)[idx]
        hold = ((s0 < te) & (te < s0 + exposure_s)) | ((s0 < tn) & (tn < s0 + exposure_s))
        trans[idx[hold]] = True
        inner = (idx > la) & (idx < fb)
        idx = idx[(inner | hold) & np.isfinite(uv[idx, 0])]
        if not len(idx):
            continue
        d = g.deproject(uv[idx], np.ones(len(idx))) - src         # ray: S + w d
        e, nn = np.asarray(p["exit_m"], float), np.asarray(p["entry_m"], float)
        for k, i in enumerate(idx):
            if te <= t[i] <= tn:
                # closest approach of the ray and the run E + f (N - E)
                u_ = nn - e
                a11, a12, a22 = d[k] @ d[k], -(d[k] @ u_), u_ @ u_
                b1, b2 = d[k] @ (e - src), -(u_ @ (e - src))
                det = a11 * a22 - a12 * a12
                f = float(np.clip((a11 * b2 - a12 * b1) / det, 0.0, 1.0)) if det > 0 else 0.5
                q = e + f * u_
                shape[i] = math.sin(math.pi * f)
                s_end[i] = (1 - f) * sa + f * sb      # a systematic part is common to both
            else:
                q = segment_point(p["seg_a"] if t[i] < te else p["seg_b"], t[i])
                s_end[i] = sa if t[i] < te else sb
            wk = float((q - src) @ d[k] / (d[k] @ d[k]))
            w_run[i] = wk
            dev_run[i] = float(np.linalg.norm(src + wk * d[k] - q))
            if trans[i]:
                # the exposure holds the exit or the entry: the mid-exposure point lies
                # anywhere along the path over the exposure, in depth as across the beam
                q0, q1 = (_passage_point(p, e, nn, te, tn, s0[i - la] + f_)
                          for f_ in (0.0, exposure_s))
                s_span[i] = abs(float((q1 - q0) @ g.beam)) / math.sqrt(12.0)
    have = np.isfinite(w_run)
    ws = np.asarray(w_size, float)
    ss = np.asarray(s_size, float)
    ok = have & np.isfinite(ws) & np.isfinite(ss) & (ss > 0) & (shape > 0.2)
    if use_size is not None:
        ok &= np.asarray(use_size, bool)
    # the dip: prior (uniform on [0, dip_m]) and the size depths' offsets below the run
    # (deeper from the source: + along the beam for a top view's downward beam)
    # the depth's share of a downward dip (1 in a top view, 0 looking along the axis)
    down = -float(g.beam[2])
    a0, s_a0 = 0.5 * dip_m, dip_m / math.sqrt(12.0)
    x = down * shape
    s_tot = np.hypot(ss[ok], dev_run[ok])
    num = a0 / s_a0 ** 2 + np.sum(x[ok] * (ws[ok] - w_run[ok]) / s_tot ** 2)
    den = 1.0 / s_a0 ** 2 + np.sum(x[ok] ** 2 / s_tot ** 2)
    # the sizes move the dip's estimate, never narrow it below the prior's width: each
    # passage dips its own way (a single dip for all is the model's simplification)
    dip, dip_err = num / den, max(1.0 / math.sqrt(den), s_a0)
    dep[have] = w_run[have] + dip * x[have]
    sig[have] = np.sqrt((dip_err * x[have]) ** 2 + dev_run[have] ** 2 + s_end[have] ** 2
                        + s_span[have] ** 2 + 0.3e-3 ** 2)
    return dep, sig, trans, dict(dip_m=float(dip), dip_err_m=float(dip_err), n_size=int(ok.sum()))


def _passage_point(p, exit_m, entry_m, t_exit, t_entry, t_s):
    """A passage's 3-D point [m] at ``t_s``: segment ``a``'s arc before the exit,
    the straight run (fraction ``tau + alpha tau (tau - 1)`` of the time fraction
    ``tau``, see :func:`layer_trail_paths`) to the entry, segment ``b``'s arc after."""
    if t_s <= t_exit:
        return segment_point(p["seg_a"], t_s)
    if t_s >= t_entry:
        return segment_point(p["seg_b"], t_s)
    tau = (t_s - t_exit) / max(t_entry - t_exit, 1e-12)
    f = tau + float(p.get("alpha", 0.0)) * tau * (tau - 1.0)
    return exit_m + f * (entry_m - exit_m)
