"""Mean trajectories of a run's beds through their mean velocity field (the paper's measure).

The paper's drift and displacement are those of trajectories integrated through the
time-averaged velocity field (its Sec. III B), not means over individual circulations.
:func:`block_fields` accumulates the beds' field over a window of a track file (and over
``blocks`` consecutive parts of it, for standard errors by batch means);
:func:`mean_trajectories` integrates one circulation from each start of a series below
the axis, folded over ``x = +-|x0|``; :func:`mean_trajectory_differences` sets the first
case against the others.

Settings (:data:`MEAN_FIELD`) count in bed diameters; results are in SI units.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .meanfield import accumulate_field, empty_field, mean_circulation, track_velocities
from .selection import is_tracer_track

__all__ = ["MEAN_FIELD", "block_fields", "mean_trajectories", "mean_trajectory_differences"]

#: The paper's mean trajectories: grid cell and starts, in bed diameters. Cells of one bed
#: diameter hold about 200 samples each in the bed over 8 s of a 4 mm run tracked at
#: 20 Hz; the steady window is cut into ``blocks`` equal parts, each giving a field and
#: trajectories of its own, whose spread is the standard error (batch means). ``dt_s``:
#: the integration step [s]. Starts: 1 d from the wall at |x0| = R/7 ... 6R/7 (1-6 cm in
#: the paper's sphere; its Figs. 10, 11, 20 start at 3 cm and 2 mm = 1 d from the wall),
#: and at |x0| = 3R/7 from 2 to 5 d from the wall (its Fig. 12: 1, 3, 5, 7, 9 d; starts in
#: the flowing layer are refused, so the fixed bed's thickness there limits the series).
MEAN_FIELD = {"cell_diameters": 1.0, "min_count": 20, "blocks": 4, "dt_s": 1e-3,
              "x_series_fraction_of_r": tuple(k / 7 for k in range(1, 7)),
              "x_series_wall_diameters": 1.0,
              "depth_series_fraction_of_r": 3 / 7,
              "depth_series_wall_diameters": (2.0, 3.0, 4.0, 5.0)}


def block_fields(tracks, radius_m: float, bed_diameter_m: float, t_min_s: float,
                 t_max_s: float = math.inf, settings=MEAN_FIELD) -> tuple:
    """The beds' mean velocity fields over a window and over ``blocks`` parts of it.

    Parameters
    ----------
    tracks : callable returning an iterable of Track
        E.g. ``lambda: iter_tracks(path)`` (called twice: the window's end is the first
        track's last time unless ``t_max_s`` is earlier). Tracer tracks are left out.
    radius_m, bed_diameter_m : float
        Tumbler radius and bed diameter [m].
    t_min_s, t_max_s : float
        The window [s].
    settings : dict
        ``cell_diameters``, ``min_count`` and ``blocks`` of :data:`MEAN_FIELD`.

    Returns
    -------
    whole : compare.VelocityField
        The whole window's field (the sum of the blocks, ``min_count`` per cell).
    blocks : list of compare.VelocityField
    sample_times : int
        Sample times of the first bed track in the window.
    """
    R, d, k = radius_m, bed_diameter_m, settings["blocks"]
    cell = settings["cell_diameters"] * d
    t_end = min(float(next(iter(tracks())).data["t"].iloc[-1]), t_max_s)
    edges = np.linspace(t_min_s, t_end + 1e-9, k + 1)
    blocks = [empty_field(R, cell, max(1, settings["min_count"] // k)) for _ in range(k)]
    sample_times = None
    for tr in tracks():
        if is_tracer_track(tr.name):          # beds only: a tracer may differ in size
            continue
        t = tr.data["t"].to_numpy(float)
        if sample_times is None:
            sample_times = int(((t >= edges[0]) & (t < edges[-1])).sum())
        which = np.searchsorted(edges, t, side="right") - 1
        pos, vel = tr.data[["x", "y", "z"]].to_numpy(float), track_velocities(tr.data)
        for b in range(k):
            m = which == b
            if m.any():
                accumulate_field(blocks[b], pos[m], vel[m])
    whole = empty_field(R, cell, settings["min_count"])
    for f in blocks:
        whole.velocity_sum += f.velocity_sum
        whole.count += f.count
    return whole, blocks, sample_times or 0


def _folded_circulation(field, abs_x, r0, settings, omega, tolerance, paths=None, key=None):
    """Drift, displacement, period of the mean paths from ``x = -|x0|`` and ``+|x0|``
    (below the axis at distance ``r0`` from the centre), averaged over the sides that
    complete a circulation; NaN when neither does."""
    got = []
    for side in (-1.0, 1.0):
        start = [side * abs_x, 0.0, -math.sqrt(r0 * r0 - abs_x * abs_x)]
        c = mean_circulation(field, start, dt_s=settings["dt_s"], omega_rad_s=omega,
                             bed_tolerance_m_s=tolerance)
        if paths is not None and side < 0 and c["complete"]:
            paths[key] = c["path_m"]
        got.append([c["drift_m"], c["displacement_m"], c["period_s"]])
    got = np.array(got)
    ok = np.isfinite(got[:, 0])
    return got[ok].mean(axis=0) if ok.any() else np.full(3, np.nan)


def _starts(radius_m, settings):
    starts = [("x", f * radius_m, settings["x_series_wall_diameters"])
              for f in settings["x_series_fraction_of_r"]]
    return starts + [("depth", settings["depth_series_fraction_of_r"] * radius_m, w)
                     for w in settings["depth_series_wall_diameters"]]


def mean_trajectories(fields: tuple, bed_diameter_m: float, omega_rad_s: float,
                      bed_tolerance_m_s: float, settings=MEAN_FIELD):
    """Drift, displacement and period of mean paths from a series of starts below the axis.

    From each start (``settings``: a series in ``|x0|`` and one in the distance from the
    wall), one circulation of the mean path through the whole window's field gives drift,
    displacement and period, folded over ``x = +-|x0|``; the same through each block's
    field gives the standard errors. A start must be in the fixed bed (its mean velocity
    within ``bed_tolerance_m_s`` of the solid body's, as for circulations); starts within
    5 % of the sphere's section at ``r0`` are skipped.

    Parameters
    ----------
    fields : tuple
        The output of :func:`block_fields`.
    bed_diameter_m, omega_rad_s, bed_tolerance_m_s : float
        Bed diameter [m], rotation rate [rad/s], fixed-bed tolerance [m/s].
    settings : dict
        :data:`MEAN_FIELD`.

    Returns
    -------
    table : pandas.DataFrame
        Per start: ``series`` (``"x"`` or ``"depth"``), ``start_abs_x_m``,
        ``start_wall_distance_m``, the whole window's ``drift_m``, ``displacement_m``,
        ``period_s``, their standard errors over the blocks, ``blocks_complete``,
        ``blocks``, ``cells_measured``, ``cell_m``.
    paths : dict
        ``(|x0|, distance from the wall) -> path (k, 3)`` [m] of the whole window's
        field, from ``x = -|x0|``.
    """
    whole, blocks, _ = fields
    R, d = whole.radius_m, bed_diameter_m
    rows, paths = [], {}
    for series, ax, walls in _starts(R, settings):
        r0 = R - walls * d
        if ax >= 0.95 * r0:
            continue
        best = _folded_circulation(whole, ax, r0, settings, omega_rad_s, bed_tolerance_m_s,
                                   paths, key=(ax, R - r0))
        per_block = np.array([_folded_circulation(f, ax, r0, settings, omega_rad_s,
                                                  bed_tolerance_m_s) for f in blocks])
        ok = np.isfinite(per_block[:, 0])
        se = per_block[ok].std(axis=0, ddof=1) / math.sqrt(ok.sum()) if ok.sum() >= 2 \
            else np.full(3, np.nan)
        rows.append({"series": series, "start_abs_x_m": ax, "start_wall_distance_m": R - r0,
                     "drift_m": best[0], "drift_se_m": se[0],
                     "displacement_m": best[1], "displacement_se_m": se[1],
                     "period_s": best[2], "period_se_s": se[2],
                     "blocks_complete": int(ok.sum()), "blocks": len(blocks),
                     "cells_measured": int((whole.count >= whole.min_count).sum()),
                     "cell_m": whole.cell_m})
    return pd.DataFrame(rows), paths


def mean_trajectory_differences(table: pd.DataFrame, cases) -> pd.DataFrame:
    """The first case's mean paths minus each other case's, start by start.

    Parameters
    ----------
    table : pandas.DataFrame
        :func:`mean_trajectories` tables with a ``case`` column.
    cases : sequence of str
        The reference first.

    Returns
    -------
    pandas.DataFrame
        ``a, b, series, start_abs_x_m, start_wall_distance_m``, drift and displacement
        differences [m] with standard errors (in quadrature), ``displacement_ratio``.
    """
    diffs = []
    key = ["series", "start_abs_x_m", "start_wall_distance_m"]
    if not len(table):
        return pd.DataFrame(diffs)
    a = table[table["case"] == cases[0]].set_index(key)
    for n in cases[1:]:
        b = table[table["case"] == n].set_index(key)
        for idx in a.index.intersection(b.index):
            row = {"a": cases[0], "b": n, **dict(zip(key, idx))}
            for q in ("drift", "displacement"):
                row[f"{q}_difference_m"] = a.loc[idx, f"{q}_m"] - b.loc[idx, f"{q}_m"]
                row[f"{q}_difference_se_m"] = math.hypot(a.loc[idx, f"{q}_se_m"],
                                                         b.loc[idx, f"{q}_se_m"])
            row["displacement_ratio"] = a.loc[idx, "displacement_m"] / \
                b.loc[idx, "displacement_m"]
            diffs.append(row)
    return pd.DataFrame(diffs)
