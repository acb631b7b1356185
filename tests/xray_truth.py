"""Independent X-ray recordings with known truth, for tests and benchmarks of ``tracking``.

Nothing here imports ``tracking``: the camera, the ray casting, the tracer's
path and the detector are written again from the physics, so a fit is never
checked only against its own forward model. What it renders, per frame:

* a point-like source sampled over a Gaussian focal spot (one source point
  per exposure sub-sample), a flat detector at ``sdd_m`` with its principal
  point off the image centre (the source is shifted laterally);
* Beer-Lambert attenuation along every ray through every bead of a bed of
  glass beads (exact chords through each sphere; bead positions from
  :func:`sim.fill.place_random` -- the simulator's own filling code -- cut by a
  tilted free surface), through the container's shell and through the
  tracer (a plastic shell and an opaque core, both exact chords);
* the exposure integrated in *intensity*: the tracer's transmission is the
  mean over ``n_sub >= 10`` sub-samples of the exposure, the tracer moving
  along its path between them (frame-long exposures blur it);
* scattered X-rays (a fraction of the broadly smoothed primary, not blocked
  by the tracer), a flat-field gain gradient and pixel gain scatter (in the
  flat too), detector blur, Poisson noise, a dark offset, 16 bit.

The bed and the path may instead come from a real ``tumbler sim`` run
(:class:`Bed` from a snapshot: every bead's centre and radius, the free
surface as the simulation left it; :func:`sampled_path` from the tracer's
track), as ``data_samples/make_samples.py`` does for the demo's recordings.
With :class:`MovingBed` (the run's snapshots, one every half frame or so) the
bed moves as simulated during the recording: each frame's bed is the
exposure's mean transmission over the snapshots taken during it (trapezoidal
weights), so the fixed bed's texture turns and the flowing layer's streams,
both smeared by the exposure as in a lab's recording.

The default tracer path is kinematic but not the tracking package's: arcs turning
rigidly at ``omega_bed`` (the wall's rate times a slip factor) about the
axis, joined by runs down the free surface (a straight chord dipping below
the surface), each circulation on a new radius and with a random axial step.

Geometry conventions are those of ``docs/conventions.md`` and
``docs/tracking.md`` (top view: ``+x`` along ``+u``, ``+y`` along ``-v``,
depth from a source above; side view: ``+y`` along ``+u``, ``+z`` along
``-v``, looking along ``-x``), restated here, not imported.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Camera", "TruthScene", "Bed", "MovingBed", "kinematic_path", "sampled_path",
           "render_recording", "bed_optical_depth",
           "Recording", "geometry_toml"]


@dataclass(frozen=True)
class Camera:
    """A cone-beam camera: point source, flat detector, square pixels (SI units).

    Parameters
    ----------
    view : {"top", "side"}
    sod_m : float
        Source to the plane through the tumbler centre, along the beam [m].
    sdd_m : float
        Source to detector along the beam [m].
    pixel_m : float
    shape : (rows, cols)
    source_shift_m : (float, float)
        Lateral shift of the source along the detector's ``(+u, +v)``
        directions [m]: it moves the tumbler's image off the principal point.
    principal_px : (float, float) or None
        ``(u, v)`` of the foot of the source's normal; default the image centre
        plus 7.3 and -4.1 px.
    focal_spot_m : float
        One-sigma Gaussian focal spot [m].
    detector_blur_px : float
    """

    view: str = "top"
    sod_m: float = 0.55
    sdd_m: float = 1.10
    pixel_m: float = 6.0e-4
    shape: tuple = (512, 512)
    source_shift_m: tuple = (1.5e-3, -1.0e-3)
    principal_px: tuple | None = None
    focal_spot_m: float = 5e-5
    detector_blur_px: float = 0.5

    @property
    def beam(self):
        return np.array([0.0, 0.0, -1.0]) if self.view == "top" else np.array([-1.0, 0.0, 0.0])

    @property
    def eu_ev(self):
        if self.view == "top":
            return np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])
        return np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])

    @property
    def principal(self):
        if self.principal_px is not None:
            return np.asarray(self.principal_px, float)
        rows, cols = self.shape
        return np.array([(cols - 1) / 2 + 7.3, (rows - 1) / 2 - 4.1])

    @property
    def source(self):
        eu, ev = self.eu_ev
        return -self.sod_m * self.beam + self.source_shift_m[0] * eu + self.source_shift_m[1] * ev

    def project(self, p):
        """Image ``(u, v)`` [px] and depth [m] of points ``p`` (..., 3)."""
        p = np.asarray(p, float)
        eu, ev = self.eu_ev
        d = p - self.source
        w = d @ self.beam
        k = self.sdd_m / (w * self.pixel_m)
        pp = self.principal
        return np.stack([pp[0] + (d @ eu) * k, pp[1] + (d @ ev) * k], axis=-1), w

    def pixel_points(self, u, v):
        """Detector points (..., 3) of image coordinates ``u, v``."""
        eu, ev = self.eu_ev
        pp = self.principal
        u = np.asarray(u, float)[..., None]
        v = np.asarray(v, float)[..., None]
        return (self.source + self.sdd_m * self.beam + (u - pp[0]) * self.pixel_m * eu
                + (v - pp[1]) * self.pixel_m * ev)


@dataclass(frozen=True)
class TruthScene:
    """The tumbler, its bed, the tracer and the detector's photon budget (SI units).

    ``omega_rad_s`` is the wall's rate; the fixed bed turns at
    ``omega_rad_s * bed_slip``.
    """

    radius_m: float = 0.07
    wall_m: float = 3e-3
    wall_mu_1_m: float = 20.0
    fill: float = 0.3
    repose_rad: float = math.radians(30.0)
    bead_d_m: float = 4e-3
    bead_mu_1_m: float = 25.0
    tracer_d_m: float = 3e-3
    core_d_m: float = 1.5e-3
    core_mu_1_m: float = 3000.0
    shell_mu_1_m: float = 18.0
    omega_rad_s: float = 6.5 * 2 * math.pi / 60
    bed_slip: float = 1.0
    photons: float = 2.0e4
    scatter_fraction: float = 0.1
    gain_gradient_per_px: tuple = (6e-4, -4e-4)
    pixel_gain_scatter: float = 0.01
    dark_adu: float = 100.0
    bead_seed: int = 7


def _fill_level(fill, radius):
    """Height ``h`` of a flat free surface that fills ``fill`` of a sphere (bisection)."""
    lo, hi = -radius, radius
    for _ in range(80):
        h = 0.5 * (lo + hi)
        cap = math.pi * (radius - h) ** 2 * (2 * radius + h) / 3   # volume above h
        frac = 1 - cap / (4 / 3 * math.pi * radius ** 3)
        lo, hi = (h, hi) if frac < fill else (lo, h)
    return 0.5 * (lo + hi)


def _surface_height(scene, y):
    """Free surface ``z(y)``: through the fill level, rising towards ``+y``."""
    return _fill_level(scene.fill, scene.radius_m) + np.asarray(y) * math.tan(scene.repose_rad)


@functools.lru_cache(maxsize=4)
def bead_bed(scene: TruthScene):
    """Bead centres (n, 3) [m] of the bed: the simulator's random filling, cut at the surface."""
    from sim.fill import place_random

    r = scene.radius_m
    a = 0.5 * scene.bead_d_m
    n = int(0.30 * (r / a) ** 3)      # random sequential addition: packing 0.30
    pts = place_random(np.full(n, a), r, scene.bead_seed)
    below = pts[:, 2] + a < _surface_height(scene, pts[:, 1])
    return pts[below]


