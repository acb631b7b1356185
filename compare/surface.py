"""The free surface, the dynamic angle of repose and the flowing layer's topography.

Three measures of the bed's shape, from plain arrays (no run-file internals):

- :func:`surface_profile`: the free surface ``z(y)`` at the equator from snapshots of the
  whole bed (positions and radii), and a straight-line fit of its slope per snapshot;
- :func:`angle_of_repose`: means and bootstrap intervals of the angle, from block means of
  a centre-of-mass angle series and the per-snapshot line fits;
- :func:`layer_topography`: the flowing layer's surface (0.3 iso-compacity) and its
  boundary with the fixed bed (``v_y = 0``) in three planes across the tumbler, from a
  mean velocity field (the paper's Fig. 13); :func:`layer_thickness_summary` condenses it.

Lengths in m, angles in rad unless a name says ``_deg``; tumbler frame (docs/conventions.md).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd

from .stats import bootstrap_ci

__all__ = ["surface_profile", "block_means", "angle_of_repose", "layer_topography",
           "layer_thickness_summary"]


def surface_profile(frames, bed_diameter_m: float, radius_m: float):
    """Free-surface profile ``z(y)`` at the equator and the slope angle of each snapshot.

    The profile is the top ``z + r`` of the highest particle in bins of ``y`` one bed
    diameter wide, among particles with ``|x| < d``, averaged over the snapshots (mean and
    the standard error across snapshots; a bin counts where at least half the snapshots
    have a particle in it). The angle of a snapshot is the arctangent of a straight line
    fitted to its bin tops over the central part of the surface, away from the wall by
    2 d (at least 3 bins).

    Parameters
    ----------
    frames : iterable of (ndarray of shape (N, 3), ndarray of shape (N,))
        Positions [m] and radii [m] of the whole bed at each snapshot.
    bed_diameter_m, radius_m : float
        Bed diameter ``d`` and tumbler radius ``R`` [m].

    Returns
    -------
    profile : pandas.DataFrame
        ``y_m, z_top_mean_m, z_top_se_m, snapshots``.
    fit_angles_rad : ndarray
        The line fit's angle per snapshot (those with enough bins).
    """
    d, R = bed_diameter_m, radius_m
    edges = np.arange(-R, R + d, d)
    frames = list(frames)
    tops = np.full((len(frames), len(edges) - 1), np.nan)
    for k, (p, radii) in enumerate(frames):
        m = np.abs(p[:, 0]) < d
        b = np.digitize(p[m, 1], edges) - 1
        top = p[m, 2] + radii[m]
        for j in range(len(edges) - 1):
            sel = top[b == j]
            if sel.size:
                tops[k, j] = sel.max()
    centres = 0.5 * (edges[1:] + edges[:-1])
    count = np.sum(np.isfinite(tops), axis=0)
    ok = count >= max(1, len(frames) // 2)
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.filterwarnings("ignore", "Mean of empty slice", RuntimeWarning)
        warnings.filterwarnings("ignore", "Degrees of freedom", RuntimeWarning)
        mean = np.nanmean(np.where(ok, tops, np.nan), axis=0) if len(frames) else \
            np.full(len(centres), np.nan)
        se = np.nanstd(tops, axis=0, ddof=1) / np.sqrt(np.maximum(count, 1))
        inner = np.abs(centres) < (np.sqrt(max(R ** 2 - np.nanmean(mean[ok]) ** 2, 0))
                                   - 2 * d) if ok.any() else np.zeros(len(centres), bool)
    prof = pd.DataFrame({"y_m": centres, "z_top_mean_m": mean, "z_top_se_m": se,
                         "snapshots": count})
    fit_angles = []
    for k in range(len(frames)):
        yy, zz = centres[inner], tops[k, inner]
        g = np.isfinite(zz)
        if g.sum() >= 3:
            fit_angles.append(math.atan(np.polyfit(yy[g], zz[g], 1)[0]))
    return prof, np.array(fit_angles)


def block_means(t_s, values, block_s: float = 0.5) -> np.ndarray:
    """Means of ``values`` over blocks ``floor(t / block_s)`` of time, in time order."""
    t = np.asarray(t_s, float)
    return pd.Series(np.asarray(values, float)).groupby(np.floor(t / block_s)).mean() \
        .to_numpy()


def angle_of_repose(com_blocks_rad, fit_angles_rad, rng, *, snapshots: int,
                    n_resamples=2000) -> dict:
    """The dynamic angle of repose: means and bootstrap intervals of two measures.

    Parameters
    ----------
    com_blocks_rad : array_like
        Block means [rad] of a centre-of-mass angle series (:func:`block_means`).
    fit_angles_rad : array_like
        Line-fit angles [rad], one per snapshot (:func:`surface_profile`).
    rng : numpy.random.Generator
    snapshots : int
        Snapshots of the profile (reported).
    n_resamples : int

    Returns
    -------
    dict
        ``angle_com_deg, angle_fit_deg, snapshots, blocks`` and
        ``angle_{com,fit}_ci_{low,high}_deg`` (NaN below two values).
    """
    com, fit = np.asarray(com_blocks_rad, float), np.asarray(fit_angles_rad, float)
    ang = {"angle_com_deg": float(np.degrees(com.mean())) if len(com) else np.nan,
           "angle_fit_deg": float(np.degrees(np.mean(fit))) if len(fit) else np.nan,
           "snapshots": int(snapshots), "blocks": len(com)}
    for key, vals in (("com", com), ("fit", fit)):
        if len(vals) >= 2:
            lo, hi = bootstrap_ci(np.degrees(vals), rng=rng, n_resamples=n_resamples)
        else:
            lo = hi = np.nan
        ang[f"angle_{key}_ci_low_deg"], ang[f"angle_{key}_ci_high_deg"] = lo, hi
    return ang


def _crossing(z, values, downward=True, last=True) -> float:
    """Height where ``values`` (finite ones, ordered by ``z``) changes from > 0 to <= 0
    going up (``downward``), interpolated; the highest such (``last``) or the lowest."""
    ok = np.isfinite(values)
    z, v = np.asarray(z)[ok], np.asarray(values)[ok]
    if len(v) < 2:
        return math.nan
    idx = np.nonzero((v[:-1] > 0) & (v[1:] <= 0))[0] if downward else \
        np.nonzero((v[:-1] <= 0) & (v[1:] > 0))[0]
    if not len(idx):
        return math.nan
    k = idx[-1] if last else idx[0]
    return float(z[k] + (z[k + 1] - z[k]) * v[k] / (v[k] - v[k + 1]))


def layer_topography(field, sample_times: int, bed_diameter_m: float, *,
                     planes_fraction_of_r=(0.5, 0.0, -0.5),
                     surface_compacity=0.3) -> pd.DataFrame:
    """The flowing layer's upper and lower boundaries across the tumbler (the paper's Fig. 13).

    In the planes ``y = f R`` (upstream +R/2, the axis, downstream -R/2), per column of
    cells along ``x``: the free surface is where the time-averaged solid fraction (samples
    times a bed's volume over sample times times the cell's volume) falls through
    ``surface_compacity`` going up (the paper's 0.3 iso-compacity contour), and the
    boundary with the fixed bed is where the out-of-plane velocity ``v_y`` changes from
    the fixed bed's positive sign to the layer's negative one (the paper's ``v_y = 0``),
    both interpolated linearly between cell centres.

    Parameters
    ----------
    field : compare.VelocityField
        The beds' mean velocity field (every bed tracked).
    sample_times : int
        Number of sample times that went into it.
    bed_diameter_m : float
        Bed diameter [m] (a bed's volume).

    Returns
    -------
    pandas.DataFrame
        ``y_plane_m, x_m, surface_z_m, boundary_z_m, thickness_m`` (vertical), NaN where a
        column has no such crossing.
    """
    R, d = field.radius_m, bed_diameter_m
    c = field.cell_centres_m()
    bead = math.pi / 6 * d ** 3
    phi = field.count * bead / (max(sample_times, 1) * field.cell_m ** 3)
    vy = field.mean_velocity_m_s[..., 1]
    rows = []
    for f in planes_fraction_of_r:
        j = int(np.argmin(np.abs(c - f * R)))   # the cells' plane nearest y = f R
        for i, x in enumerate(c):
            col_phi, col_vy = phi[i, j, :], vy[i, j, :]
            z_top = _crossing(c, col_phi - surface_compacity, downward=True, last=True)
            below = c < (z_top if np.isfinite(z_top) else -np.inf)
            z_low = _crossing(c[below], col_vy[below], downward=True, last=True) \
                if below.sum() >= 2 else math.nan
            rows.append({"y_plane_m": float(c[j]), "x_m": float(x), "surface_z_m": z_top,
                         "boundary_z_m": z_low, "thickness_m": z_top - z_low})
    return pd.DataFrame(rows)


def layer_thickness_summary(topo: pd.DataFrame, radius_m: float) -> pd.DataFrame:
    """Layer thickness per case and plane at the equator and near the wall (``|x| = 5R/7``).

    Parameters
    ----------
    topo : pandas.DataFrame
        :func:`layer_topography` rows with a ``case`` column.
    radius_m : float
        Tumbler radius [m].

    Returns
    -------
    pandas.DataFrame
        ``case, y_plane_m, thickness_equator_m, thickness_abs_x_5R7_m`` (interpolated
        along ``x``; the second the mean of the two sides).
    """
    rows = []
    for (n, y), g in topo.groupby(["case", "y_plane_m"], sort=False):
        g = g[np.isfinite(g["thickness_m"])]
        if len(g) < 2:
            continue
        x, th = g["x_m"].to_numpy(), g["thickness_m"].to_numpy()
        near = 5 / 7 * radius_m
        side = [np.interp(sgn * near, x, th, left=np.nan, right=np.nan) for sgn in (-1, 1)]
        rows.append({"case": n, "y_plane_m": y,
                     "thickness_equator_m": float(np.interp(0.0, x, th)),
                     "thickness_abs_x_5R7_m": float(np.nanmean(side))
                     if np.isfinite(side).any() else np.nan})
    return pd.DataFrame(rows)
