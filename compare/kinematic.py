"""Synthetic tracer tracks with known truth: a kinematic model of tumbler circulations.

The model is what the per-circulation analysis assumes, written forwards, so that
tests, docs and users can check :mod:`compare.circulations` against exact answers.

Model
-----
Circulation ``k`` starts at time ``T_k`` directly below the rotation axis, in the fixed
bed, at axial position ``x_k`` and distance ``rho_k`` from the axis. Then

1. **fixed bed**: solid-body rotation on the circle of radius ``rho_k`` at ``x_k``, from
   the azimuth ``theta = 0`` (measured from below the axis, in the sense of rotation, as
   :func:`tumblerlab.frame.angle_from_below_axis`) up to ``theta_in``, where the circle
   meets the free surface. The surface is the plane ``z = h + y tan(beta)`` through the
   flat fill level ``h`` at ``y = 0``, tilted by the dynamic angle of repose ``beta``
   (rising on the ``+y`` side where the bed rises);
2. **flowing layer**: a pass from the entry point on the circle ``rho_k`` to the exit
   point on the circle ``rho_(k+1)`` (both on the surface), at constant speed along the
   straight chord, dipping ``layer_depth * sin(pi s)`` below the surface, while the axial
   position follows the prescribed curve
   ``x = x_k + sign(x_k) * (drift_k * s + curvature_k * sin(pi s))``, ``s`` in [0, 1]
   running linearly in time;
3. **fixed bed** again on the circle ``rho_(k+1)`` at ``x_(k+1) = x_k + sign(x_k) drift_k``
   until ``theta = 0``: the start of circulation ``k + 1``.

The truth follows in closed form: drift ``drift_k``; displacement the extreme poleward
offset of the axial curve (the largest in magnitude, signed); period, time in the flowing
layer and path length in the flowing layer (a 20,000-segment polyline, relative error < 1e-8).

The track starts ``lead_in_rad`` of bed rotation before the first start (a fragment that
is not a circulation) and ends ``trailing_fraction`` of a period after the last complete
circulation (a partial circulation that must be flagged, not counted).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from tumblerlab.frame import poleward_sign
from tumblerlab.sphere import fill_level_z
from tumblerlab.trackfile import FLAG_LOST, Track, TrackMetadata, write_track

__all__ = ["KinematicTrack", "kinematic_track", "kinematic_metadata", "curve_extremum"]


@dataclass
class KinematicTrack:
    """A synthetic track and its truth.

    Attributes
    ----------
    t_s : ndarray of shape (N,)
        Sample times [s].
    positions_m : ndarray of shape (N, 3)
        Positions [m] in the tumbler frame (NaN where lost).
    flags : ndarray of shape (N,), uint8
        :data:`tumblerlab.trackfile.FLAG_LOST` where a sample is lost.
    truth : pandas.DataFrame
        One row per complete circulation: ``start_time_s``, ``start_x_m``,
        ``start_rho_m``, ``start_depth_m``, ``start_wall_distance_m``, ``period_s``,
        ``flowing_time_s``, ``drift_m``, ``displacement_m``, ``path_length_m``.
    meta : TrackMetadata
    velocities_m_s : ndarray of shape (N, 3) or None
        Exact velocities [m/s] when asked for.
    """

    t_s: np.ndarray
    positions_m: np.ndarray
    flags: np.ndarray
    truth: pd.DataFrame
    meta: TrackMetadata
    velocities_m_s: np.ndarray | None = None

    def columns(self) -> dict:
        """Columns for :func:`tumblerlab.trackfile.write_track`."""
        p = self.positions_m
        cols = {"t": self.t_s, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}
        if np.any(self.flags):
            cols["flags"] = self.flags
        if self.velocities_m_s is not None:
            v = self.velocities_m_s
            cols.update(vx=v[:, 0], vy=v[:, 1], vz=v[:, 2])
        return cols

    def to_track(self, name: str = "kinematic") -> Track:
        """The track as a :class:`tumblerlab.trackfile.Track` (no file needed)."""
        units = {"t": "s", "x": "m", "y": "m", "z": "m", "flags": "1", "vx": "m/s",
                 "vy": "m/s", "vz": "m/s"}
        return Track(name=name, data=pd.DataFrame(self.columns()), meta=self.meta, units=units)

    def write(self, path, name: str = "kinematic", mode: str = "w"):
        """Write the track to a track file."""
        write_track(path, name, self.columns(), self.meta, mode=mode)


def kinematic_metadata(*, source="simulation", wall_kind="smooth", radius_m=0.07,
                       fill_fraction=0.3, omega_rad_s=np.pi / 2, label="") -> TrackMetadata:
    """Metadata of a synthetic case (2 mm cellulose-acetate bed, 3 mm tracer)."""
    return TrackMetadata(
        source=source, wall_kind=wall_kind,
        wall_particle_diameter_m=0.0 if wall_kind == "smooth" else 2e-3,
        tumbler_radius_m=radius_m, fill_fraction=fill_fraction, omega_rad_s=omega_rad_s,
        bed_particle_diameter_m=2e-3, bed_particle_density_kg_m3=1308.0,
        tracer_diameter_m=3e-3, tracer_density_kg_m3=1308.0, label=label,
        producer="compare.kinematic", extra={"synthetic": 1})


def curve_extremum(drift_m, curvature_m):
    """Extreme of ``f(s) = drift s + curvature sin(pi s)`` on [0, 1], largest in magnitude.

    Parameters
    ----------
    drift_m, curvature_m : ndarray
        Coefficients [m] of the axial curve (broadcast together).

    Returns
    -------
    ndarray
        ``f`` at its extremum of largest magnitude [m] (signed).
    """
    d, a = np.broadcast_arrays(np.asarray(drift_m, float), np.asarray(curvature_m, float))
    best = d.copy()                       # f(1) = drift; f(0) = 0 never wins
    with np.errstate(divide="ignore", invalid="ignore"):
        c = -d / (a * np.pi)
    interior = (a != 0) & (np.abs(c) <= 1)
    s = np.arccos(np.clip(np.where(interior, c, 0.0), -1, 1)) / np.pi
    f = d * s + a * np.sin(np.pi * s)
    take = interior & (np.abs(f) > np.abs(best))
    return np.where(take, f, best)


def _entry_exit(rho, h, beta):
    """Azimuths (from below the axis) where the circle ``rho`` meets the surface."""
    c = -h * np.cos(beta) / rho
    if np.any(np.abs(c) >= 1):
        raise ValueError("kinematic_track: every circle of the fixed bed must cut the free "
                         f"surface; got radii {np.min(rho):.4g}..{np.max(rho):.4g} m for a "
                         f"surface at z = {h:.4g} m")
    a = np.arccos(c)
    return beta + a, beta - a


def _point(rho, theta):
    """(y, z) of azimuth ``theta`` from below the axis on the circle ``rho``."""
    return rho * np.sin(theta), -rho * np.cos(theta)


def _broadcast(value, n, name):
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy() if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"kinematic_track: '{name}' must be a scalar or have {n} values; "
                         f"got shape {arr.shape}")
    return arr


def kinematic_track(n_circulations: int, *, radius_m=0.07, fill_fraction=0.3,
                    omega_rad_s=np.pi / 2, dynamic_angle_rad=np.deg2rad(30.0),
                    start_x_m=-0.03, start_rho_m=None, wall_gap_m=2e-3,
                    drift_m=2e-3, curvature_m=6e-3, flow_speed_m_s=0.25, layer_depth_m=4e-3,
                    sample_rate_hz=100.0, t_offset_s=0.0, lead_in_rad=0.4,
                    trailing_fraction=0.5, noise_m=0.0, lost_intervals_s=(),
                    velocities=False, meta: TrackMetadata | None = None,
                    rng=None) -> KinematicTrack:
    """Generate a tracer track of ``n_circulations`` complete circulations with known truth.

    Parameters
    ----------
    n_circulations : int
        Number of complete circulations (the track holds one more, partial).
    radius_m, fill_fraction, omega_rad_s : float
        Tumbler radius [m], volume fill fraction, rotation rate [rad/s] about ``+x``.
    dynamic_angle_rad : float
        Tilt ``beta`` of the free surface [rad].
    start_x_m : float
        Axial position [m] of the first start (its sign sets the poleward direction).
    start_rho_m : float or array_like of shape (n_circulations + 2,), optional
        Distance [m] from the axis at each start (the last two belong to the partial
        circulation). Default: ``wall_gap_m`` inside the sphere wall at ``start_x_m``.
    drift_m, curvature_m : float or array_like of shape (n_circulations + 1,)
        Poleward drift [m] and curvature amplitude [m] of each circulation's axial curve.
    flow_speed_m_s : float
        Speed [m/s] along the chord of the flowing layer.
    layer_depth_m : float
        Largest depth [m] of the flowing-layer path below the surface.
    sample_rate_hz : float
        Sample rate [Hz]; samples at ``t_offset_s + i / sample_rate_hz``.
    t_offset_s : float
        Time [s] of the first sample (shifts the sampling against the motion).
    lead_in_rad : float
        Bed rotation [rad] before the first start.
    trailing_fraction : float
        Fraction of a period sampled after the last complete circulation.
    noise_m : float
        Standard deviation [m] of Gaussian noise added to every coordinate.
    lost_intervals_s : sequence of (float, float)
        Time intervals [s] whose samples are lost (NaN, flagged).
    velocities : bool
        Also record the exact velocities ``vx, vy, vz`` [m/s] (as a DEM does; a central
        difference over 1 microsecond of the analytic path, without noise).
    meta : TrackMetadata, optional
        Metadata; default :func:`kinematic_metadata` with the geometry above.
    rng : numpy.random.Generator or int, optional
        Randomness of the noise.

    Returns
    -------
    KinematicTrack
    """
    n = int(n_circulations)
    if n < 0:
        raise ValueError("kinematic_track: n_circulations must be >= 0")
    rng = np.random.default_rng(rng)
    h = fill_level_z(fill_fraction, radius_m)
    beta = float(dynamic_angle_rad)
    drift = _broadcast(drift_m, n + 1, "drift_m")
    curv = _broadcast(curvature_m, n + 1, "curvature_m")
    sign = float(poleward_sign(start_x_m)) or 1.0
    x_start = start_x_m + sign * np.concatenate([[0.0], np.cumsum(drift)])   # (n + 2,)
    if start_rho_m is None:
        rho = np.sqrt(np.maximum((radius_m - wall_gap_m) ** 2 - x_start ** 2, 0.0))
    else:
        rho = _broadcast(start_rho_m, n + 2, "start_rho_m")
    if np.any(x_start ** 2 + rho ** 2 >= radius_m ** 2):
        raise ValueError("kinematic_track: a start point lies outside the sphere")
    th_in, _ = _entry_exit(rho[:-1], h, beta)
    _, th_out = _entry_exit(rho[1:], h, beta)
    y_in, z_in = _point(rho[:-1], th_in)
    y_out, z_out = _point(rho[1:], th_out)
    chord = np.hypot(y_out - y_in, z_out - z_in)
    t_bed1 = th_in / omega_rad_s
    t_flow = chord / flow_speed_m_s
    t_bed2 = -th_out / omega_rad_s
    if np.any(t_bed2 <= 0):
        raise ValueError("kinematic_track: the flowing layer must end on the -y side (th_out < 0)")
    period = t_bed1 + t_flow + t_bed2
    t0 = t_offset_s + lead_in_rad / omega_rad_s
    starts = t0 + np.concatenate([[0.0], np.cumsum(period)])                 # (n + 2,)
    t_end = starts[n] + trailing_fraction * period[n]
    n_samples = int(np.floor((t_end - t_offset_s) * sample_rate_hz)) + 1
    t = t_offset_s + np.arange(n_samples) / sample_rate_hz

    geo = dict(x_start=x_start, rho=rho, th_in=th_in, th_out=th_out, y_in=y_in, z_in=z_in,
               y_out=y_out, z_out=z_out, t_bed1=t_bed1, t_flow=t_flow, starts=starts,
               drift=drift, curv=curv, sign=sign, beta=beta, depth=layer_depth_m,
               omega=omega_rad_s)
    pos = _positions(t, geo)
    vel = None
    if velocities:
        h = 1e-6
        vel = (_positions(t + h, geo) - _positions(t - h, geo)) / (2 * h)
    path = np.array([_flow_path_length(geo, k) for k in range(n)])

    if noise_m > 0:
        pos = pos + rng.normal(0.0, noise_m, pos.shape)
    flags = np.zeros(n_samples, np.uint8)
    for lo, hi in lost_intervals_s:
        lost = (t >= lo) & (t <= hi)
        flags[lost] |= FLAG_LOST
        pos[lost] = np.nan
        if vel is not None:
            vel[lost] = np.nan

    r_start = np.sqrt(x_start[:n] ** 2 + rho[:n] ** 2)
    truth = pd.DataFrame({
        "start_time_s": starts[:n], "start_x_m": x_start[:n], "start_rho_m": rho[:n],
        "start_depth_m": h + rho[:n], "start_wall_distance_m": radius_m - r_start,
        "period_s": period[:n], "flowing_time_s": t_flow[:n], "drift_m": drift[:n],
        "displacement_m": curve_extremum(drift[:n], curv[:n]), "path_length_m": path,
    })
    if meta is None:
        meta = kinematic_metadata(radius_m=radius_m, fill_fraction=fill_fraction,
                                  omega_rad_s=omega_rad_s)
    return KinematicTrack(t_s=t, positions_m=pos, flags=flags, truth=truth, meta=meta,
                          velocities_m_s=vel)


def _flow_xyz(geo, k, s):
    """Position in the flowing layer of circulation ``k`` at progress ``s`` in [0, 1]."""
    beta = geo["beta"]
    y = geo["y_in"][k] + s * (geo["y_out"][k] - geo["y_in"][k])
    z = geo["z_in"][k] + s * (geo["z_out"][k] - geo["z_in"][k])
    dip = geo["depth"] * np.sin(np.pi * s)
    y = y + dip * np.sin(beta)          # the surface normal (−sin beta, cos beta) points up
    z = z - dip * np.cos(beta)
    x = geo["x_start"][k] + geo["sign"] * (geo["drift"][k] * s
                                           + geo["curv"][k] * np.sin(np.pi * s))
    return x, y, z


def _flow_path_length(geo, k, n_points=20_001):
    s = np.linspace(0.0, 1.0, n_points)
    x, y, z = _flow_xyz(geo, k, s)
    return float(np.sum(np.sqrt(np.diff(x) ** 2 + np.diff(y) ** 2 + np.diff(z) ** 2)))


def _positions(t, geo):
    starts, omega = geo["starts"], geo["omega"]
    k = np.searchsorted(starts, t, side="right") - 1        # -1: lead-in
    pos = np.empty((t.size, 3))
    lead = k < 0
    theta = (t[lead] - starts[0]) * omega                   # negative
    pos[lead, 0] = geo["x_start"][0]
    pos[lead, 1], pos[lead, 2] = _point(geo["rho"][0], theta)
    kk = np.maximum(k, 0)
    tau = t - starts[kk]
    phase1 = ~lead & (tau < geo["t_bed1"][kk])
    phase2 = ~lead & ~phase1 & (tau < geo["t_bed1"][kk] + geo["t_flow"][kk])
    phase3 = ~lead & ~phase1 & ~phase2
    i = kk[phase1]
    pos[phase1, 0] = geo["x_start"][i]
    pos[phase1, 1], pos[phase1, 2] = _point(geo["rho"][i], tau[phase1] * omega)
    i = kk[phase2]
    s = (tau[phase2] - geo["t_bed1"][i]) / geo["t_flow"][i]
    pos[phase2, 0], pos[phase2, 1], pos[phase2, 2] = _flow_xyz(geo, i, s)
    i = kk[phase3]
    theta = geo["th_out"][i] + (tau[phase3] - geo["t_bed1"][i] - geo["t_flow"][i]) * omega
    pos[phase3, 0] = geo["x_start"][i + 1]
    pos[phase3, 1], pos[phase3, 2] = _point(geo["rho"][i + 1], theta)
    return pos