@dataclass(frozen=True, eq=False)
class Bed:
    """A bed given bead by bead (hashed by identity, so renders of it are cached).

    Parameters
    ----------
    centres_m : ndarray (n, 3)
        Bead centres [m] in the tumbler frame.
    radii_m : ndarray (n,)
        Bead radii [m].
    """

    centres_m: np.ndarray
    radii_m: np.ndarray

    @classmethod
    def from_snapshot(cls, path, index=-1):
        """The bed of snapshot ``index`` of a ``tumbler sim`` output, tracers left out.

        Read with h5py from the layout ``sim/output.py`` documents
        (``/sim/particles``: ``radii_m``, ``is_tracer``; ``/sim/snapshots``:
        ``positions_m``, ``t_s``); returns ``(bed, t_s)``.
        """
        import h5py

        with h5py.File(path, "r") as f:
            parts, snaps = f["sim"]["particles"], f["sim"]["snapshots"]
            keep = ~parts["is_tracer"][()].astype(bool)
            pos = snaps["positions_m"][index]
            t_s = float(snaps["t_s"][index])
            return cls(np.ascontiguousarray(pos[keep], float),
                       np.ascontiguousarray(parts["radii_m"][()][keep], float)), t_s


class MovingBed:
    """The bed as it moves during a recording: every snapshot of a ``tumbler sim`` run.

    Parameters
    ----------
    t_s : ndarray (k,)
        Increasing snapshot times [s] (the tracks' clock: time since rotation began).
    centres_m : ndarray (k, n, 3)
        Bead centres at each snapshot [m].
    radii_m : ndarray (n,)
        Bead radii [m].
    """

    def __init__(self, t_s, centres_m, radii_m):
        self.t_s = np.asarray(t_s, float)
        self.centres_m = np.asarray(centres_m, float)
        self.radii_m = np.ascontiguousarray(radii_m, float)
        if self.centres_m.shape != (len(self.t_s), len(self.radii_m), 3) or \
                np.any(np.diff(self.t_s) <= 0):
            raise ValueError("MovingBed: t_s must increase and centres_m be (len(t_s), n, 3)")
        self._beds = {}

    @classmethod
    def from_run(cls, path, *, skip_tracer_at_m=None, t_range_s=None):
        """Every snapshot of a run; tracers are beads except the one recorded.

        ``skip_tracer_at_m`` is ``(t_s, position (3,))`` of the recorded tracer at one
        sample time: the tracer particle nearest that position at the snapshot
        nearest that time is left out (the renderer draws it), the other tracers of the
        run are drawn as beads. Without it every tracer is left out. ``t_range_s``
        keeps only snapshots within ``(t0, t1)``.
        """
        import h5py

        with h5py.File(path, "r") as f:
            parts, snaps = f["sim"]["particles"], f["sim"]["snapshots"]
            is_tracer = parts["is_tracer"][()].astype(bool)
            t = snaps["t_s"][()]
            sel = np.ones(len(t), bool) if t_range_s is None else \
                (t >= t_range_s[0] - 1e-9) & (t <= t_range_s[1] + 1e-9)
            pos = snaps["positions_m"][np.flatnonzero(sel)]
            radii = parts["radii_m"][()]
        keep = ~is_tracer
        if skip_tracer_at_m is not None:
            t_at, p_at = skip_tracer_at_m
            k = int(np.argmin(np.abs(t[sel] - t_at)))
            tracers = np.flatnonzero(is_tracer)
            dist = np.linalg.norm(pos[k, tracers] - np.asarray(p_at, float), axis=1)
            keep = np.ones(len(radii), bool)
            keep[tracers[int(np.argmin(dist))]] = False
        return cls(t[sel], pos[:, keep], radii[keep])

    def bed(self, i) -> Bed:
        """The bed of snapshot ``i``."""
        return Bed(np.ascontiguousarray(self.centres_m[i]), self.radii_m)

    def transmission(self, cam, scene, i):
        """Transmission (rows, cols) of the shell and the bed of snapshot ``i`` (cached:
        consecutive exposures share their boundary snapshot)."""
        key = (i, cam, scene)
        if key not in self._beds:
            if len(self._beds) > 8:
                self._beds.clear()
            self._beds[key] = np.exp(-bed_optical_depth(cam, scene, self.bed(i)))
        return self._beds[key]

    def exposure_weights(self, t0_s, t1_s):
        """Snapshots and trapezoidal weights (summing to 1) over the exposure ``[t0, t1]``.

        The snapshots inside it, with the bed linearly interpolated in transmission
        between them; where none lies inside, the nearest one alone.
        """
        eps = 1e-9
        inside = np.flatnonzero((self.t_s >= t0_s - eps) & (self.t_s <= t1_s + eps))
        if len(inside) < 2:
            mid = 0.5 * (t0_s + t1_s)
            return [int(np.argmin(np.abs(self.t_s - mid)))], np.ones(1)
        tt = self.t_s[inside]
        w = np.zeros(len(tt))
        w[:-1] += 0.5 * np.diff(tt)
        w[1:] += 0.5 * np.diff(tt)
        return [int(i) for i in inside], w / w.sum()


