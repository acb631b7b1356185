"""Magnification correction: depth from size, de-projection, solid-body refinement.

Depth from size
    The core of diameter ``D`` casting a shadow ``d_img`` wide (across the
    radial direction) lies at ``L = D / (2 sin(alpha))`` along its ray, with
    ``tan(alpha) = d_img p cos(gamma) / (2 SDD)`` (``L = SDD D / d_img`` on the
    central ray); its depth is ``w = L cos(gamma)`` and its lateral position
    ``X = u w / SDD`` (:meth:`Geometry.deproject`).

Solid-body refinement
    In the fixed bed the tracer turns rigidly about the axis at ``omega``:
    ``P(t) = (x0, rho cos(phi0 + omega t), rho sin(phi0 + omega t))``. Frames
    whose measured image velocity matches ``omega x P`` are grouped into
    segments; each segment's ``(x0, rho, phi0)`` is fitted to the image
    positions and the depths from size together (weighted least squares),
    and the depth of each frame is replaced by the fitted one. Its error is
    the fit's, plus the segment's scatter about the circle seen in the image
    (a creeping bed or a rattling tracer deviates along the depth as much). The mean
    difference between depth from size and fitted depth checks the
    calibration (core diameter, distances).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .geometry import Geometry

__all__ = ["positions_and_sigmas", "classify_solid_body", "SolidBodyResult",
           "refine_solid_body", "solid_body_depth", "depth_sigma_from_radius"]


def depth_sigma_from_radius(geometry: Geometry, radius_px, sigma_radius_px, uv_px):
    """One-sigma depth error [m] propagated from the apparent radius' error."""
    r = np.asarray(radius_px, float)
    dr = 1e-4 * r
    w1 = geometry.depth_from_apparent_diameter(2 * (r + dr), uv_px)
    w0 = geometry.depth_from_apparent_diameter(2 * (r - dr), uv_px)
    return np.abs((w1 - w0) / (2 * dr)) * np.asarray(sigma_radius_px, float)


def positions_and_sigmas(geometry: Geometry, uv_px, depth_m, sigma_uv_px, sigma_depth_m):
    """Tumbler-frame positions and their one-sigma errors.

    Parameters
    ----------
    uv_px : ndarray (n, 2)
    depth_m : ndarray (n,)
    sigma_uv_px : ndarray (n, 2)
    sigma_depth_m : ndarray (n,)

    Returns
    -------
    positions_m, sigmas_m : ndarray (n, 3)
        ``x, y, z`` and ``sigma_x, sigma_y, sigma_z`` (errors of u, v and
        depth propagated through the de-projection, taken independent).
    """
    g = geometry
    uv = np.asarray(uv_px, float)
    w = np.asarray(depth_m, float)
    pos = g.deproject(uv, w)
    e_u, e_v, b = g.basis
    k = g.pixel_size_m / g.source_to_detector_m
    lat = (uv - g.principal_point) * k
    d_du = (w * k)[:, None] * e_u
    d_dv = (w * k)[:, None] * e_v
    d_dw = b + lat[:, :1] * e_u + lat[:, 1:] * e_v
    var = ((d_du * np.asarray(sigma_uv_px)[:, :1]) ** 2 + (d_dv * np.asarray(sigma_uv_px)[:, 1:])
           ** 2 + (d_dw * np.asarray(sigma_depth_m)[:, None]) ** 2)
    return pos, np.sqrt(var)


def _local_velocity(t, pos, valid, half):
    """Velocity (n, 3) by a local linear fit over the valid frames within +-``half``.

    Frames are taken as evenly spaced (their median spacing); NaN where fewer
    than ``max(3, half)`` valid frames are in the window.
    """
    n = len(t)
    vel = np.full((n, 3), np.nan)
    if n < 3:
        return vel
    dt = float(np.median(np.diff(t)))
    w = np.asarray(valid, float)
    y = np.where(np.asarray(valid)[:, None], pos, 0.0)
    k = np.arange(-half, half + 1, dtype=float)

    def conv(a, kern):
        return np.convolve(a, kern[::-1], mode="same")
    s0 = conv(w, np.ones_like(k))
    s1 = conv(w, k)
    s2 = conv(w, k * k)
    det = s0 * s2 - s1 * s1
    ok = np.asarray(valid, bool) & (s0 >= max(3, half)) & (det > 1e-12)
    for c in range(3):
        y0 = conv(y[:, c], np.ones_like(k))
        y1 = conv(y[:, c], k)
        vel[ok, c] = ((s0 * y1 - s1 * y0)[ok] / det[ok]) / dt
    return vel


