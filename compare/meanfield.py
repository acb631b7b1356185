"""Mean velocity field of many tracks, and the mean trajectories through it.

The reference study (d'Ortona et al. 2015, Sec. III B) characterises a wall by *mean*
trajectories: the time-averaged velocity field of the bed, measured on a cubic grid, is
integrated with a second-order Runge-Kutta scheme from a start in the fixed bed below the
axis, and the drift and displacement are those of that path over one circulation. This
module does the same from track files, so that a simulation's numbers can be set beside the
paper's on its own terms (the means over individual circulations, which is what a tracer
experiment measures, are in :mod:`compare.circulations`).

- :func:`accumulate_field` / :func:`field_from_tracks`: number-weighted mean velocity per
  grid cell over the samples of many tracks in a time window;
- :class:`VelocityField`: the grid; :meth:`VelocityField.velocity_at` interpolates
  trilinearly over the cells holding enough samples (normalised over the valid corners);
- :func:`mean_circulation`: integrates from a start until the path passes below the axis
  again (one circulation) and returns its drift, displacement and period.

All lengths in m, velocities in m/s, in the tumbler frame (``docs/conventions.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from tumblerlab.errors import TumblerError


@dataclass
class VelocityField:
    """Time-averaged velocity on a cubic grid covering the sphere.

    Attributes
    ----------
    radius_m : float
        Tumbler radius R; the grid spans [-R, R] on every axis.
    cell_m : float
        Edge of a grid cell.
    velocity_sum : ndarray, shape (n, n, n, 3)
        Sum of the sampled velocities per cell [m/s].
    count : ndarray, shape (n, n, n)
        Samples per cell.
    min_count : int
        Fewest samples for a cell to count as measured.
    """

    radius_m: float
    cell_m: float
    velocity_sum: np.ndarray
    count: np.ndarray
    min_count: int = 20

    @property
    def shape(self) -> tuple:
        return self.count.shape

    @property
    def mean_velocity_m_s(self) -> np.ndarray:
        """Mean velocity per cell, NaN where fewer than ``min_count`` samples."""
        with np.errstate(invalid="ignore", divide="ignore"):
            v = self.velocity_sum / self.count[..., None]
        v[self.count < self.min_count] = np.nan
        return v

    def cell_centres_m(self) -> np.ndarray:
        """Centre coordinate of the cells along one axis (the same on all three)."""
        return -self.radius_m + (np.arange(self.shape[0]) + 0.5) * self.cell_m

    def velocity_at(self, points_m) -> np.ndarray:
        """Interpolated mean velocity at ``points_m`` (shape (k, 3)); NaN outside the data.

        Trilinear between cell centres, over the corners that hold at least ``min_count``
        samples (their weights renormalised), so that the field reaches the edges of the
        bed (the wall, the free surface); NaN where no corner is measured.
        """
        pts = np.ascontiguousarray(np.atleast_2d(points_m), dtype=np.float64)
        out = np.empty_like(pts)
        mean = np.ascontiguousarray(np.nan_to_num(self.mean_velocity_m_s))
        valid = np.ascontiguousarray(self.count >= self.min_count)
        for k in range(len(pts)):
            out[k] = _interpolate(mean, valid, self.radius_m, self.cell_m, pts[k])
        return out


def empty_field(radius_m: float, cell_m: float, min_count: int = 20) -> VelocityField:
    """A field with no samples yet, cells of ``cell_m`` over [-R, R]^3."""
    if not (radius_m > 0 and 0 < cell_m <= radius_m):
        raise TumblerError(f"mean field: cell_m = {cell_m!r} for radius_m = {radius_m!r}: "
                           f"expected 0 < cell_m <= radius_m")
    n = int(math.ceil(2 * radius_m / cell_m))
    return VelocityField(float(radius_m), float(cell_m), np.zeros((n, n, n, 3)),
                         np.zeros((n, n, n), np.int64), int(min_count))


def accumulate_field(field: VelocityField, pos_m, vel_m_s) -> None:
    """Add samples (positions and velocities, shape (k, 3)) to ``field`` in place."""
    pos = np.ascontiguousarray(pos_m, dtype=np.float64)
    vel = np.ascontiguousarray(vel_m_s, dtype=np.float64)
    if pos.shape != vel.shape or pos.ndim != 2 or pos.shape[1] != 3:
        raise TumblerError(f"mean field: positions {pos.shape} and velocities {vel.shape}: "
                           f"expected two (k, 3) arrays")
    _accumulate(field.velocity_sum, field.count, field.radius_m, field.cell_m, pos, vel)


def track_velocities(data) -> np.ndarray:
    """A track's velocities: the recorded ``vx, vy, vz`` or, without them, differences.

    ``data`` is a track's table (``t, x, y, z`` and optionally ``vx, vy, vz``). Central
    differences of the positions (one-sided at the ends) stand in for velocities that a
    track does not hold (an X-ray track).
    """
    cols = ("vx", "vy", "vz")
    if all(c in data.columns for c in cols):
        v = data[list(cols)].to_numpy(float)
        if np.isfinite(v).all():
            return v
    t = data["t"].to_numpy(float)
    p = data[["x", "y", "z"]].to_numpy(float)
    if len(t) < 2:
        return np.full_like(p, np.nan)
    return np.gradient(p, t, axis=0)


def field_from_tracks(tracks, radius_m: float, cell_m: float, *, t_min_s=0.0,
                      t_max_s=math.inf, min_count=20) -> VelocityField:
    """The mean velocity field of the samples of ``tracks`` with ``t_min_s <= t < t_max_s``.

    Parameters
    ----------
    tracks : iterable of Track
        Tracks (``tumblerlab.trackfile.iter_tracks``), e.g. every bed of a simulation.
    radius_m, cell_m : float
        Tumbler radius and grid cell edge [m].
    t_min_s, t_max_s : float
        Time window [s] (discard the spin-up).
    min_count : int
        Fewest samples for a measured cell.
    """
    field = empty_field(radius_m, cell_m, min_count)
    for tr in tracks:
        d = tr.data
        t = d["t"].to_numpy(float)
        keep = (t >= t_min_s) & (t < t_max_s)
        if keep.sum() == 0:
            continue
        vel = track_velocities(d)[keep]
        pos = d[["x", "y", "z"]].to_numpy(float)[keep]
        ok = np.isfinite(vel).all(axis=1) & np.isfinite(pos).all(axis=1)
        accumulate_field(field, pos[ok], vel[ok])
    return field


def mean_circulation(field: VelocityField, start_m, *, dt_s=1e-3, max_time_s=60.0,
                     omega_rad_s=None, bed_tolerance_m_s=None) -> dict:
    """One circulation of the mean path from ``start_m`` (in the fixed bed below the axis).

    The path is integrated with the midpoint (second-order Runge-Kutta) rule until it
    next passes below the axis (``y`` crossing 0 toward +y with ``z < 0``: a start is on
    ``y = 0`` moving toward +y with the bed, so the path first has to come round through
    the flowing layer, which takes it to ``y < 0``). Drift is the poleward change of ``x`` over the
    circulation, displacement the poleward offset of largest magnitude on the way (signed),
    as for individual circulations (:mod:`compare.circulations`).

    With ``omega_rad_s`` and ``bed_tolerance_m_s`` the start must be in the fixed bed:
    its mean velocity within ``bed_tolerance_m_s`` of the solid body's ``omega x r``
    (near the poles a start below the axis can lie in the flowing layer, whose path would
    close after half a circulation).

    Returns
    -------
    dict
        ``start_x_m, drift_m, displacement_m, period_s, end_m``, ``complete`` and
        ``reason`` (``"complete"``, ``"left the measured field"``, ``"ran past
        max_time_s"`` or ``"start not in the fixed bed"``; the numbers are NaN unless
        complete) and ``path_m`` (the points, shape (k, 3)).
    """
    p0 = np.asarray(start_m, float)
    if p0.shape != (3,):
        raise TumblerError(f"mean circulation: start {start_m!r}: expected [x, y, z] in m")
    if omega_rad_s is not None and bed_tolerance_m_s is not None:
        v0 = field.velocity_at(p0[None, :])[0]
        solid = omega_rad_s * np.array([0.0, -p0[2], p0[1]])
        if not np.isfinite(v0).all() or np.linalg.norm(v0 - solid) > bed_tolerance_m_s:
            return {"start_x_m": float(p0[0]), "complete": False,
                    "reason": "start not in the fixed bed", "path_m": p0[None, :].copy(),
                    "drift_m": math.nan, "displacement_m": math.nan, "period_s": math.nan,
                    "end_m": p0.copy()}
    mean = np.ascontiguousarray(np.nan_to_num(field.mean_velocity_m_s))
    valid = np.ascontiguousarray(field.count >= field.min_count)
    n_max = int(math.ceil(max_time_s / dt_s))
    path = np.empty((n_max + 1, 3))
    n, status = _integrate(mean, valid, field.radius_m, field.cell_m, p0, dt_s, path)
    path = path[:n + 1]
    reasons = {1: "complete", 0: "ran past max_time_s", -1: "left the measured field"}
    out = {"start_x_m": float(p0[0]), "complete": status == 1, "reason": reasons[status],
           "path_m": path}
    if status != 1:
        out.update(drift_m=math.nan, displacement_m=math.nan, period_s=math.nan,
                   end_m=path[-1])
        return out
    pole = 1.0 if p0[0] >= 0 else -1.0     # poleward: away from x = 0, on the start's side
    dx = (path[:, 0] - p0[0]) * pole
    k = int(np.argmax(np.abs(dx)))
    out.update(drift_m=float(dx[-1]), displacement_m=float(dx[k]), period_s=n * dt_s,
               end_m=path[-1])
    return out


# ------------------------------------------------------------------ kernels

@njit(cache=True)
def _accumulate(vsum, count, radius, cell, pos, vel):
    n = count.shape[0]
    for k in range(pos.shape[0]):
        i = int(math.floor((pos[k, 0] + radius) / cell))
        j = int(math.floor((pos[k, 1] + radius) / cell))
        m = int(math.floor((pos[k, 2] + radius) / cell))
        if 0 <= i < n and 0 <= j < n and 0 <= m < n:
            count[i, j, m] += 1
            for c in range(3):
                vsum[i, j, m, c] += vel[k, c]


@njit(cache=True)
def _interpolate(mean, valid, radius, cell, p):
    """Trilinear over the measured corners (weights renormalised); NaN when none is."""
    n = valid.shape[0]
    out = np.zeros(3)
    gx = (p[0] + radius) / cell - 0.5
    gy = (p[1] + radius) / cell - 0.5
    gz = (p[2] + radius) / cell - 0.5
    i0, j0, m0 = int(math.floor(gx)), int(math.floor(gy)), int(math.floor(gz))
    fx, fy, fz = gx - i0, gy - j0, gz - m0
    wsum = 0.0
    for a in range(2):
        i = i0 + a
        wa = fx if a else 1.0 - fx
        if i < 0 or i >= n:
            continue
        for b in range(2):
            j = j0 + b
            wb = fy if b else 1.0 - fy
            if j < 0 or j >= n:
                continue
            for c in range(2):
                m = m0 + c
                wc = fz if c else 1.0 - fz
                if m < 0 or m >= n or not valid[i, j, m]:
                    continue
                w = wa * wb * wc
                wsum += w
                for q in range(3):
                    out[q] += w * mean[i, j, m, q]
    if wsum <= 1e-12:
        out[:] = np.nan
        return out
    for q in range(3):
        out[q] /= wsum
    return out


@njit(cache=True)
def _integrate(mean, valid, radius, cell, p0, dt, path):
    """Midpoint rule from ``p0``; returns (steps, status): 1 complete, 0 time, -1 left."""
    path[0] = p0
    p = p0.copy()
    for k in range(1, path.shape[0]):
        v1 = _interpolate(mean, valid, radius, cell, p)
        if math.isnan(v1[0]):
            return k - 1, -1
        mid = p + 0.5 * dt * v1
        v2 = _interpolate(mean, valid, radius, cell, mid)
        if math.isnan(v2[0]):
            return k - 1, -1
        q = p + dt * v2
        path[k] = q
        if q[2] < 0.0 and p[1] < 0.0 <= q[1]:   # back below the axis, moving up with the bed
            return k, 1
        p = q
    return path.shape[0] - 1, 0
