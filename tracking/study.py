"""Tracking error against frame rate, per localization method and noise level.

A tracer is rendered by :class:`tracking.forward.Renderer` (the forward model
of the rendered stacks) at random positions in the bed, moving at the
flowing-layer speed in a random direction of the y-z plane. A frame at rate
``f`` integrates the source for ``1/f``: its photons per pixel are the noise
level's count at the reference rate times ``reference_rate / f`` (fixed source
flux), and the tracer moves ``speed / f`` during it (motion blur, by averaging
the noise-free image over sub-positions; the truth is the mid-exposure
position). Each realisation adds Poisson noise, then every method localizes
the tracer in a window started 0.3 px (rms) off the truth:

``centroid``
    Attenuation-weighted centroid within ``d/2 + 1`` px, iterated three times.
``trackpy``
    trackpy's centroid refinement (:func:`tracking.refine_trackpy`).
``model``
    The Beer-Lambert sphere fit (:class:`tracking.SphereFitter`), whose fitted
    radius gives the depth.

Depth of the centroid methods comes from the second moment of the window's
attenuation about the position found: a projected sphere of radius ``a`` has
``<r^2> = 2 a^2 / 5``, plus ``2 sigma^2`` for a Gaussian blur ``sigma``. The
3-D position error is ``|deproject(uv, depth) - truth|``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tumblerlab.errors import ConfigError

__all__ = ["TrackingStudySettings", "METHODS", "run_tracking_study", "plot_tracking_study"]

METHODS = ("centroid", "trackpy", "model")


@dataclass
class TrackingStudySettings:
    """What the tracking study renders.

    Parameters
    ----------
    frame_rates_hz : tuple of float
        Frame rates [1/s].
    photons_per_pixel : tuple of float
        Noise levels: open-beam photons per pixel per frame at ``reference_rate_hz``.
    reference_rate_hz : float
        Rate at which the photon counts are given [1/s].
    speed_m_s : float
        Tracer speed [m/s] (a flowing-layer speed; 0 for the fixed bed).
    n_positions, n_realisations : int
        Random positions, and noisy frames per position.
    window_px : int
        Side of the analysis window [px].
    n_sub : int
        Sub-positions averaged for the motion blur.
    seed : int
    """

    frame_rates_hz: tuple = (25.0, 50.0, 100.0, 200.0, 400.0)
    photons_per_pixel: tuple = (2.0e4, 5.0e3)
    reference_rate_hz: float = 100.0
    speed_m_s: float = 0.1
    n_positions: int = 4
    n_realisations: int = 12
    window_px: int = 32
    n_sub: int = 9
    seed: int = 0


def _bed_positions(geometry, n, window_px, rng):
    """``n`` random tracer centres in the lower half of the sphere, away from the wall,
    whose analysis window lies inside the frame."""
    R = geometry.tumbler_radius_m
    rows, cols = geometry.image_shape_px
    out = []
    for _ in range(1000 * n):
        p = rng.uniform(-0.6 * R, 0.6 * R, 3)
        p[2] = -abs(p[2]) - 0.1 * R
        if np.linalg.norm(p) >= 0.7 * R:
            continue
        uv, _ = geometry.project(p)
        half = window_px // 2 + 1
        if half <= uv[0] < cols - half and half <= uv[1] < rows - half:
            out.append(p)
        if len(out) == n:
            return np.array(out)
    raise ConfigError(f"tracking study: the frame ({rows} x {cols} px) has no room for "
                      f"{window_px} px windows around the bed")


def _moment_depth(geometry, att, uv, origin):
    """Depth [m] from the window's second moment about ``uv``."""
    rows, cols = np.indices(att.shape)
    du = cols + origin[1] - uv[0]
    dv = rows + origin[0] - uv[1]
    depth_axis_m = geometry.source_to_axis_m  # the mask and blur of a tracer on the axis
    d_axis_px = float(geometry.apparent_diameter_px(depth_axis_m, uv))
    mask = du ** 2 + dv ** 2 <= (0.75 * d_axis_px + 2) ** 2
    a = np.clip(att - np.median(att), 0, None) * mask
    total = a.sum()
    if total <= 0:
        return math.nan
    r2 = float((a * (du ** 2 + dv ** 2)).sum() / total)
    sigma = float(geometry.blur_sigma_px(depth_axis_m))
    radius_px = math.sqrt(max(2.5 * (r2 - 2 * sigma ** 2), 1e-6))
    return float(geometry.depth_from_apparent_diameter(2 * radius_px, uv))


def _centroid(att, uv0, origin, diameter_px, n_iter=3):
    rows, cols = np.indices(att.shape)
    a = np.clip(att - np.median(att), 0, None)
    uv = np.array(uv0, float)
    for _ in range(n_iter):
        du = cols + origin[1] - uv[0]
        dv = rows + origin[0] - uv[1]
        m = a * (du ** 2 + dv ** 2 <= (0.5 * diameter_px + 1) ** 2)
        s = m.sum()
        if s <= 0:
            return np.array([math.nan, math.nan])
        uv = np.array([(m * (cols + origin[1])).sum() / s, (m * (rows + origin[0])).sum() / s])
    return uv