def classify_solid_body(geometry: Geometry, t_s, positions_m, valid, omega_rad_s,
                        *, tolerance=0.2, half_window=None):
    """Which frames move as a solid body with the tumbler.

    A frame is in the fixed bed when its velocity (local linear fit over
    about 0.2 rad of rotation) matches ``omega x P`` in the image plane
    (where positions are precise) to within ``tolerance`` of the solid-body
    speed plus 1 mm/s.

    Returns
    -------
    ndarray of bool (n,)
    """
    t = np.asarray(t_s, float)
    pos = np.asarray(positions_m, float)
    valid = np.asarray(valid, bool) & np.all(np.isfinite(pos), axis=1)
    if half_window is None:
        dt = np.median(np.diff(t)) if len(t) > 1 else 1.0
        half_window = int(max(3, round(0.1 / max(abs(omega_rad_s) * dt, 1e-9))))
    vel = _local_velocity(t, pos, valid, half_window)
    v_sb = np.zeros_like(pos)
    v_sb[:, 1] = -omega_rad_s * pos[:, 2]
    v_sb[:, 2] = omega_rad_s * pos[:, 1]
    e_u, e_v, _ = geometry.basis
    diff = vel - v_sb
    lateral = np.hypot(diff @ e_u, diff @ e_v)
    speed = np.abs(omega_rad_s) * np.hypot(pos[:, 1], pos[:, 2])
    ok = lateral < tolerance * speed + 1e-3
    return valid & np.isfinite(lateral) & ok


@dataclass
class SolidBodyResult:
    """Outcome of :func:`refine_solid_body`.

    Attributes
    ----------
    depth_m, sigma_depth_m : ndarray (n,)
        Refined depth and its error where ``in_fixed_bed``, the input elsewhere.
    in_fixed_bed : ndarray of bool (n,)
        Frames in a fitted solid-body segment.
    segment : ndarray of int (n,)
        Segment index, -1 outside.
    segments : list of dict
        Per segment: first/last frame, ``x0_m``, ``rho_m``, ``phi0_rad``,
        ``rms_uv_px``, ``depth_bias_m`` (size minus fit) and, when fitted,
        ``omega_rad_s``.
    depth_bias_m, depth_bias_err_m : float
        Weighted mean of (depth from size - fitted depth) over all segments and
        its error: the calibration check (NaN without segments).
    omega_fit_rad_s, omega_fit_err_rad_s : float
        Rotation rate fitted from the segments (NaN when not estimated).
    in_layer : ndarray of bool (n,) or None
        Frames between two segments whose depth was carried from the exit and
        entry points (:func:`solid_body_depth`).
    calibration : dict
        Estimates from the fixed bed (:func:`solid_body_depth`).
    """

    depth_m: np.ndarray
    sigma_depth_m: np.ndarray
    in_fixed_bed: np.ndarray
    segment: np.ndarray
    segments: list = field(default_factory=list)
    depth_bias_m: float = math.nan
    depth_bias_err_m: float = math.nan
    omega_fit_rad_s: float = math.nan
    omega_fit_err_rad_s: float = math.nan
    in_layer: np.ndarray | None = None
    calibration: dict = field(default_factory=dict)