def _scene_bed(scene, bed):
    """Centres (n, 3) and radii (n,) [m]: ``bed`` if given, else the scene's random bed."""
    if bed is not None:
        return bed.centres_m, bed.radii_m
    pts = bead_bed(scene)
    return pts, np.full(len(pts), 0.5 * scene.bead_d_m)


def sampled_path(t_s, positions_m, *, omega_rad_s=None, bed_tolerance_m_s=0.02):
    """A tracer path from samples (e.g. a simulated track), linear between them.

    Parameters
    ----------
    t_s : ndarray (n,)
        Increasing sample times [s].
    positions_m : ndarray (n, 3)
    omega_rad_s : float, optional
        The tumbler's rate about ``+x``: with it, ``position.in_bed(t)`` is true
        where the path's velocity is within ``bed_tolerance_m_s`` of the solid-body
        rotation (else always false).

    Returns
    -------
    position : callable
        ``position(t)`` -> (len(t), 3) [m], with ``position.in_bed``.
    """
    t = np.asarray(t_s, float)
    p = np.asarray(positions_m, float)
    if t.ndim != 1 or p.shape != (len(t), 3) or np.any(np.diff(t) <= 0):
        raise ValueError("sampled_path: t_s must increase and positions_m be (len(t_s), 3)")
    vel = np.gradient(p, t, axis=0)
    if omega_rad_s is None:
        bed_ok = np.zeros(len(t), bool)
    else:
        rigid = np.column_stack([np.zeros(len(t)), -omega_rad_s * p[:, 2], omega_rad_s * p[:, 1]])
        bed_ok = np.linalg.norm(vel - rigid, axis=1) < bed_tolerance_m_s

    def position(tt):
        tt = np.atleast_1d(np.asarray(tt, float))
        if tt.size and (tt.min() < t[0] - 1e-12 or tt.max() > t[-1] + 1e-12):
            raise ValueError(f"sampled_path: times {tt.min():g}..{tt.max():g} s outside the "
                             f"samples' {t[0]:g}..{t[-1]:g} s")
        return np.column_stack([np.interp(tt, t, p[:, k]) for k in range(3)])

    def in_bed(tt):
        idx = np.clip(np.searchsorted(t, np.atleast_1d(tt)), 0, len(t) - 1)
        return bed_ok[idx]

    position.in_bed = in_bed
    position.t_range = (float(t[0]), float(t[-1]))
    return position