def _windows(renderer, p, direction, rate_hz, settings):
    """Noise-free window at unit photons/pixel with motion blur; uv, depth, origin."""
    g = renderer.geometry
    uv, w = g.project(p)
    side = settings.window_px
    r0, c0 = int(round(uv[1])) - side // 2, int(round(uv[0])) - side // 2
    offsets = (np.arange(settings.n_sub) + 0.5) / settings.n_sub - 0.5
    lam = np.zeros((side, side))
    for s in offsets:
        q = p + direction * settings.speed_m_s * s / rate_hz
        lam += renderer.expected_photons(q)[r0:r0 + side, c0:c0 + side]
    lam /= settings.n_sub * renderer.settings.photons_per_pixel
    i0 = renderer.gain_map[r0:r0 + side, c0:c0 + side]
    return lam, i0, uv, w, np.array([r0, c0])


def run_tracking_study(geometry, settings: TrackingStudySettings | None = None):
    """Rms position and depth error per method, noise level and frame rate.

    Parameters
    ----------
    geometry : tracking.Geometry
    settings : TrackingStudySettings, optional

    Returns
    -------
    pandas.DataFrame
        One row per (method, photons_per_pixel, frame_rate_hz): ``rms_position_m``,
        ``rms_depth_m``, ``rms_lateral_px``, ``n_failed``, ``photons_per_frame``
        (per pixel), ``blur_m`` (tracer travel per frame).
    """
    import pandas as pd

    from . import RenderSettings, Renderer, SphereFitter, refine_trackpy

    s = settings or TrackingStudySettings()
    rng = np.random.default_rng(s.seed)
    renderer = Renderer(geometry, RenderSettings(photons_per_pixel=1.0, flat_frames=0,
                                                 noise=False), rng=rng)
    fitter = SphereFitter(geometry)
    positions = _bed_positions(geometry, s.n_positions, s.window_px, rng)
    angles = rng.uniform(0, 2 * np.pi, s.n_positions)
    dirs = np.column_stack([np.zeros(s.n_positions), np.cos(angles), np.sin(angles)])
    rows = []
    for rate in s.frame_rates_hz:
        wins = [_windows(renderer, p, d, rate, s) for p, d in zip(positions, dirs)]
        for level in s.photons_per_pixel:
            photons = level * s.reference_rate_hz / rate
            err = {m: {"pos": [], "depth": [], "lat": [], "failed": 0} for m in METHODS}
            for (lam, i0, uv, w, origin), p in zip(wins, positions):
                n = s.n_realisations
                counts = rng.poisson(np.broadcast_to(lam * photons, (n,) + lam.shape))
                base = photons * i0
                data = counts / base
                att = -np.log(np.clip(data, 1e-4, None))
                start = uv + rng.normal(0, 0.3, (n, 2))
                d_px = float(geometry.apparent_diameter_px(w, uv))
                fit = fitter.fit(data, np.broadcast_to(base, data.shape).copy(),
                                 np.repeat(origin[None], n, axis=0), start,
                                 np.full(n, d_px / 2), np.median(data[:, 0], axis=1))
                found = {"model": (fit.uv_px, geometry.depth_from_apparent_diameter(
                    2 * fit.radius_px, fit.uv_px), fit.status == 0)}
                for name, func in (("centroid", _centroid), ("trackpy", refine_trackpy)):
                    uvs = np.array([func(att[k], start[k], origin, d_px) for k in range(n)])
                    depths = np.array([_moment_depth(geometry, att[k], uvs[k], origin)
                                       for k in range(n)])
                    found[name] = (uvs, depths, np.all(np.isfinite(uvs), axis=1)
                                   & np.isfinite(depths))
                for name, (uvs, depths, ok) in found.items():
                    e = err[name]
                    e["failed"] += int(np.count_nonzero(~ok))
                    if not ok.any():
                        continue
                    est = geometry.deproject(uvs[ok], depths[ok])
                    truth_uvw = geometry.project(p)
                    e["pos"] += list(np.linalg.norm(est - p, axis=1))
                    e["depth"] += list(depths[ok] - truth_uvw[1])
                    e["lat"] += list(np.linalg.norm(uvs[ok] - uv, axis=1))
            for name in METHODS:
                e = err[name]
                rows.append({
                    "method": name, "photons_per_pixel_at_reference": level,
                    "frame_rate_hz": rate, "photons_per_frame": photons,
                    "blur_m": s.speed_m_s / rate,
                    "rms_position_m": _rms(e["pos"]), "rms_depth_m": _rms(e["depth"]),
                    "rms_lateral_px": _rms(e["lat"]), "n_failed": e["failed"],
                    "n_frames": s.n_positions * s.n_realisations})
    return pd.DataFrame(rows)


def _rms(values):
    v = np.asarray(values, float)
    return float(np.sqrt(np.mean(v ** 2))) if v.size else math.nan


def plot_tracking_study(table, path):
    """Position and depth error against frame rate, one line per method and noise level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for (method, level), sub in table.groupby(["method", "photons_per_pixel_at_reference"]):
        label = f"{method}, {level:g} ph/px at ref."
        for ax, col in zip(axes, ("rms_position_m", "rms_depth_m")):
            ax.loglog(sub["frame_rate_hz"], sub[col] * 1e3, "o-", label=label)
    for ax, what in zip(axes, ("3-D position", "depth")):
        ax.set_xlabel("frame rate [1/s]")
        ax.set_ylabel(f"rms {what} error [mm]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
