"""Split a tracer track into circulations and measure each one.

Definitions (the glossary in ``docs/compare.md`` repeats them)
--------------------------------------------------------------
fixed bed
    A sample moves as the solid body: its velocity relative to ``omega x r`` is below
    the *bed tolerance*. The relative velocity is measured in the frame turning with
    the tumbler (:func:`tumblerlab.frame.to_rotating_frame`), where a fixed-bed tracer is
    stationary: ``|q(t_(i+k)) - q(t_(i-k))| / (t_(i+k) - t_(i-k))`` with ``k`` samples on
    each side covering half the smoothing window (``k >= 1``). This is exactly the
    finite-difference velocity minus ``omega x r`` without the chord error of a
    difference along the arc. When the track records velocities (``vx, vy, vz``, as a DEM
    does) and no smoothing is asked for, ``|v - omega x r|`` is used directly. Default
    tolerance ``0.2 * omega * R`` (a fifth of the wall speed). Runs of either class
    shorter than ``min_run_s`` between two runs of the other class are relabelled
    (noise flicker).
flowing layer
    Every sample that is not fixed bed.
circulation
    From one start to the next. A start is where the tracer passes directly below the
    rotation axis in the fixed bed: the azimuth from below the axis
    (:func:`tumblerlab.frame.angle_from_below_axis`) increases through 0 between two
    fixed-bed samples. The start time is the zero of a straight-line fit of that azimuth
    against time (linear interpolation between the two bracketing samples when
    ``smoothing_s = 0``, otherwise a least-squares fit over the fixed-bed samples within
    ``smoothing_s`` of the crossing); the start's axial position and distance from the
    axis come from the same fit. In solid-body motion all three are exact. Of several
    crossings near one start, the start is the one the tracer climbs the bed from
    (``start_rearm_rad``, see :class:`CirculationOptions`).
start position
    ``start_x_m``; ``start_depth_m``, the depth below the free surface measured
    vertically at ``y = 0`` from the flat surface at the fill level
    (:func:`tumblerlab.sphere.fill_level_z`), i.e. ``z_fill + rho``; and
    ``start_wall_distance_m = R - |r|``.
drift
    Net axial displacement from a start to the next start, positive poleward
    (:func:`tumblerlab.frame.poleward_component` about the start's ``x``).
displacement
    The poleward axial offset from the start, of largest magnitude during the
    circulation (signed, positive poleward). An interior extremum is refined by the
    vertex of the parabola through it and its two neighbours.
time and path length in the flowing layer
    Sums over the sample intervals of the circulation that lie in the flowing layer,
    with the intervals at the entry and the exit counted half (see
    :func:`_flow_segment_weights`); the error is at most about one sample interval at
    each end.

Status of a circulation: ``complete`` (counted), ``partial`` (the track ends before the
next start), ``gap`` (a step between valid samples longer than ``max_gap_s`` inside, lost
samples included; a start may have been missed; shorter losses are bridged), ``no_flowing_layer`` (the tracer never left the bed), ``missed_start``
(two passes through the flowing layer in more than 1.6 times the track's median period
of single-pass circulations, or two climbs of the bed above ``start_rearm_rad`` with a
dip below the axis between them: a start was not seen). Only ``complete`` circulations enter
the statistics; the number of passes is in ``flowing_passes``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError
from tumblerlab.frame import (angle_from_below_axis, poleward_component, solid_body_velocity,
                              to_rotating_frame)
from tumblerlab.sphere import fill_level_z
from tumblerlab.trackfile import FLAG_LOST, Track

__all__ = ["CirculationOptions", "CirculationResult", "classify_fixed_bed",
           "split_circulations", "track_circulations", "CIRCULATION_COLUMNS", "STATUSES"]

STATUSES = ("complete", "partial", "gap", "no_flowing_layer", "missed_start")

#: Per-circulation columns (besides the track name and case metadata).
CIRCULATION_COLUMNS = (
    "index", "status", "start_time_s", "start_x_m", "start_y_m", "start_z_m", "start_rho_m",
    "start_abs_x_m", "start_depth_m", "start_wall_distance_m", "period_s", "flowing_time_s",
    "drift_m", "displacement_m", "path_length_m", "flowing_passes", "n_samples",
)


@dataclass(frozen=True)
class CirculationOptions:
    """How samples are classified and circulations found.

    Parameters
    ----------
    bed_tolerance_m_s : float, optional
        Largest speed [m/s] relative to the solid body of a fixed-bed sample. Default
        ``bed_tolerance_fraction * omega * R``.
    bed_tolerance_fraction : float
        Default tolerance as a fraction of the wall speed ``omega R`` (0.2).
    smoothing_s : float
        Width [s] of the smoothing window for noisy data (X-ray): sets the velocity
        difference span, the crossing fit and a quadratic Savitzky-Golay smoothing of the
        positions used for displacement and path length. 0 (default, right for DEM) uses
        neighbouring samples and raw positions.
    min_run_s : float, optional
        Class runs shorter than this [s] between two runs of the other class are
        relabelled. Default: 0 without smoothing, ``smoothing_s`` with it.
    max_gap_s : float, optional
        A time step longer than this [s] is a gap. Default: 5 median sample intervals.
    use_recorded_velocity : bool
        Classify with the track's ``vx, vy, vz`` columns, when present, finite and
        ``smoothing_s = 0`` (a DEM's exact velocities), instead of differences.
    start_rearm_rad : float
        Of several upward crossings of the azimuth through 0 near one start, the one
        after which the tracer climbs the bed above this angle [rad] (before crossing
        again) is the start, unless a gap or half a turn lies between them. Default 10
        degrees: a tracer sliding at the bottom of the layer as it is buried moves the
        azimuth by a few degrees (up to 5 in 4 ms DEM paths), while one in the fixed bed
        climbs to at least ``arccos(|z_fill| / rho)`` before it leaves at the surface
        (about 40 degrees at 30 % fill for ``rho = 0.36 R``).
    """

    bed_tolerance_m_s: float | None = None
    bed_tolerance_fraction: float = 0.2
    smoothing_s: float = 0.0
    min_run_s: float | None = None
    max_gap_s: float | None = None
    use_recorded_velocity: bool = True
    start_rearm_rad: float = math.radians(10.0)

    def validate(self, where="circulation options"):
        for name in ("bed_tolerance_m_s", "min_run_s", "max_gap_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise TumblerError(f"{where}: '{name}' must be a positive number; got {v!r}")
        if not (math.isfinite(self.smoothing_s) and self.smoothing_s >= 0):
            raise TumblerError(f"{where}: 'smoothing_s' must be >= 0; got {self.smoothing_s!r}")
        if not 0 < self.bed_tolerance_fraction < 10:
            raise TumblerError(f"{where}: 'bed_tolerance_fraction' must lie in (0, 10); "
                               f"got {self.bed_tolerance_fraction!r}")
        if not (math.isfinite(self.start_rearm_rad) and 0 <= self.start_rearm_rad < math.pi / 2):
            raise TumblerError(f"{where}: 'start_rearm_rad' must lie in [0, pi/2) rad; "
                               f"got {self.start_rearm_rad!r}")
        return self


@dataclass
class CirculationResult:
    """Circulations of one track.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per circulation, columns :data:`CIRCULATION_COLUMNS`.
    t_s : ndarray of shape (M,)
        Times [s] of the valid (not lost) samples.
    positions_m : ndarray of shape (M, 3)
        Their positions [m] (smoothed when ``smoothing_s > 0``).
    is_bed : ndarray of shape (M,), bool
        Fixed-bed class of each valid sample.
    sample_ranges : ndarray of shape (C, 2), int
        ``[first, last]`` (inclusive) valid-sample indices of each circulation.
    bed_tolerance_m_s : float
        The tolerance used.
    """

    table: pd.DataFrame
    t_s: np.ndarray
    positions_m: np.ndarray
    is_bed: np.ndarray
    sample_ranges: np.ndarray
    bed_tolerance_m_s: float

    def samples(self) -> pd.DataFrame:
        """Per-sample classes: ``t_s, x_m, y_m, z_m, fixed_bed, circulation`` (-1: none)."""
        circ = np.full(self.t_s.size, -1, dtype=np.int64)
        for i, (lo, hi) in enumerate(self.sample_ranges):
            circ[lo:hi + 1] = i
        p = self.positions_m
        return pd.DataFrame({"t_s": self.t_s, "x_m": p[:, 0], "y_m": p[:, 1], "z_m": p[:, 2],
                             "fixed_bed": self.is_bed, "circulation": circ})

    def segment(self, i: int):
        """Samples ``(t [s], positions [m])`` of circulation ``i`` with its two start points."""
        row = self.table.iloc[i]
        lo, hi = self.sample_ranges[i]
        t = self.t_s[lo:hi + 1]
        p = self.positions_m[lo:hi + 1]
        first = np.array([[row.start_x_m, row.start_y_m, row.start_z_m]])
        t = np.concatenate([[row.start_time_s], t])
        p = np.concatenate([first, p])
        if i + 1 < len(self.table) and row.status != "partial":
            nxt = self.table.iloc[i + 1]
            t = np.concatenate([t, [nxt.start_time_s]])
            p = np.concatenate([p, [[nxt.start_x_m, nxt.start_y_m, nxt.start_z_m]]])
        return t, p


# ------------------------------------------------------------------ pieces and classes

def _pieces(t, gap_after):
    """Index of the first and last sample of the gap-free piece holding each sample."""
    n = t.size
    piece_id = np.concatenate([[0], np.cumsum(gap_after[:-1])]) if n else np.zeros(0, int)
    starts = np.flatnonzero(np.concatenate([[True], gap_after[:-1]])) if n else np.zeros(0, int)
    ends = np.concatenate([starts[1:] - 1, [n - 1]]) if n else np.zeros(0, int)
    return starts[piece_id], ends[piece_id]


def _half_width(smoothing_s, dt):
    return max(1, int(round(0.5 * smoothing_s / dt))) if smoothing_s > 0 else 1


def classify_fixed_bed(t_s, positions_m, omega_rad_s, tolerance_m_s, *, smoothing_s=0.0,
                       gap_after=None, velocities_m_s=None):
    """Fixed-bed class of each sample: speed relative to the solid body below a tolerance.

    Parameters
    ----------
    t_s : ndarray of shape (N,)
        Times [s], strictly increasing, no NaN positions.
    positions_m : ndarray of shape (N, 3)
        Positions [m] in the tumbler frame.
    omega_rad_s : float
        Rotation rate [rad/s].
    tolerance_m_s : float
        Largest relative speed [m/s] of a fixed-bed sample.
    smoothing_s : float
        Width [s] of the difference span (see the module notes).
    gap_after : ndarray of shape (N,), bool, optional
        True where a gap follows the sample; differences never span a gap.
    velocities_m_s : ndarray of shape (N, 3), optional
        Recorded velocities [m/s] (a DEM's ``vx, vy, vz``): then the relative speed is
        ``|v - omega x r|`` at each sample and no difference is taken.

    Returns
    -------
    is_bed : ndarray of shape (N,), bool
    relative_speed_m_s : ndarray of shape (N,)
    """
    t = np.asarray(t_s, float)
    n = t.size
    if n < 2:
        return np.zeros(n, bool), np.full(n, np.nan)
    if velocities_m_s is not None:
        rel = np.asarray(velocities_m_s, float) - solid_body_velocity(positions_m, omega_rad_s)
        speed = np.linalg.norm(rel, axis=1)
        return speed < tolerance_m_s, speed
    if gap_after is None:
        gap_after = np.zeros(n, bool)
    q = to_rotating_frame(positions_m, t, omega_rad_s)
    first, last = _pieces(t, gap_after)
    k = _half_width(smoothing_s, float(np.median(np.diff(t))))
    idx = np.arange(n)
    lo = np.maximum(idx - k, first)
    hi = np.minimum(idx + k, last)
    span = t[hi] - t[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.linalg.norm(q[hi] - q[lo], axis=1) / span
    speed[hi == lo] = np.nan
    return speed < tolerance_m_s, speed


def _relabel_short_runs(is_bed, t, gap_after, min_run_s, passes=3):
    """Flip class runs shorter than ``min_run_s`` lying between two runs of the other class."""
    n = is_bed.size
    if n < 3 or min_run_s <= 0:
        return is_bed
    dt = float(np.median(np.diff(t)))
    out = is_bed.copy()
    for _ in range(passes):
        change = np.flatnonzero((out[1:] != out[:-1]) | gap_after[:-1]) + 1
        run_start = np.concatenate([[0], change])
        run_end = np.concatenate([change, [n]])           # exclusive
        duration = (t[run_end - 1] - t[run_start]) + dt
        interior = np.zeros(run_start.size, bool)
        interior[1:-1] = True
        # neighbours must be in the same piece (no gap at either boundary)
        interior[1:] &= ~gap_after[run_start[1:] - 1]
        interior[:-1] &= ~gap_after[run_end[:-1] - 1]
        flip = interior & (duration < min_run_s)
        if not np.any(flip):
            break
        for s, e in zip(run_start[flip], run_end[flip]):
            out[s:e] = ~out[s:e]
    return out


# ------------------------------------------------------------------ starts

def _one_start_per_passage(cand, t, ang, gap_after, omega, rearm_rad):
    """Keep the crossings that begin a circulation: the last one before the climb.

    Noise, and a tracer still sliding at the bottom of the flowing layer as it is buried
    (flickering between the classes), make the azimuth cross 0 several times near one
    start. A crossing is kept only if the tracer then climbs the bed (azimuth above
    ``rearm_rad``) before the next crossing, or a gap or half a turn lies between them,
    or it is the last one.
    """
    half_turn_s = np.pi / abs(omega)
    gaps = np.cumsum(gap_after)
    keep = []
    for c, c_next in zip(cand[:-1], cand[1:]):
        climbed = ang[c + 1:c_next + 1].max() > rearm_rad
        if climbed or gaps[c_next - 1] != gaps[c] or t[c_next] - t[c] > half_turn_s:
            keep.append(c)
    keep.append(cand[-1])
    return np.asarray(keep)


def _find_starts(t, p, is_bed, gap_after, omega, smoothing_s, rearm_rad):
    """Starts: ``(bracket index i, t_c, x_c, rho_c)`` with the crossing between i and i+1."""
    ang = angle_from_below_axis(p)
    rho = np.hypot(p[:, 1], p[:, 2])
    a0, a1 = ang[:-1], ang[1:]
    cand = np.flatnonzero(is_bed[:-1] & is_bed[1:] & ~gap_after[:-1] & (a0 < 0) & (a1 >= 0)
                          & (a1 - a0 < np.pi))
    if cand.size == 0:
        return np.zeros(0, int), np.zeros(0), np.zeros(0), np.zeros(0)
    cand = _one_start_per_passage(cand, t, ang, gap_after, omega, rearm_rad)
    bed_run = np.cumsum(np.concatenate([[0], (is_bed[1:] != is_bed[:-1]) | gap_after[:-1]]))
    if smoothing_s <= 0:
        f = -a0[cand] / (a1[cand] - a0[cand])
        tc = t[cand] + f * (t[cand + 1] - t[cand])
        xc = p[cand, 0] + f * (p[cand + 1, 0] - p[cand, 0])
        rc = rho[cand] + f * (rho[cand + 1] - rho[cand])
        return cand, tc, xc, rc
    tc, xc, rc = (np.empty(cand.size) for _ in range(3))
    for j, c in enumerate(cand):
        t_mid = 0.5 * (t[c] + t[c + 1])
        lo = np.searchsorted(t, t_mid - smoothing_s)
        hi = np.searchsorted(t, t_mid + smoothing_s, side="right")
        sel = np.arange(lo, hi)
        sel = sel[(bed_run[sel] == bed_run[c]) & is_bed[sel]]
        if sel.size < 2:
            sel = np.array([c, c + 1])
        ts = t[sel] - t_mid
        A = np.column_stack([np.ones(sel.size), ts])
        coef, *_ = np.linalg.lstsq(A, np.column_stack([ang[sel], p[sel, 0], rho[sel]]),
                                   rcond=None)
        slope = coef[1, 0]
        if slope <= 0:                      # not advancing with the rotation: fall back
            f = -a0[c] / (a1[c] - a0[c])
            dtc = t[c] + f * (t[c + 1] - t[c]) - t_mid
        else:
            dtc = -coef[0, 0] / slope
        tc[j] = t_mid + dtc
        xc[j] = coef[0, 1] + coef[1, 1] * dtc
        rc[j] = coef[0, 2] + coef[1, 2] * dtc
    return cand, tc, xc, rc


# ------------------------------------------------------------------ smoothing

def _smooth_positions(t, p, gap_after, smoothing_s):
    """Quadratic Savitzky-Golay smoothing over ``smoothing_s``, piece by piece."""
    if smoothing_s <= 0 or t.size < 5:
        return p
    from scipy.signal import savgol_filter

    dt = float(np.median(np.diff(t)))
    window = 2 * _half_width(smoothing_s, dt) + 1
    window = max(window, 5)
    out = p.copy()
    first, last = _pieces(t, gap_after)
    for s in np.unique(first):
        e = last[s] + 1
        if e - s >= window:
            out[s:e] = savgol_filter(p[s:e], window, 2, axis=0, mode="interp")
    return out


# ------------------------------------------------------------------ the split

def _valid_samples(track: Track):
    d = track.data
    t = d["t"].to_numpy(float)
    p = np.column_stack([d["x"].to_numpy(float), d["y"].to_numpy(float), d["z"].to_numpy(float)])
    valid = np.all(np.isfinite(p), axis=1)
    if "flags" in d:
        valid &= (d["flags"].to_numpy().astype(np.int64) & FLAG_LOST) == 0
    v = None
    if all(c in d for c in ("vx", "vy", "vz")):
        v = np.column_stack([d["vx"].to_numpy(float), d["vy"].to_numpy(float),
                             d["vz"].to_numpy(float)])
    return t, p, valid, v


def track_circulations(track: Track, options: CirculationOptions | None = None,
                       where: str | None = None) -> CirculationResult:
    """Split one track into circulations and measure each (see the module notes).

    Parameters
    ----------
    track : tumblerlab.trackfile.Track
        The tracer path; its metadata gives ``omega``, ``R`` and the fill fraction.
    options : CirculationOptions, optional
    where : str, optional
        How to name the track in error messages.

    Returns
    -------
    CirculationResult

    Examples
    --------
    A kinematic track of six circulations, each drifting 2 mm poleward, plus a partial one:

    >>> from compare import kinematic_track
    >>> table = track_circulations(kinematic_track(6, drift_m=2e-3).to_track()).table
    >>> table["status"].value_counts().to_dict()
    {'complete': 6, 'partial': 1}
    >>> (table["drift_m"].dropna() * 1e3).round(3).tolist()
    [2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    """
    opts = (options or CirculationOptions()).validate()
    where = where or f"track '{track.name}'"
    meta = track.meta
    omega, radius = float(meta.omega_rad_s), float(meta.tumbler_radius_m)
    if omega <= 0:
        raise TumblerError(f"{where}: 'omega_rad_s' must be > 0 to find circulations; "
                           f"got {omega}")
    t_all, p_all, valid, v_all = _valid_samples(track)
    t, p = t_all[valid], p_all[valid]
    v = v_all[valid] if v_all is not None else None
    instantaneous = (opts.use_recorded_velocity and opts.smoothing_s == 0 and v is not None
                     and bool(np.all(np.isfinite(v))))
    tol = opts.bed_tolerance_m_s or opts.bed_tolerance_fraction * omega * radius
    if t.size < 3:
        return CirculationResult(_empty_table(), t, p, np.zeros(t.size, bool),
                                 np.zeros((0, 2), int), tol)
    dt = float(np.median(np.diff(t)))
    max_gap = opts.max_gap_s or 5 * dt
    # a gap follows sample i if the step to the next valid sample is long (lost samples
    # are dropped, so a long loss is a long step; a short one is bridged)
    gap_after = np.concatenate([np.diff(t) > max_gap, [True]])
    is_bed, _ = classify_fixed_bed(t, p, omega, tol, smoothing_s=opts.smoothing_s,
                                   gap_after=gap_after,
                                   velocities_m_s=v if instantaneous else None)
    min_run = opts.min_run_s if opts.min_run_s is not None else opts.smoothing_s
    is_bed = _relabel_short_runs(is_bed, t, gap_after, min_run)
    brk, tc, xc, rc = _find_starts(t, p, is_bed, gap_after, omega, opts.smoothing_s,
                                   opts.start_rearm_rad)
    ps = _smooth_positions(t, p, gap_after, opts.smoothing_s)
    if brk.size == 0:
        return CirculationResult(_empty_table(), t, ps, is_bed, np.zeros((0, 2), int), tol)
    half_width = 0 if instantaneous else _half_width(opts.smoothing_s, dt)
    table, ranges = _measure(t, ps, is_bed, gap_after, brk, tc, xc, rc, meta, half_width,
                            opts.start_rearm_rad)
    return CirculationResult(table, t, ps, is_bed, ranges, tol)


def _empty_table():
    return pd.DataFrame({c: pd.Series(dtype=object if c == "status" else float)
                         for c in CIRCULATION_COLUMNS})


@lru_cache(maxsize=64)
def _fill_level(fill_fraction, radius_m):
    return fill_level_z(fill_fraction, radius_m)


def _measure(t, p, is_bed, gap_after, brk, tc, xc, rc, meta, half_width, rearm_rad):
    n, m = t.size, brk.size
    radius = float(meta.tumbler_radius_m)
    z_fill = _fill_level(float(meta.fill_fraction), radius)
    # circulation j holds samples brk[j]+1 .. brk[j+1]; the last one runs to the end
    first = brk + 1
    last = np.concatenate([brk[1:], [n - 1]])
    ranges = np.column_stack([first, last])
    cid = np.searchsorted(brk, np.arange(n), side="left") - 1          # -1: before the first
    seg_cid = cid[1:]                                                   # segment i -> i+1
    flow = ~is_bed
    seg_dt = np.diff(t)
    seg_w, seg_trim = _flow_segment_weights(flow, gap_after, half_width)
    seg_len = np.linalg.norm(np.diff(p, axis=0), axis=1)
    inside = seg_cid >= 0
    seg_time = np.maximum(seg_w * seg_dt - seg_trim * seg_dt, 0.0)
    flowing_time = np.bincount(seg_cid[inside], weights=seg_time[inside], minlength=m)
    path_length = np.bincount(seg_cid[inside], weights=(seg_w * seg_len)[inside], minlength=m)
    entries = (is_bed[:-1] & flow[1:]) & inside
    passes = np.bincount(seg_cid[entries], minlength=m)
    gap_seg = gap_after[:-1] & inside        # the segment of a start never holds a gap
    gaps = np.bincount(seg_cid[gap_seg], minlength=m)
    n_samples = last - first + 1

    # displacement: extreme poleward offset from the start
    sgn = np.sign(xc)
    in_c = cid >= 0
    off = np.zeros(n)
    off[in_c] = (p[in_c, 0] - xc[cid[in_c]]) * sgn[cid[in_c]]
    drift = np.full(m, np.nan)
    drift[:-1] = poleward_component(xc[1:] - xc[:-1], xc[:-1])
    order = np.lexsort((-np.abs(off), cid))
    order = order[cid[order] >= 0]
    firsts = order[np.concatenate([[True], cid[order][1:] != cid[order][:-1]])]
    disp = np.zeros(m)
    disp[cid[firsts]] = _refine_extremum(t, off, firsts, cid, is_bed)
    end_better = np.abs(drift) > np.abs(disp)
    disp = np.where(end_better & np.isfinite(drift), drift, disp)

    period = np.full(m, np.nan)
    period[:-1] = np.diff(tc)
    status = np.full(m, "complete", dtype=object)
    status[passes == 0] = "no_flowing_layer"
    # two passes through the layer in a period far above the track's usual one: a start
    # below the axis was not seen (e.g. the tracer was classed flowing there)
    usual = np.nanmedian(period[:-1][passes[:-1] == 1]) if np.any(passes[:-1] == 1) else np.nan
    status[(passes >= 2) & (period > 1.6 * usual)] = "missed_start"
    # or the tracer climbed the bed twice, with a dip below the axis between: it passed
    # a start it was not seen to make (class flicker does not count here)
    status[_climbs(p, cid, m, rearm_rad) >= 2] = "missed_start"
    status[gaps > 0] = "gap"
    status[-1] = "partial"
    for arr in (drift, disp, period):
        arr[-1] = np.nan
    r3 = np.sqrt(xc ** 2 + rc ** 2)
    table = pd.DataFrame({
        "index": np.arange(m), "status": status, "start_time_s": tc, "start_x_m": xc,
        "start_y_m": np.zeros(m), "start_z_m": -rc, "start_rho_m": rc,
        "start_abs_x_m": np.abs(xc), "start_depth_m": z_fill + rc,
        "start_wall_distance_m": radius - r3, "period_s": period,
        "flowing_time_s": flowing_time, "drift_m": drift, "displacement_m": disp,
        "path_length_m": path_length, "flowing_passes": passes, "n_samples": n_samples,
    })
    return table, ranges


def _climbs(p, cid, m, rearm_rad):
    """Times each circulation's azimuth rises above ``rearm_rad`` after being below 0."""
    ang = angle_from_below_axis(p)
    event = np.where(ang < 0, -1, np.where(ang > rearm_rad, 1, 0))
    last = np.maximum.accumulate(np.where(event != 0, np.arange(ang.size), 0))
    state = event[last]
    climb = np.flatnonzero((state[1:] == 1) & (state[:-1] == -1)) + 1
    climb = climb[cid[climb] >= 0]
    return np.bincount(cid[climb], minlength=m)


def _flow_segment_weights(flow, gap_after, half_width):
    """Weight of each sample interval in the flowing-layer time and path length.

    With classes from differences (``half_width = k >= 1``) an interval counts when both
    its samples are flowing; the first and last interval of a flowing run count half
    (the straddling difference already classes the sample before the entry and after the
    exit as flowing). A span of ``k > 1`` samples widens a flowing run by ``k - 1``
    samples at each end; ``trim`` removes that time. With instantaneous classes from
    recorded velocities (``half_width = 0``) an interval counts half for each flowing
    end sample (the entry and exit lie, on average, half-way through the intervals
    that straddle them).
    """
    if half_width == 0:
        w = 0.5 * (flow[:-1].astype(float) + flow[1:]) * ~gap_after[:-1]
        return w, np.zeros_like(w)
    w = (flow[:-1] & flow[1:] & ~gap_after[:-1]).astype(float)
    if w.size == 0:
        return w, w
    on = w > 0
    prev_on = np.concatenate([[False], on[:-1]])
    next_on = np.concatenate([on[1:], [False]])
    edge = on & (~prev_on | ~next_on)
    w[edge] = 0.5
    trim = np.zeros_like(w)
    if half_width > 1:
        trim[on & ~prev_on] += half_width - 1
        trim[on & ~next_on] += half_width - 1
    return w, trim


def _refine_extremum(t, off, idx, cid, is_bed):
    """Offsets at ``idx`` refined by a parabola through the neighbours where smooth."""
    val = off[idx].copy()
    n = t.size
    ok = (idx > 0) & (idx < n - 1)
    i = idx[ok]
    same = (cid[i - 1] == cid[i]) & (cid[i + 1] == cid[i]) & ~is_bed[i - 1] & ~is_bed[i + 1] \
        & ~is_bed[i]
    a0, a1, a2 = np.abs(off[i - 1]), np.abs(off[i]), np.abs(off[i + 1])
    peak = same & (a1 > a0) & (a1 > a2)
    t0, t1, t2 = t[i - 1] - t[i], np.zeros(i.size), t[i + 1] - t[i]
    y0, y1, y2 = off[i - 1], off[i], off[i + 1]
    # parabola through three points in local time: y = c + b s + a s^2
    with np.errstate(invalid="ignore", divide="ignore"):
        d01 = (y0 - y1) / (t0 - t1)
        d12 = (y1 - y2) / (t1 - t2)
        a = (d01 - d12) / (t0 - t2)
        b = d01 - a * (t0 + t1)
        s_v = -b / (2 * a)
        y_v = y1 + b * s_v + a * s_v ** 2
    inside = peak & np.isfinite(y_v) & (s_v > t0) & (s_v < t2)
    refined = val[ok]
    refined[inside] = y_v[inside]
    val[ok] = refined
    return val


def split_circulations(track: Track, options: CirculationOptions | None = None,
                       where: str | None = None) -> pd.DataFrame:
    """Table of the circulations of one track (see :func:`track_circulations`)."""
    return track_circulations(track, options, where).table