def kinematic_path(scene: TruthScene, duration_s, *, radii_m=(0.04, 0.056), x0_m=-0.025,
                   layer_speed_m_s=0.2, dip_m=4e-3, axial_step_m=2e-3, start_fraction=0.2,
                   rng=0):
    """A tracer path as a function of time: fixed-bed arcs and runs down the free surface.

    Returns
    -------
    position : callable
        ``position(t)`` -> (len(t), 3) [m]; ``position.in_bed(t)`` -> bool
        (in the fixed bed at ``t``).
    circulations : list of dict
        Per passage of the fixed bed: ``t_below_axis_s`` (the upward crossing
        below the axis, where a circulation starts), ``x_m``, ``rho_m``.
    """
    rng = np.random.default_rng(rng)
    om = scene.omega_rad_s * scene.bed_slip
    h = _fill_level(scene.fill, scene.radius_m)
    beta = scene.repose_rad
    nrm = np.array([0.0, -math.sin(beta), math.cos(beta)])  # free-surface normal (up)

    def limits(rho):
        # where the circle of radius rho meets the tilted surface (z - y tan b = h)
        c = h * math.cos(beta) / rho
        c = max(-1.0, min(1.0, c))
        a = math.asin(c)
        return math.pi - a + beta, 2 * math.pi + a + beta

    segs = []
    t, x, k = 0.0, x0_m, 0
    rho = radii_m[0]
    p_in, p_out = limits(rho)
    phi = p_in + start_fraction * (p_out - p_in)
    while t <= duration_s + 1.0:
        dur = (p_out - phi) / om
        segs.append(("bed", t, t + dur, (x, rho, phi)))
        t += dur
        a = np.array([x, rho * math.cos(p_out), rho * math.sin(p_out)])
        k += 1
        rho = float(rng.uniform(*radii_m)) if len(radii_m) == 2 else radii_m[k % len(radii_m)]
        p_in, p_out = limits(rho)
        x = x + axial_step_m * rng.standard_normal()
        b = np.array([x, rho * math.cos(p_in), rho * math.sin(p_in)])
        dur = float(np.linalg.norm(b - a)) / layer_speed_m_s
        segs.append(("layer", t, t + dur, (a, b)))
        t += dur
        phi = p_in
    circ = []
    for kind, s0, s1, d in segs:
        if kind == "bed":
            xb, rb, pb = d
            # below the axis: phi = -pi/2 (mod 2 pi) with the angle growing
            target = 3 * math.pi / 2
            n_turn = math.ceil((pb - target) / (2 * math.pi))
            tb = s0 + (target + 2 * math.pi * n_turn - pb) / om
            if s0 <= tb < s1:
                circ.append(dict(t_below_axis_s=tb, x_m=xb, rho_m=rb))

    def position(tt):
        tt = np.atleast_1d(np.asarray(tt, float))
        out = np.empty((len(tt), 3))
        for kind, s0, s1, d in segs:
            sel = (tt >= s0) & (tt < s1)
            if not sel.any():
                continue
            q = tt[sel] - s0
            if kind == "bed":
                xb, rb, pb = d
                out[sel] = np.column_stack([np.full(q.size, xb), rb * np.cos(pb + om * q),
                                            rb * np.sin(pb + om * q)])
            else:
                a, b = d
                f = (q / (s1 - s0))[:, None]
                out[sel] = a + f * (b - a) - dip_m * np.sin(np.pi * f) * nrm
        return out

    def in_bed(tt):
        tt = np.atleast_1d(np.asarray(tt, float))
        out = np.zeros(len(tt), bool)
        for kind, s0, s1, _ in segs:
            if kind == "bed":
                out |= (tt >= s0) & (tt < s1)
        return out

    position.in_bed = in_bed
    return position, circ