def _runs(mask):
    """(start, stop) of runs of True in a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _circle(params, t, t_ref, omega):
    x0, rho, phi0 = params[:3]
    om = params[3] if len(params) > 3 else omega
    phi = phi0 + om * (t - t_ref)
    return np.stack([np.full_like(t, x0), rho * np.cos(phi), rho * np.sin(phi)], axis=-1)


def _fit_segment(geometry, t, uv, w, s_uv, s_w, omega, fit_omega):
    from scipy.optimize import least_squares

    pos0 = geometry.deproject(uv, w)
    t_ref = float(t[0])
    rho0 = float(np.median(np.hypot(pos0[:, 1], pos0[:, 2])))
    phi = np.unwrap(np.arctan2(pos0[:, 2], pos0[:, 1]))
    om0 = omega if omega is not None and np.isfinite(omega) else \
        float(np.polyfit(t - t_ref, phi, 1)[0])
    phi0 = float(np.angle(np.mean(np.exp(1j * (phi - om0 * (t - t_ref))))))
    p0 = [float(np.median(pos0[:, 0])), rho0, phi0] + ([om0] if fit_omega else [])

    def resid(p, s_uv_eff):
        pts = _circle(p, t, t_ref, om0)
        uvp, wp = geometry.project(pts)
        return np.concatenate([((uvp - uv) / s_uv_eff).ravel(), (wp - w) / s_w])

    s_eff = np.maximum(s_uv, 1e-3)
    sol = least_squares(resid, p0, args=(s_eff,), method="lm")
    # the bed creeps and the tracer rattles: let the image residuals set their own scale
    rms = np.sqrt(np.mean(((resid(sol.x, s_eff)[:2 * len(t)]).reshape(-1, 2) * s_eff) ** 2, axis=0))
    s_eff = np.maximum(s_eff, rms[None, :])
    sol = least_squares(resid, sol.x, args=(s_eff,), method="lm")
    r = resid(sol.x, s_eff)
    dof = max(len(r) - len(sol.x), 1)
    red = float(np.sum(r ** 2) / dof)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * max(red, 1e-12)
    except np.linalg.LinAlgError:
        return None
    pts = _circle(sol.x, t, t_ref, om0)
    uvp, wp = geometry.project(pts)
    # depth at each frame along the measured ray: project the model point on the ray
    jw = np.empty((len(t), len(sol.x)))
    for k in range(len(sol.x)):
        dp = np.zeros(len(sol.x))
        dp[k] = 1e-6 * max(abs(sol.x[k]), 1e-3)
        _, w1 = geometry.project(_circle(sol.x + dp, t, t_ref, om0))
        _, w2 = geometry.project(_circle(sol.x - dp, t, t_ref, om0))
        jw[:, k] = (w1 - w2) / (2 * dp[k])
    s_wfit = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", jw, cov, jw), 0))
    # the bed creeps and the tracer rattles about the solid-body circle; those deviations
    # are seen laterally (precisely) and are taken as large along the depth
    lateral_px = np.sqrt(np.maximum(np.mean((uvp - uv) ** 2) - np.mean(s_uv ** 2), 0.0))
    s_dev = lateral_px * geometry.pixel_size_m * wp / geometry.source_to_detector_m
    s_wfit = np.sqrt(s_wfit ** 2 + s_dev ** 2)
    out = dict(x0_m=float(sol.x[0]), rho_m=float(abs(sol.x[1])), phi0_rad=float(sol.x[2]),
               t_ref_s=t_ref, rms_uv_px=float(np.sqrt(np.mean((uvp - uv) ** 2))),
               reduced_chi2=red, depth_fit=wp, sigma_depth_fit=s_wfit)
    if fit_omega:
        out["omega_rad_s"] = float(sol.x[3])
        out["omega_err_rad_s"] = float(math.sqrt(cov[3, 3]))
    return out


def refine_solid_body(geometry: Geometry, t_s, uv_px, depth_m, sigma_uv_px, sigma_depth_m,
                      valid, omega_rad_s=None, *, min_angle_rad=0.25, trim_frames=2,
                      fit_omega=False) -> SolidBodyResult:
    """Refine the depth of fixed-bed frames by a solid-body fit (see module notes).

    Parameters
    ----------
    t_s : ndarray (n,)
    uv_px, sigma_uv_px : ndarray (n, 2)
    depth_m, sigma_depth_m : ndarray (n,)
        Depth from size and its error.
    valid : ndarray of bool (n,)
        Measured (not lost) frames.
    omega_rad_s : float or None
        Known rotation rate; ``None`` estimates it (and sets ``fit_omega``).
    min_angle_rad : float
        Shortest segment, in rotation angle.
    trim_frames : int
        Frames dropped at each end of a segment (transitions).
    fit_omega : bool
        Also fit the rotation rate per segment (a calibration check).
    """
    t = np.asarray(t_s, float)
    uv = np.asarray(uv_px, float)
    w = np.asarray(depth_m, float)
    s_uv = np.asarray(sigma_uv_px, float)
    s_w = np.asarray(sigma_depth_m, float)
    valid = np.asarray(valid, bool)
    n = len(t)
    res = SolidBodyResult(depth_m=w.copy(), sigma_depth_m=s_w.copy(),
                          in_fixed_bed=np.zeros(n, bool), segment=np.full(n, -1))
    if omega_rad_s is None:
        fit_omega = True
        omega_rad_s = estimate_omega_from_positions(t, geometry.deproject(uv, w), valid)
        if not np.isfinite(omega_rad_s):
            return res
    from .motion import solid_body_frames

    # the fixed bed from the image path alone (the size depth only as a weak prior)
    solid, _ = solid_body_frames(geometry, t, np.where(valid[:, None], uv, np.nan), s_uv, w,
                                 np.maximum(10 * s_w, 5e-3), valid & np.isfinite(w),
                                 omega_rad_s)
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    min_frames = max(8, int(math.ceil(min_angle_rad / max(abs(omega_rad_s) * dt, 1e-12))))
    biases, bias_w, omegas, omega_w = [], [], [], []
    for start, stop in _runs(solid):
        a, b = start + trim_frames, stop - trim_frames
        if b - a < min_frames:
            continue
        sl = slice(a, b)
        fit = _fit_segment(geometry, t[sl], uv[sl], w[sl], s_uv[sl], s_w[sl], omega_rad_s,
                           fit_omega)
        if fit is None:
            continue
        seg_id = len(res.segments)
        res.depth_m[sl] = fit.pop("depth_fit")
        res.sigma_depth_m[sl] = fit.pop("sigma_depth_fit")
        res.in_fixed_bed[sl] = True
        res.segment[sl] = seg_id
        d = w[sl] - res.depth_m[sl]
        wt = 1.0 / np.maximum(s_w[sl], 1e-9) ** 2
        fit["depth_bias_m"] = float(np.sum(wt * d) / np.sum(wt))
        fit.update(first_frame=int(a), last_frame=int(b - 1))
        biases.append(fit["depth_bias_m"])
        bias_w.append(np.sum(wt))
        if fit_omega:
            omegas.append(fit["omega_rad_s"])
            omega_w.append(1.0 / max(fit["omega_err_rad_s"], 1e-12) ** 2)
        res.segments.append(fit)
    if biases:
        bw = np.asarray(bias_w)
        res.depth_bias_m = float(np.sum(bw * biases) / np.sum(bw))
        spread = float(np.std(biases) / math.sqrt(len(biases))) if len(biases) > 1 else 0.0
        res.depth_bias_err_m = float(max(1.0 / math.sqrt(np.sum(bw)), spread))
    if omegas:
        ow = np.asarray(omega_w)
        res.omega_fit_rad_s = float(np.sum(ow * omegas) / np.sum(ow))
        spread = float(np.std(omegas) / math.sqrt(len(omegas))) if len(omegas) > 1 else 0.0
        res.omega_fit_err_rad_s = float(max(1.0 / math.sqrt(np.sum(ow)), spread))
    return res


def estimate_omega_from_positions(t_s, positions_m, valid):
    """Rotation rate [rad/s] from the steady azimuthal advance in the fixed bed.

    The tracer spends most of a circulation turning with the bed at
    ``omega`` (``dphi/dt > 0``, ``x`` nearly constant) and a short time in the
    flowing layer (``dphi/dt < 0``). ``omega`` is the densest value of the
    positive azimuthal rates, refined by their median near the mode. Returns
    NaN when there is no such motion.
    """
    t = np.asarray(t_s, float)
    pos = np.asarray(positions_m, float)
    idx = np.flatnonzero(np.asarray(valid, bool) & np.all(np.isfinite(pos), axis=1))
    if len(idx) < 10:
        return math.nan
    phi = np.arctan2(pos[idx, 2], pos[idx, 1])
    step = max(1, len(idx) // 2000)
    k = 5
    tt = t[idx]
    rates = []
    for i in range(0, len(idx) - k, step):
        if idx[i + k] - idx[i] != k:
            continue
        dphi = np.angle(np.exp(1j * (phi[i + k] - phi[i])))
        rates.append(dphi / (tt[i + k] - tt[i]))
    rates = np.asarray(rates)
    rates = rates[rates > 0]
    if len(rates) < 5:
        return math.nan
    hist, edges = np.histogram(rates, bins=max(10, int(np.sqrt(len(rates)))))
    j = int(np.argmax(hist))
    mode = 0.5 * (edges[j] + edges[j + 1])
    near = rates[np.abs(rates - mode) < 0.15 * mode]
    return float(np.median(near)) if len(near) else float(mode)


def solid_body_depth(geometry: Geometry, t_s, uv_px, sigma_uv_px, depth_m, sigma_depth_m,
                     valid, omega_rad_s=None, *, min_angle_rad=0.25, trim_frames=1,
                     size_systematic=0.02, where="<recording>",
                     analytic=True) -> SolidBodyResult:
    """Depth of the whole path: fixed bed from its image path, flowing layer carried across.

    1. Solid-body frames from the image motion (:func:`tracking.motion.solid_body_frames`;
       the size depth only as a weak prior). Without ``omega_rad_s``, the rate is
       the one (on a grid of 0.05 to 15 rad/s) that puts most frames in
       solid-body motion; a given rate under which few frames move rigidly is
       checked against ``60/2pi``, ``2pi`` and 2 times larger and smaller ones
       (:func:`tracking.motion.check_omega`: an error naming both values).
    2. Each run of at least ``min_angle_rad`` is a segment, fitted with
       ``omega`` free when it spans 1 rad (the bed may slip behind the wall:
       its own rate is reported and used), the size depth as a weak prior.
    3. Across the beam (a top view) the segments' depths do not depend on
       size: their ratio to the size depths calibrates the size (the core's
       diameter, ``opaque_diameter_estimate_m``, with its error), and the
       scatter of the calibrated size depths about them scales the size errors.
    4. The segments are fitted again with the calibrated size depth as prior;
       the flowing layer between two segments gets the depth of
       :func:`tracking.motion.layer_depth`; frames before the first or after the
       last segment keep the calibrated size depth.
    5. The image residuals about the segments scale the lateral errors
       (``sigma_uv_scale`` >= 1, for the columns' ``sigma_x, sigma_y``).

    Parameters
    ----------
    t_s : ndarray (n,)
        Mid-exposure times [s].
    uv_px, sigma_uv_px : ndarray (n, 2)
    depth_m, sigma_depth_m : ndarray (n,)
        Depth from size and its error.
    valid : ndarray of bool (n,)
    omega_rad_s : float or None
        The wall's rate (from the geometry file), or None to estimate it.
    size_systematic : float
        Relative systematic error of the apparent size where the fixed bed
        cannot calibrate it (along the axis, a side view): added to every
        size-derived depth's error (about 2 % measured on independent renders:
        the plastic shell, the spectrum, the blur model).
    where : str
        Named in an error.
    analytic : bool
        The rigid-rotation fits with analytic Jacobians (``False``: finite
        differences, the reference path of ``TrackOptions.reference_post_pass``).
    """
    from functools import partial

    from .motion import check_omega, layer_depth
    from .motion import fit_arc as _fit_arc
    from .motion import scan_omega as _scan_omega
    from .motion import solid_body_frames as _solid_body_frames

    fit_arc = partial(_fit_arc, analytic=analytic)
    scan_omega = partial(_scan_omega, analytic=analytic)
    solid_body_frames = partial(_solid_body_frames, analytic=analytic)

    g = geometry
    t = np.asarray(t_s, float)
    n = len(t)
    valid = np.asarray(valid, bool) & np.isfinite(np.asarray(depth_m, float))
    uv = np.where(valid[:, None], np.asarray(uv_px, float), np.nan)
    s_uv = np.where(valid[:, None], np.maximum(np.nan_to_num(np.asarray(sigma_uv_px, float),
                                                             nan=1.0), 1e-3), 1.0)
    w = np.where(valid, np.asarray(depth_m, float), np.nan)
    s_w = np.where(valid, np.maximum(np.nan_to_num(np.asarray(sigma_depth_m, float), nan=1.0),
                                     1e-6), 1.0)
    res = SolidBodyResult(depth_m=w.copy(), sigma_depth_m=s_w.copy(),
                          in_fixed_bed=np.zeros(n, bool), segment=np.full(n, -1),
                          in_layer=np.zeros(n, bool))
    cal = res.calibration
    prior = np.maximum(10 * s_w, 5e-3)
    om = omega_rad_s
    if om is None:
        cands = np.geomspace(0.05, 15.0, 16)
        frac = scan_omega(g, t, uv, s_uv, w, prior, valid, cands)
        if frac.max() < 0.1:
            return res
        best = float(cands[int(np.argmax(frac))])
        cands = best * np.geomspace(0.8, 1.25, 7)
        frac = scan_omega(g, t, uv, s_uv, w, prior, valid, cands)
        om = float(cands[int(np.argmax(frac))])
    solid, info = solid_body_frames(g, t, uv, s_uv, w, prior, valid, om)
    if omega_rad_s is not None and info["fraction"] < 0.2:
        _check_given_omega(g, t, uv, s_uv, w, prior, valid, om, info["fraction"], where,
                           analytic)
    cal.update(solid_fraction=info["fraction"], solid_window_frames=info["window_frames"],
               solid_chi2_reference=info["chi2_reference"])
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    min_frames = max(6, int(math.ceil(min_angle_rad / max(abs(om) * dt, 1e-12))))
    r_lim = g.tumbler_radius_m + 2e-3
    segs = []
    for start, stop in _runs(solid):
        a, b = start + trim_frames, stop - trim_frames
        if b - a < min_frames:
            continue
        f = fit_arc(g, t[a:b], uv[a:b], s_uv[a:b], w[a:b], prior[a:b], om,
                    fit_omega=om * (t[b - 1] - t[a]) >= 1.0)
        if f is None or np.max(np.linalg.norm(f["points"], axis=1)) > r_lim:
            continue
        segs.append((a, b, f))
    segs = _grow_segments(g, t, uv, s_uv, w, prior, valid, segs, om, analytic=analytic)
    # a frame next to a lost one may straddle the bed's exit or entry: not fixed bed
    segs = [(a + (a > 0 and not valid[a - 1]), b - (b < n and not valid[b]), f)
            for a, b, f in segs]
    segs = [(a, b, f) for a, b, f in segs if b - a >= min_frames]
    if not segs:
        if omega_rad_s is not None:     # no rigid segment at all: is the rate the wrong one?
            _check_given_omega(g, t, uv, s_uv, w, prior, valid, om, info["fraction"], where,
                               analytic)
        res.sigma_depth_m = np.hypot(res.sigma_depth_m, size_systematic * np.nan_to_num(w))
        cal["size_systematic_rel"] = size_systematic
        return res
    fitted = [(f["omega_rad_s"], f["omega_err_rad_s"]) for _, _, f in segs
              if np.isfinite(f["omega_err_rad_s"]) and f["omega_err_rad_s"] > 0]
    om_bed, om_err = om, math.nan
    if fitted:
        vals = np.array([v for v, _ in fitted])
        wts = 1 / np.array([e for _, e in fitted]) ** 2
        om_bed = float(np.sum(wts * vals) / np.sum(wts))
        spread = float(np.std(vals) / math.sqrt(len(vals))) if len(vals) > 1 else 0.0
        om_err = float(max(1 / math.sqrt(np.sum(wts)), spread))
        check_omega(omega_rad_s, om_bed, where)
        cal.update(omega_estimate_rad_s=om_bed, omega_estimate_err_rad_s=om_err)
        res.omega_fit_rad_s, res.omega_fit_err_rad_s = om_bed, om_err
    # size calibration where the arc's depth is seen from the image path (across the beam)
    seg_idx = np.concatenate([np.arange(a, b) for a, b, _ in segs])
    w_arc = np.concatenate([f["depth_fit"] for _, _, f in segs])
    across = abs(g.beam[0]) < 0.5
    k, k_err = 1.0, math.nan
    if across and len(seg_idx) >= 10:
        ratio = w_arc / w[seg_idx]
        k = float(np.median(ratio))
        mad = 1.4826 * float(np.median(np.abs(ratio - k)))
        per_seg = [float(np.median(f["depth_fit"] / w[a:b])) for a, b, f in segs]
        spread = float(np.std(per_seg) / math.sqrt(len(per_seg))) if len(per_seg) > 1 else 0.0
        k_err = float(math.hypot(mad / math.sqrt(len(ratio)), spread))
        cal.update(size_depth_scale=k, size_depth_scale_err=k_err,
                   opaque_diameter_estimate_m=g.opaque_diameter_m * k,
                   opaque_diameter_estimate_err_m=g.opaque_diameter_m * k_err)
    wt = 1 / s_w[seg_idx] ** 2
    bias = w[seg_idx] - w_arc
    cal.update(depth_bias_m=float(np.sum(wt * bias) / np.sum(wt)),
               depth_bias_err_m=float(np.std(bias) / math.sqrt(len(bias))))
    res.depth_bias_m, res.depth_bias_err_m = cal["depth_bias_m"], cal["depth_bias_err_m"]
    w_cal = w * k
    s_scale = float(max(1.0, np.sqrt(np.mean(((w_cal[seg_idx] - w_arc) / (k * s_w[seg_idx]))
                                             ** 2)))) if across else 1.0
    s_cal = s_w * k * s_scale
    cal["sigma_size_scale"] = s_scale
    res.depth_m = np.where(valid, w_cal, np.nan)
    res.sigma_depth_m = np.where(valid, s_cal, np.nan)
    seg_points = {}
    r_img = []
    final = []
    for a, b, f0 in segs:
        span = om_bed * (t[b - 1] - t[a])
        f = fit_arc(g, t[a:b], uv[a:b], s_uv[a:b], w_cal[a:b], s_cal[a:b], om_bed,
                    fit_omega=span >= 1.0) if across else fit_arc(
            g, t[a:b], uv[a:b], s_uv[a:b], w_cal[a:b], s_cal[a:b], om_bed, fit_omega=False)
        if f is None:
            f = f0
        if not across:
            # along the axis the depth of a rigid rotation is constant and the image says
            # little about it (perspective alone): the segment's mean size depth
            # (the median: a fit pulled large by a bead beside it has the smaller error)
            med = float(np.median(w_cal[a:b]))
            spread = 1.4826 * float(np.median(np.abs(w_cal[a:b] - med)))
            f["depth_fit"] = np.full(b - a, med)
            f["sigma_depth_fit"] = np.full(b - a, 1.2533 * spread / math.sqrt(b - a))
        sid = len(res.segments)
        final.append((a, b, f))
        res.depth_m[a:b] = f["depth_fit"]
        res.sigma_depth_m[a:b] = f["sigma_depth_fit"]
        res.in_fixed_bed[a:b] = True
        res.segment[a:b] = sid
        seg_points[sid] = (f["points"][0], f["points"][-1], a, b - 1)
        r_img.append(f["image_residual_px"] / s_uv[a:b])
        d = w[a:b] - f["depth_fit"]
        wt = 1 / s_w[a:b] ** 2
        res.segments.append(dict(first_frame=int(a), last_frame=int(b - 1), x0_m=f["x0_m"],
                                 rho_m=f["rho_m"], phi0_rad=f["phi0_rad"], t_ref_s=f["t_ref_s"],
                                 omega_rad_s=f["omega_rad_s"],
                                 omega_err_rad_s=f["omega_err_rad_s"], rms_uv_px=f["rms_uv_px"],
                                 reduced_chi2=f["reduced_chi2"],
                                 depth_bias_m=float(np.sum(wt * d) / np.sum(wt))))
    # the lateral errors' scale: the image residuals about the rotation. (Their
    # frame-to-frame part alone -- so that a creeping bed's real motion would not count --
    # was tried: at 60 frames/s the texture's error is correlated from frame to frame and
    # that scale came out too small, actual / reported 1.57; not kept.)
    r_img = np.concatenate(r_img)
    dof_frac = max(1 - 4 * len(segs) / max(r_img.size, 1), 0.5)
    cal["sigma_uv_scale"] = float(max(1.0, np.sqrt(np.mean(r_img ** 2) / dof_frac)))
    if across:
        _fixed_bed_depth_errors(g, res, final, s_uv, cal)
    ld, ls, linfo = layer_depth(g, t, uv, w_cal, s_cal, res.segment, seg_points)
    use = np.isfinite(ld) & ~res.in_fixed_bed & valid
    res.depth_m[use] = ld[use]
    res.sigma_depth_m[use] = ls[use]
    res.in_layer = use
    # the size's systematic error, common to every frame: the calibration's where the
    # fixed bed gave one, else ``size_systematic`` (a shell, the spectrum, the blur model)
    rel = k_err if np.isfinite(k_err) else size_systematic
    sized = valid & (~res.in_fixed_bed if np.isfinite(k_err) else np.ones(n, bool))
    res.sigma_depth_m[sized] = np.hypot(res.sigma_depth_m[sized], rel * res.depth_m[sized])
    cal["size_systematic_rel"] = float(rel)
    cal.update(dip_scale_m=linfo["dip_scale_m"], n_layer_runs=linfo["n_runs"],
               layer_size_noise_scale=linfo["layer_size_noise_scale"],
               layer_size_noise_samples=linfo["layer_size_noise_samples"],
               omega_used_rad_s=om_bed)
    return res


def _fixed_bed_depth_errors(g, res, final, s_uv, cal):
    """The fixed bed's depth errors: each segment's fitted rotation's (its residuals'
    sandwich covariance) and the tracer's own deviation from the circle, from the image
    residuals' excess over the frames' own errors, pooled over the segments, less the
    part that scales with those errors (measurement noise: a textured bed;
    :func:`tracking.motion.rattle_variance`), taken as large along the depth as across."""
    from .motion import depth_per_px, rattle_variance

    resid = np.concatenate([f["image_residual_px"] for _, _, f in final])
    own = np.concatenate([s_uv[a:b] for a, b, _ in final])
    b2, info = rattle_variance(resid, own)
    for a, b, f in final:
        dev = math.sqrt(b2) * depth_per_px(g, f["depth_fit"])
        res.sigma_depth_m[a:b] = np.hypot(f["sigma_depth_cov"], dev)
    cal.update(fixed_bed_deviation_px=math.sqrt(b2),
               fixed_bed_excess_px=math.sqrt(info["excess_px2"]),
               fixed_bed_noise_scale=info["noise_scale"])


def _check_given_omega(g, t, uv, s_uv, w, prior, valid, om, fraction, where, analytic=True):
    """Try ``60/2pi``, ``2pi`` and 2 times larger and smaller rates than the given one;
    one that puts far more frames in rigid motion is an error naming both
    (:func:`tracking.motion.check_omega`)."""
    from .motion import check_omega, scan_omega

    c = 60 / (2 * math.pi)
    cands = om * np.array([1 / c, c, 1 / (2 * math.pi), 2 * math.pi, 0.5, 2.0])
    frac = scan_omega(g, t, uv, s_uv, w, prior, valid, cands, analytic=analytic)
    j = int(np.argmax(frac))
    if frac[j] > max(0.3, 2 * fraction):
        check_omega(om, float(cands[j]), where)


def _grow_segments(g, t, uv, s_uv, w, prior, valid, segs, omega, *, tol=3.0, floor_px=0.2,
                   analytic=True):
    """Extend each segment over the neighbouring frames whose image follows its rotation.

    A frame joins when its image, and that of the frame beyond it, lie within
    ``tol`` errors (floored at ``floor_px``) of the segment's rotation: the last
    frame before a loss or a departure is left out (its exposure may straddle
    the exit into the flowing layer). Growth stops at the next segment. Grown
    segments are fitted again.
    """
    from .motion import fit_arc

    out = []
    n = len(t)
    taken = np.zeros(n, bool)
    for a, b, _ in segs:
        taken[a:b] = True
    for a, b, f in segs:
        om = f["omega_rad_s"]
        p = (f["x0_m"], f["rho_m"], f["phi0_rad"], om)
        rms = max(f["rms_uv_px"], floor_px)

        def near(i):
            if not 0 <= i < n or not valid[i]:
                return False
            uvp, _ = g.project(_circle(p, np.array([t[i]]), f["t_ref_s"], om))
            return bool(np.all(np.abs(uvp[0] - uv[i]) < tol * np.hypot(s_uv[i], rms)))
        a2, b2 = a, b
        while a2 > 0 and not taken[a2 - 1] and near(a2 - 1) and near(a2 - 2):
            a2 -= 1
            taken[a2] = True
        while b2 < n and not taken[b2] and near(b2) and near(b2 + 1):
            taken[b2] = True
            b2 += 1
        if (a2, b2) != (a, b):
            f2 = fit_arc(g, t[a2:b2], uv[a2:b2], s_uv[a2:b2], w[a2:b2], prior[a2:b2], omega,
                         fit_omega=np.isfinite(f["omega_err_rad_s"]), analytic=analytic)
            if f2 is not None:
                a, b, f = a2, b2, f2
        out.append((a, b, f))
    return out
