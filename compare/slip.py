"""How well the fixed bed turns with the tumbler: its slip at the wall.

A smooth wall lets the bed slip (the paper's Sec. IV: "the beads slide on the smooth
wall"), a rough one drags it along. The measure is the ratio of the bed's azimuthal
velocity to the solid body's, ``v_theta / (omega rho)``, in the fixed bed directly below
the rotation axis (``|y| < d``, ``z < 0``), in layers of distance from the wall
(``R - |r|``, :func:`compare.selection.wall_distance_m`, the distance a
:class:`compare.StartSelection` selects starts by). 1 is
solid-body rotation; a smooth wall's layer touching it turns slower.

All lengths in m, times in s, angular velocity in rad/s, in the tumbler frame
(``docs/conventions.md``: the tumbler turns at ``+omega`` about ``x``).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError

from .meanfield import track_velocities
from .selection import wall_distance_m

__all__ = ["WALL_LAYERS_D", "wall_slip"]

#: Layers of distance from the wall, in bed diameters: touching the wall, the next one and
#: a half, and the rest (which reaches up into the flowing layer).
WALL_LAYERS_D = (("wall layer (< 1.5 d)", 0.0, 1.5), ("1.5 d - 3 d", 1.5, 3.0),
                 ("> 3 d (reaches the flowing layer)", 3.0, math.inf))


def wall_slip(tracks, radius_m: float, omega_rad_s: float, bed_diameter_m: float, *,
              t_min_s=0.0, t_max_s=math.inf, layers_d=WALL_LAYERS_D) -> pd.DataFrame:
    """The bed's rotation relative to the solid body's, below the axis, by wall distance.

    Parameters
    ----------
    tracks : iterable of Track
        Tracks (``tumblerlab.trackfile.iter_tracks``); velocities are the recorded
        ``vx, vy, vz`` or differences of the positions (:func:`track_velocities`).
    radius_m, omega_rad_s, bed_diameter_m : float
        Tumbler radius [m], angular velocity [rad/s] (> 0) and bed diameter ``d`` [m].
    t_min_s, t_max_s : float
        Samples with ``t_min_s <= t < t_max_s`` count (discard the spin-up).
    layers_d : sequence of (name, low, high)
        Layers of distance from the wall ``R - |r|``, in bed diameters.

    Returns
    -------
    pandas.DataFrame
        One row per layer: ``layer, samples, mean_ratio, median_ratio`` (NaN without
        samples).
    """
    if not omega_rad_s > 0 or not radius_m > 0 or not bed_diameter_m > 0:
        raise TumblerError("wall slip: radius_m, omega_rad_s and bed_diameter_m must be > 0 "
                           f"(got {radius_m}, {omega_rad_s}, {bed_diameter_m})")
    d = bed_diameter_m
    ratios = {name: [] for name, _, _ in layers_d}
    for tr in tracks:
        c = tr.data
        t, x, y, z = (c[k].to_numpy(float) for k in ("t", "x", "y", "z"))
        keep = (t >= t_min_s) & (t < t_max_s) & (np.abs(y) < d) & (z < 0)
        if not keep.any():
            continue
        v = track_velocities(c)[keep]
        yk, zk = y[keep], z[keep]
        rho2 = yk ** 2 + zk ** 2
        ratio = (yk * v[:, 2] - zk * v[:, 1]) / (omega_rad_s * rho2)
        wall_m = wall_distance_m(x[keep], yk, zk, radius_m)
        for name, lo, hi in layers_d:
            in_layer = (wall_m >= lo * d) & (wall_m < hi * d) & np.isfinite(ratio)
            ratios[name].append(ratio[in_layer])
    rows = []
    for name, _, _ in layers_d:
        r = np.concatenate(ratios[name]) if ratios[name] else np.zeros(0)
        rows.append({"layer": name, "samples": int(r.size),
                     "mean_ratio": float(r.mean()) if r.size else math.nan,
                     "median_ratio": float(np.median(r)) if r.size else math.nan})
    return pd.DataFrame(rows)