def _chords(src, dirs, centres, radius):
    """Chord lengths [m] of rays (src, unit dirs (..., 3)) through spheres (..., 3)."""
    oc = centres - src
    tc = np.sum(oc * dirs, axis=-1)
    d2 = np.sum(oc * oc, axis=-1) - tc * tc
    return 2 * np.sqrt(np.clip(radius * radius - d2, 0.0, None))


def _shell_tau(cam, scene, src, pts):
    dirs = pts - src
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    zero = np.zeros(3)
    outer = _chords(src, dirs, zero, scene.radius_m + scene.wall_m)
    inner = _chords(src, dirs, zero, scene.radius_m)
    return scene.wall_mu_1_m * (outer - inner)


@functools.lru_cache(maxsize=8)
def static_optical_depth(cam: Camera, scene: TruthScene, supersample=2, bed: "Bed | None" = None):
    """Optical depth (rows, cols) of the wall and every bead, averaged in transmission.

    ``bed`` gives the beads (default: the scene's random bed of ``bead_d_m`` beads).
    """
    beads, radii = _scene_bed(scene, bed)
    rows, cols = cam.shape
    s = supersample
    off = (np.arange(s) + 0.5) / s - 0.5
    trans = np.zeros((rows, cols))
    vv, uu = np.mgrid[0:rows, 0:cols].astype(float)
    uvb, wb = cam.project(beads)
    rad_px = radii * cam.sdd_m / (wb * cam.pixel_m)
    half = int(math.ceil(rad_px.max() * 1.15)) + 1
    du, dv = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1))
    du, dv = du.ravel(), dv.ravel()
    src = cam.source
    for ou in off:
        for ov in off:
            pts = cam.pixel_points(uu + ou, vv + ov)
            tau = _shell_tau(cam, scene, src, pts)
            # every bead over the pixels of its stencil
            pu = np.rint(uvb[:, 0])[:, None] + du[None, :]
            pv = np.rint(uvb[:, 1])[:, None] + dv[None, :]
            ok = (pu >= 0) & (pu < cols) & (pv >= 0) & (pv < rows)
            bi, si = np.nonzero(ok)
            iu, iv = pu[bi, si].astype(int), pv[bi, si].astype(int)
            ppts = cam.pixel_points(iu + ou, iv + ov)
            dirs = ppts - src
            dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
            ch = _chords(src, dirs, beads[bi], radii[bi])
            tau += np.bincount(iv * cols + iu, weights=scene.bead_mu_1_m * ch,
                               minlength=rows * cols).reshape(rows, cols)
            trans += np.exp(-tau)
    return -np.log(trans / s ** 2)


@functools.lru_cache(maxsize=4)
def _pixel_rays(cam: Camera, scene: TruthScene, supersample):
    """Per sub-pixel offset: unit ray directions (rows, cols, 3) and the shell's depth."""
    rows, cols = cam.shape
    off = (np.arange(supersample) + 0.5) / supersample - 0.5
    vv, uu = np.mgrid[0:rows, 0:cols].astype(float)
    src = cam.source
    out = []
    for ou in off:
        for ov in off:
            pts = cam.pixel_points(uu + ou, vv + ov)
            dirs = pts - src
            dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
            out.append((dirs, _shell_tau(cam, scene, src, pts)))
    return out


def bed_optical_depth(cam: Camera, scene: TruthScene, bed: "Bed", supersample=2):
    """:func:`static_optical_depth` of ``bed`` with the rays computed once per camera.

    The same sums (each bead's exact chord over its pixel stencil, averaged in
    transmission over the sub-pixels), for the many beds of a :class:`MovingBed`.
    """
    beads, radii = bed.centres_m, bed.radii_m
    rows, cols = cam.shape
    uvb, wb = cam.project(beads)
    rad_px = radii * cam.sdd_m / (wb * cam.pixel_m)
    half = int(math.ceil(rad_px.max() * 1.15)) + 1
    du, dv = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1))
    pu = np.rint(uvb[:, 0])[:, None] + du.ravel()[None, :]
    pv = np.rint(uvb[:, 1])[:, None] + dv.ravel()[None, :]
    ok = (pu >= 0) & (pu < cols) & (pv >= 0) & (pv < rows)
    bi, si = np.nonzero(ok)
    iu, iv = pu[bi, si].astype(int), pv[bi, si].astype(int)
    flat = iv * cols + iu
    oc = beads[bi] - cam.source
    oc2 = np.sum(oc * oc, axis=-1)
    r2 = radii[bi] ** 2
    trans = np.zeros((rows, cols))
    for dirs, shell in _pixel_rays(cam, scene, supersample):
        d = dirs.reshape(-1, 3)[flat]
        tc = np.einsum("ij,ij->i", oc, d)
        ch = 2 * np.sqrt(np.clip(r2 - (oc2 - tc * tc), 0.0, None))
        tau = shell + np.bincount(flat, weights=scene.bead_mu_1_m * ch,
                                  minlength=rows * cols).reshape(rows, cols)
        trans += np.exp(-tau)
    return -np.log(trans / supersample ** 2)


def _tracer_transmission(cam, scene, positions, sources, patch, supersample=3):
    """Mean transmission of the tracer over the sub-samples on a pixel patch.

    ``positions`` (k, 3) and ``sources`` (k, 3) pair each exposure sub-sample
    with its source point; ``patch = (r0, r1, c0, c1)``.
    """
    r0, r1, c0, c1 = patch
    s = supersample
    off = (np.arange(s) + 0.5) / s - 0.5
    vv, uu = np.mgrid[r0:r1, c0:c1].astype(float)
    ou, ov = np.meshgrid(off, off)
    # rays (sub-pixel, pixel) for every exposure sub-sample (k)
    pts = cam.pixel_points(uu[None] + ou.ravel()[:, None, None],
                           vv[None] + ov.ravel()[:, None, None])          # (s2, r, c, 3)
    acc = np.zeros(vv.shape)
    for p, src in zip(positions, sources):
        dirs = pts - src
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        core = _chords(src, dirs, p, 0.5 * scene.core_d_m)
        shell = _chords(src, dirs, p, 0.5 * scene.tracer_d_m) - core
        # the shell displaces beads (their attenuation is left as is: a small extra
        # contrast the fitter does not model)
        acc += np.exp(-scene.core_mu_1_m * core - scene.shell_mu_1_m * shell).sum(axis=0)
    return acc / (s * s * len(positions))


def _gauss_blur(img, sigma):
    from scipy.ndimage import gaussian_filter

    return gaussian_filter(img, sigma) if sigma > 0 else img


@dataclass
class Recording:
    """A rendered recording and its truth.

    Attributes
    ----------
    stack, flat, dark : Path
    t_s : ndarray (n,)
        Frame start times (frame ``i`` at ``i / rate``).
    mid_positions_m : ndarray (n, 3)
        The tracer at mid-exposure (what an exposure-integrated fit recovers).
    in_bed : ndarray of bool (n,)
        In the fixed bed during the whole exposure.
    circulations : list of dict
    camera : Camera
    scene : TruthScene
    rate_hz, exposure_s : float
    """

    stack: Path
    flat: Path
    dark: Path
    t_s: np.ndarray
    mid_positions_m: np.ndarray
    in_bed: np.ndarray
    circulations: list
    camera: Camera
    scene: TruthScene
    rate_hz: float
    exposure_s: float
    extra: dict = field(default_factory=dict)


def render_recording(out_dir, *, camera=None, scene=None, rate_hz=15.0, n_frames=None,
                     exposure_s=None, n_sub=12, path_kw=None, rng=0, supersample=3,
                     write_metadata=True, bed=None, path=None, t0_s=None, bit_depth=16,
                     name=None, compression=None):
    """Render an independent recording into ``out_dir`` (stack, flat, dark TIFFs).

    Parameters
    ----------
    n_frames : int, optional
        Frames to render; default 120, or as many whole exposures as ``path`` spans.
    exposure_s : float, optional
        Exposure per frame [s]; default the whole frame period.
    n_sub : int
        Exposure sub-samples (>= 10), the tracer moving between them.
    write_metadata : bool
        Write ``frame_rate_hz`` in the TIFF description (else the reader needs
        it from elsewhere).
    bed : Bed or MovingBed, optional
        The beads (e.g. :meth:`Bed.from_snapshot` of a ``tumbler sim`` run, static
        during the recording, or :meth:`MovingBed.from_run`, moving as simulated);
        default the scene's random bed.
    path : callable, optional
        The tracer's path (:func:`sampled_path`, e.g. a simulated track); default
        :func:`kinematic_path` with ``path_kw``.
    t0_s : float, optional
        Start of frame 0 on the path's clock [s]; default the path's first sample
        (0 for the kinematic path).
    bit_depth : {8, 16}
        Detector bits (full scale at 80 % of the brightest open-beam pixel).
    name : str, optional
        File stem: ``name.tif``, ``name_flat.tif``, ``name_dark.tif`` (default
        ``stack.tif``, ``flat.tif``, ``dark.tif``).
    compression : str, optional
        tifffile compression of the stack (e.g. ``"zlib"``).

    Returns
    -------
    Recording
    """
    camera = camera or Camera()
    scene = scene or TruthScene()
    if n_sub < 10:
        raise ValueError("n_sub must be >= 10")
    if bit_depth not in (8, 16):
        raise ValueError("bit_depth must be 8 or 16")
    exposure = 1.0 / rate_hz if exposure_s is None else float(exposure_s)
    gen = np.random.default_rng(rng)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    moving = bed if isinstance(bed, MovingBed) else None
    if moving is not None:
        n_beads = len(moving.radii_m)
    else:
        n_beads = len(_scene_bed(scene, bed)[0])
        tau0 = static_optical_depth(camera, scene, 2, bed)
    detector = _Detector(camera, scene, gen, bit_depth)     # first: the old random stream
    if path is None:
        n_frames = 120 if n_frames is None else n_frames
        position, circ = kinematic_path(scene, n_frames / rate_hz, rng=gen.integers(1 << 30),
                                        **(path_kw or {}))
        t0 = 0.0 if t0_s is None else float(t0_s)
    else:
        position, circ = path, []
        t0 = path.t_range[0] if t0_s is None else float(t0_s)
        if n_frames is None:
            n_frames = int(math.floor((path.t_range[1] - t0 - exposure) * rate_hz + 1e-9)) + 1
    t = t0 + np.arange(n_frames) / rate_hz
    mids = position(t + 0.5 * exposure)
    sub_t = (np.arange(n_sub) + 0.5) / n_sub * exposure
    blur_scatter_px = 0.08 * min(camera.shape)
    if moving is None:
        primary = np.exp(-tau0)
        scatter = scene.scatter_fraction * _gauss_blur(primary, blur_scatter_px)

    def bed_primary(i):
        """The bed's transmission over frame ``i``'s exposure, and its scatter."""
        if moving is None:
            return primary, scatter
        idx, w = moving.exposure_weights(t[i], t[i] + exposure)
        prim = sum(wk * moving.transmission(camera, scene, k) for k, wk in zip(idx, w))
        return prim, scene.scatter_fraction * _gauss_blur(prim, blur_scatter_px)

    def frames():
        for i in range(n_frames):
            prim, scat = bed_primary(i)
            img = prim * _tracer_frame(camera, scene, position(t[i] + sub_t), gen,
                                       supersample)
            img = _gauss_blur(img, camera.detector_blur_px) + scat
            yield detector.read(img)

    stem = name or "stack"
    stack = out_dir / f"{stem}.tif"
    _write_stack(stack, frames(), (n_frames, *camera.shape), detector.dtype, rate_hz,
                 write_metadata, compression)
    flat_p = out_dir / (f"{name}_flat.tif" if name else "flat.tif")
    dark_p = out_dir / (f"{name}_dark.tif" if name else "dark.tif")
    import tifffile

    tifffile.imwrite(flat_p, detector.flat.astype(np.float32))
    tifffile.imwrite(dark_p, detector.dark.astype(np.float32))
    in_bed = position.in_bed(t) & position.in_bed(t + exposure * (1 - 1e-9))
    return Recording(stack=stack, flat=flat_p, dark=dark_p, t_s=t, mid_positions_m=mids,
                     in_bed=in_bed,
                     circulations=[c for c in circ if c["t_below_axis_s"] <= t[-1]],
                     camera=camera, scene=scene, rate_hz=rate_hz, exposure_s=exposure,
                     extra=dict(n_beads=n_beads))


class _Detector:
    """Gain (gradient and pixel scatter), Poisson noise, dark offset, quantisation."""

    def __init__(self, camera, scene, gen, bit_depth):
        rows, cols = camera.shape
        vv, uu = np.mgrid[0:rows, 0:cols].astype(float)
        pp = camera.principal
        gain = (1 + scene.gain_gradient_per_px[0] * (uu - pp[0])
                + scene.gain_gradient_per_px[1] * (vv - pp[1]))
        self.gain = gain * (1 + scene.pixel_gain_scatter * gen.standard_normal(gain.shape))
        self.full = 2 ** bit_depth - 1
        self.dtype = np.uint16 if bit_depth == 16 else np.uint8
        self.dark_adu = scene.dark_adu * self.full / 65535
        self.adu_per_photon = 0.8 * self.full / (scene.photons * self.gain.max() * 1.05)
        self.photons, self.gen = scene.photons, gen
        self.flat = np.mean([self.read(np.ones((rows, cols))) for _ in range(16)], axis=0)
        self.dark = np.full((rows, cols), self.dark_adu) + gen.normal(
            0, max(1.0 * self.full / 65535, 0.02), (rows, cols))

    def read(self, transmission):
        counts = self.gen.poisson(np.clip(self.photons * self.gain * transmission, 0, None))
        return np.clip(np.rint(counts * self.adu_per_photon + self.dark_adu), 0,
                       self.full).astype(self.dtype)


def _tracer_frame(camera, scene, ps, gen, supersample):
    """Mean transmission (rows, cols) of the tracer over one exposure's sub-samples ``ps``."""
    rows, cols = camera.shape
    eu, ev = camera.eu_ev
    jit = gen.normal(0, camera.focal_spot_m, (len(ps), 2))
    srcs = camera.source + jit[:, :1] * eu + jit[:, 1:] * ev
    uv, w = camera.project(ps)
    rad = 0.5 * scene.tracer_d_m * camera.sdd_m / (w.min() * camera.pixel_m) + 3
    r0 = int(max(0, math.floor(uv[:, 1].min() - rad)))
    r1 = int(min(rows, math.ceil(uv[:, 1].max() + rad) + 1))
    c0 = int(max(0, math.floor(uv[:, 0].min() - rad)))
    c1 = int(min(cols, math.ceil(uv[:, 0].max() + rad) + 1))
    out = np.ones((rows, cols))
    if r1 > r0 and c1 > c0:
        out[r0:r1, c0:c1] = _tracer_transmission(camera, scene, ps, srcs, (r0, r1, c0, c1),
                                                 supersample)
    return out


def _write_stack(path, frames, shape, dtype, rate_hz, write_metadata, compression):
    import tifffile

    meta = {"frame_rate_hz": rate_hz} if write_metadata else {}
    with tifffile.TiffWriter(path) as tw:
        tw.write(frames, shape=shape, dtype=dtype, photometric="minisblack",
                 metadata=meta or None, compression=compression,
                 description=None if write_metadata else "independent render")


def geometry_toml(rec: Recording, *, opaque_diameter_m="given", omega_rad_s=None,
                  exposure=True, wall_kind="smooth", case=None) -> str:
    """A geometry file for ``tracking`` describing the camera and scene as a lab would.

    ``opaque_diameter_m=None`` leaves the core diameter out (to be estimated);
    ``omega_rad_s`` overrides the rate written (e.g. rpm written as rad/s);
    ``exposure=False`` leaves ``exposure_s`` out (default one frame period);
    ``case`` adds entries to the ``[case]`` table (numbers or strings).
    """
    cam, sc = rec.camera, rec.scene
    centre, _ = cam.project(np.zeros(3))
    pp = cam.principal
    sod = float(-(cam.source @ cam.beam))
    omega = sc.omega_rad_s if omega_rad_s is None else omega_rad_s
    lines = ["[geometry]", f"source_to_detector_m = {cam.sdd_m!r}",
             f"source_to_axis_m = {sod!r}", f"pixel_size_m = {cam.pixel_m!r}",
             f"image_shape_px = [{cam.shape[0]}, {cam.shape[1]}]",
             f"centre_px = [{float(centre[0])!r}, {float(centre[1])!r}]",
             f"principal_point_px = [{float(pp[0])!r}, {float(pp[1])!r}]",
             f'view = "{cam.view}"', "axis_angle_rad = 0.0",
             f"focal_spot_sigma_m = {cam.focal_spot_m!r}",
             f"detector_blur_px = {cam.detector_blur_px!r}",
             "", "[tumbler]", f"radius_m = {sc.radius_m!r}", f"wall_thickness_m = {sc.wall_m!r}",
             f"omega_rad_s = {float(omega)!r}",
             "", "[tracer]", f"diameter_m = {sc.tracer_d_m!r}",
             f"core_attenuation_1_m = {sc.core_mu_1_m!r}"]
    if opaque_diameter_m is not None:
        d = sc.core_d_m if opaque_diameter_m == "given" else float(opaque_diameter_m)
        lines.append(f"opaque_diameter_m = {d!r}")
    lines += ["", "[recording]", f"frame_rate_hz = {rec.rate_hz!r}"]
    if exposure:
        lines.append(f"exposure_s = {rec.exposure_s!r}")
    lines += ["", "[case]", f'wall_kind = "{wall_kind}"', f"fill_fraction = {sc.fill!r}",
              f"bed_particle_diameter_m = {sc.bead_d_m!r}"]
    for key, value in (case or {}).items():
        lines.append(f"{key} = " + (json.dumps(value) if isinstance(value, str)
                                    else repr(float(value))))
    return "\n".join(lines) + "\n"


def truth_json(rec: Recording) -> str:
    """The truth as JSON (for a bench's record)."""
    return json.dumps(dict(rate_hz=rec.rate_hz, exposure_s=rec.exposure_s,
                           circulations=rec.circulations))
