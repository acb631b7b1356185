"""Forward model: synthetic cone-beam X-ray recordings of a tracer in a tumbler.

Physics rendered, per frame:

1. Cone beam from a point source (the focal spot's extent enters as a
   Gaussian blur of sigma ``focal_spot_sigma_m * (M - 1)`` on the detector,
   ``M`` the magnification of the object), plus the detector's own blur.
2. Beer-Lambert attenuation ``I = I0 exp(-sum mu_k l_k)`` along each ray of
   the container wall (a spherical shell), the bed and the tracer's opaque
   core (a sphere). The bed is rendered as a *smooth slab*: the part of the
   sphere below a flat free surface tilted by the dynamic angle of repose,
   of uniform effective attenuation (bead-scale texture is not rendered).
   The tracer's plastic shell is taken as attenuating like the bed it
   displaces (it is density-matched), so only the core casts a shadow.
   Optionally, scattered X-rays: a broad background the tracer does not block.
3. Pixel integration (``supersample**2`` rays per pixel for the tracer),
   Poisson photon noise, a detector gain map (smooth non-uniformity, pixel
   gain scatter, an optional gradient), gain in ADU per photon and a dark
   offset, quantised to 8 or 16 bit.

Flat (open-beam average) and dark frames are rendered with the same gain
map, so flat/dark correction recovers the transmission.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError
from tumblerlab.sphere import fill_level_z

from . import _forward_kernels as fk
from .geometry import Geometry

__all__ = ["RenderSettings", "Renderer", "RenderedStack", "render_stack", "cramer_rao_bound",
           "circulation_path"]


@dataclass(frozen=True)
class RenderSettings:
    """Source, detector and scene parameters of the renderer (SI units).

    Parameters
    ----------
    photons_per_pixel : float
        Mean open-beam photons per pixel per frame.
    gain_adu_per_photon : float or None
        Detector gain; ``None`` scales the open beam to 80 % of full scale.
    dark_adu : float or None
        Dark offset [ADU]; ``None``: 100 for 16 bit, 2 for 8 bit.
    bit_depth : {8, 16}
        Output sample depth.
    bed_attenuation_1_m, wall_attenuation_1_m : float
        Effective linear attenuation of the bed (packed beads) and of the
        container wall [1/m].
    fill_fraction : float or None
        Bed volume fraction; ``None`` takes the geometry's ``[case]``.
    repose_angle_rad : float
        Tilt of the free surface about ``x``; it rises towards ``+y``.
    surface_width_m : float
        Width over which the bed's solid fraction falls to zero across the
        free surface (a rough, dilated surface; 0 for a sharp plane).
    flat_nonuniformity : float
        Relative amplitude of the smooth gain variation across the detector.
    pixel_gain_scatter : float
        Relative std of pixel-to-pixel gain.
    gain_gradient_per_px : tuple of float
        Linear gain gradient ``(du, dv)`` [1/px] of the detector (removed by
        flat correction).
    scene_gradient_per_px : tuple of float
        Gradient ``(du, dv)`` [1/px] of the transmitted intensity that is *not*
        in the flat (e.g. a thickness gradient): multiplies the image by
        ``exp(g . (uv - centre))``.
    scatter_fraction : float
        Scattered X-rays reaching the detector, as a fraction of the (broadly
        smoothed) primary transmission; the tracer does not block them.
    supersample : int
        Rays per pixel along each side for the tracer core.
    flat_frames : int
        Number of open-beam frames averaged into the flat (0: noise-free).
    noise : bool
        Apply Poisson noise.
    """

    photons_per_pixel: float = 2.0e4
    gain_adu_per_photon: float | None = None
    dark_adu: float | None = None
    bit_depth: int = 16
    bed_attenuation_1_m: float = 15.0
    wall_attenuation_1_m: float = 20.0
    fill_fraction: float | None = None
    repose_angle_rad: float = math.radians(30.0)
    surface_width_m: float = 3e-3
    flat_nonuniformity: float = 0.05
    pixel_gain_scatter: float = 0.01
    gain_gradient_per_px: tuple = (0.0, 0.0)
    scene_gradient_per_px: tuple = (0.0, 0.0)
    scatter_fraction: float = 0.0
    supersample: int = 12
    flat_frames: int = 64
    noise: bool = True

    def full_scale(self) -> int:
        if self.bit_depth not in (8, 16):
            raise TumblerError(f"render: bit_depth must be 8 or 16; got {self.bit_depth}")
        return 2 ** self.bit_depth - 1

    def dark(self) -> float:
        if self.dark_adu is not None:
            return float(self.dark_adu)
        return 2.0 if self.bit_depth == 8 else 100.0

    def gain(self) -> float:
        if self.gain_adu_per_photon is not None:
            return float(self.gain_adu_per_photon)
        return 0.8 * (self.full_scale() - self.dark()) / (
            self.photons_per_pixel * (1 + 3 * self.flat_nonuniformity))


class Renderer:
    """Renders frames of one geometry; the static scene is computed once.

    Parameters
    ----------
    geometry : Geometry
    settings : RenderSettings, optional
    rng : numpy.random.Generator or int, optional
        Source of the gain map's randomness and of the noise.
    """

    def __init__(self, geometry: Geometry, settings: RenderSettings | None = None, rng=None):
        self.geometry = geometry
        self.settings = settings or RenderSettings()
        self.rng = np.random.default_rng(rng)
        self.full_scale = self.settings.full_scale()
        self._gain = self.settings.gain()
        g = geometry
        self._eu, self._ev, self._b = (np.ascontiguousarray(r) for r in g.basis)
        self._s = np.array(g.source_position_m)   # a writable copy for the kernels
        self._pp = g.principal_point
        self._pix_over_sdd = g.pixel_size_m / g.source_to_detector_m
        self.gain_map = self._make_gain_map()
        self.background_transmission = self._make_background()
        self.scatter_transmission = self._make_scatter()

    # ------------------------------------------------------------- static scene
    def _make_gain_map(self):
        s, (rows, cols) = self.settings, self.geometry.image_shape_px
        vv, uu = np.mgrid[0:rows, 0:cols].astype(float)
        uc, vc = (cols - 1) / 2, (rows - 1) / 2
        phase = self.rng.uniform(0, 2 * np.pi, size=4)
        smooth = 1 + s.flat_nonuniformity * (
            np.sin(2 * np.pi * uu / cols + phase[0]) * np.cos(np.pi * vv / rows + phase[1])
            + 0.5 * np.sin(3 * np.pi * (uu + vv) / (rows + cols) + phase[2]))
        ramp = 1 + s.gain_gradient_per_px[0] * (uu - uc) + s.gain_gradient_per_px[1] * (vv - vc)
        if np.any(ramp <= 0.05):
            raise TumblerError("render: gain_gradient_per_px is too steep for this frame size "
                               "(the gain would become negative)")
        scatter = 1 + s.pixel_gain_scatter * self.rng.standard_normal((rows, cols))
        return smooth * ramp * np.clip(scatter, 0.5, 1.5)

    def _make_background(self):
        g, s = self.geometry, self.settings
        rows, cols = g.image_shape_px
        fill = g.case["fill_fraction"] if s.fill_fraction is None else s.fill_fraction
        h = fill_level_z(fill, g.tumbler_radius_m)
        beta = s.repose_angle_rad
        n = np.array([0.0, -math.sin(beta), math.cos(beta)])
        att = fk.background_attenuation(rows, cols, self._pp[0], self._pp[1], self._pix_over_sdd,
                                        self._eu, self._ev, self._b, self._s, g.tumbler_radius_m,
                                        g.wall_thickness_m, s.wall_attenuation_1_m,
                                        s.bed_attenuation_1_m, n, h, s.surface_width_m)
        t = np.exp(-att)
        from scipy.ndimage import gaussian_filter
        t = gaussian_filter(t, float(g.blur_sigma_px(g.source_to_axis_m)), mode="nearest")
        vv, uu = np.mgrid[0:rows, 0:cols].astype(float)
        gu, gv = s.scene_gradient_per_px
        if gu or gv:
            t = t * np.exp(gu * (uu - (cols - 1) / 2) + gv * (vv - (rows - 1) / 2))
        return t

    def _make_scatter(self):
        f = self.settings.scatter_fraction
        if f <= 0:
            return None
        from scipy.ndimage import gaussian_filter
        rows, cols = self.geometry.image_shape_px
        return f * gaussian_filter(self.background_transmission, 0.15 * min(rows, cols),
                                   mode="nearest")

    # ------------------------------------------------------------------ tracer
    def tracer_patch(self, position_m):
        """Blurred, pixel-integrated core transmission around a tracer position.

        Returns
        -------
        (row0, col0, patch) : int, int, ndarray of shape (h, w)
            ``patch`` multiplies the frame's pixels from ``[row0, col0]``;
            ``None`` for the patch when the tracer is out of the frame.
        """
        g, s = self.geometry, self.settings
        p = np.asarray(position_m, float)
        uv, w = g.project(p)
        r_img = 0.5 * float(g.apparent_diameter_px(w, uv)) / float(g.off_axis_cos(uv)) ** 2
        sigma = float(g.blur_sigma_px(w))
        half = int(math.ceil(r_img + 4 * sigma + 3))
        u0, v0 = int(round(uv[0])) - half, int(round(uv[1])) - half
        n = 2 * half + 1
        rows, cols = g.image_shape_px
        if u0 + n <= 0 or v0 + n <= 0 or u0 >= cols or v0 >= rows:
            return v0, u0, None
        sub = int(s.supersample)
        t = fk.core_transmission(float(u0), float(v0), n, n, sub, self._pp[0], self._pp[1],
                                 self._pix_over_sdd, self._eu, self._ev, self._b, self._s, p,
                                 0.5 * g.opaque_diameter_m, g.core_attenuation_1_m)
        from scipy.ndimage import gaussian_filter
        if sigma > 0:
            t = gaussian_filter(t, sigma * sub, mode="nearest", truncate=5.0)
        t = t.reshape(n, sub, n, sub).mean(axis=(1, 3))
        return v0, u0, t

    def expected_photons(self, position_m=None):
        """Noise-free photon counts (rows, cols) of a frame with the tracer at ``position_m``.

        ``position_m`` of ``None`` (or NaN) renders the scene without tracer
        (a hidden tracer).
        """
        lam = self.settings.photons_per_pixel * self.gain_map * self.background_transmission
        if position_m is not None and np.all(np.isfinite(position_m)):
            lam = lam.copy()
            r0, c0, patch = self.tracer_patch(position_m)
            if patch is not None:
                _multiply_clipped(lam, r0, c0, patch)
        if self.scatter_transmission is not None:
            lam = lam + self.settings.photons_per_pixel * self.gain_map * self.scatter_transmission
        return lam

    def to_adu(self, photons):
        """Detector output (noise already applied to ``photons``) as uint8/uint16."""
        adu = photons * self._gain + self.settings.dark()
        dtype = np.uint8 if self.settings.bit_depth == 8 else np.uint16
        return np.clip(np.rint(adu), 0, self.full_scale).astype(dtype)

    def frame(self, position_m=None):
        """One noisy frame (rows, cols) in detector units (uint8 or uint16)."""
        lam = self.expected_photons(position_m)
        counts = self.rng.poisson(lam).astype(float) if self.settings.noise else lam
        return self.to_adu(counts)

    def flat(self):
        """Open-beam frame [ADU] averaged over ``flat_frames`` (float32)."""
        lam = self.settings.photons_per_pixel * self.gain_map
        n = self.settings.flat_frames
        if self.settings.noise and n > 0:
            lam = self.rng.poisson(lam * n) / n
        return (lam * self._gain + self.settings.dark()).astype(np.float32)

    def dark(self):
        """Dark frame [ADU] (float32)."""
        rows, cols = self.geometry.image_shape_px
        return np.full((rows, cols), self.settings.dark(), np.float32)


def _multiply_clipped(image, r0, c0, patch):
    rows, cols = image.shape
    h, w = patch.shape
    a0, b0 = max(r0, 0), max(c0, 0)
    a1, b1 = min(r0 + h, rows), min(c0 + w, cols)
    if a1 > a0 and b1 > b0:
        image[a0:a1, b0:b1] *= patch[a0 - r0:a1 - r0, b0 - c0:b1 - c0]


@dataclass
class RenderedStack:
    """What :func:`render_stack` wrote, with the truth.

    Attributes
    ----------
    path : Path or None
        The multi-page TIFF (None when rendered in memory).
    frames : ndarray of shape (n, rows, cols) or None
        The frames, when rendered in memory.
    flat_path, dark_path : Path or None
        Flat and dark frames (single-page float32 TIFF).
    flat, dark : ndarray (rows, cols)
    t_s : ndarray (n,)
        Frame times [s].
    positions_m : ndarray (n, 3)
        True tracer positions [m] (NaN where hidden).
    uv_px : ndarray (n, 2)
        True projected positions [px].
    depth_m : ndarray (n,)
        True depths along the beam [m].
    frame_rate_hz : float
    """

    path: Path | None
    frames: np.ndarray | None
    flat_path: Path | None
    dark_path: Path | None
    flat: np.ndarray
    dark: np.ndarray
    t_s: np.ndarray
    positions_m: np.ndarray
    uv_px: np.ndarray
    depth_m: np.ndarray
    frame_rate_hz: float
    extra: dict = field(default_factory=dict)


def render_stack(path_t_xyz, geometry: Geometry, out_path=None, *, settings=None, rng=None,
                 compression=None, progress=False) -> RenderedStack:
    """Render a recording of a tracer moving along a known path.

    Each frame is an instantaneous exposure at its time (the TIFF says
    ``exposure_s = 0``): no motion blur. ``tests/xray_truth.py`` renders
    frame-long exposures independently of this model.

    Parameters
    ----------
    path_t_xyz : array_like of shape (n, 4)
        Columns ``t`` [s] (uniformly spaced) and ``x, y, z`` [m] in the tumbler
        frame; a row with NaN position renders a frame without the tracer.
    geometry : Geometry
    out_path : str or Path, optional
        Multi-page TIFF to write (uncompressed and contiguous by default, so it
        can be memory-mapped); flat and dark go beside it as
        ``<stem>_flat.tif`` and ``<stem>_dark.tif``. Without it the frames are
        returned in memory.
    settings : RenderSettings, optional
    rng : numpy.random.Generator or int, optional
    compression : str, optional
        tifffile compression (e.g. ``"zlib"``) for small sample files.
    progress : bool
        Show a progress bar.

    Returns
    -------
    RenderedStack
    """
    path_t_xyz = np.asarray(path_t_xyz, float)
    if path_t_xyz.ndim != 2 or path_t_xyz.shape[1] != 4 or len(path_t_xyz) < 1:
        raise TumblerError(f"render_stack: path_t_xyz must have shape (n, 4) with columns "
                           f"t, x, y, z; got {path_t_xyz.shape}")
    t = path_t_xyz[:, 0]
    dt = np.diff(t)
    if len(t) > 1 and (np.any(dt <= 0) or np.ptp(dt) > 1e-6 * np.mean(dt)):
        raise TumblerError("render_stack: times must be uniformly spaced and increasing")
    rate = float(f"{1.0 / float(np.mean(dt)):.9g}") if len(t) > 1 else (geometry.frame_rate_hz
                                                                         or 1.0)
    renderer = Renderer(geometry, settings, rng)
    pos = path_t_xyz[:, 1:]
    uv, depth = geometry.project(pos)
    flat, dark = renderer.flat(), renderer.dark()
    frames, flat_path, dark_path = None, None, None
    import tifffile
    from tqdm import tqdm
    it = tqdm(range(len(t)), desc="render", unit="frame", disable=not progress)
    if out_path is None:
        frames = np.stack([renderer.frame(pos[i]) for i in it])
    else:
        out_path = Path(out_path)
        flat_path = out_path.with_name(out_path.stem + "_flat.tif")
        dark_path = out_path.with_name(out_path.stem + "_dark.tif")
        tifffile.imwrite(flat_path, flat)
        tifffile.imwrite(dark_path, dark)
        rows, cols = geometry.image_shape_px
        dtype = np.uint8 if renderer.settings.bit_depth == 8 else np.uint16

        def frames_iter():
            for i in it:
                yield renderer.frame(pos[i])
        with tifffile.TiffWriter(out_path, bigtiff=len(t) * flat.size * 2 > 3.5e9) as tw:
            tw.write(frames_iter(), shape=(len(t), rows, cols), dtype=dtype,
                     photometric="minisblack", compression=compression,
                     metadata={"frame_rate_hz": rate, "exposure_s": 0.0})
    return RenderedStack(path=out_path, frames=frames, flat_path=flat_path, dark_path=dark_path,
                         flat=flat, dark=dark, t_s=t, positions_m=pos, uv_px=uv, depth_m=depth,
                         frame_rate_hz=rate)


def cramer_rao_bound(renderer: Renderer, position_m, step_px=0.01):
    """Cramer-Rao bound of the tracer's image position for Poisson noise.

    Fisher information of the pixel counts ``lambda_i`` (Poisson) with respect
    to the image position ``(u, v)``, the depth (through the apparent size)
    and the nuisance parameters of an unknown local background (its level and
    its slopes and curvatures in ``u`` and ``v``, and an unblocked offset such as
    scatter, as any estimator must find them),
    ``F_jk = sum_i d_j lambda_i d_k lambda_i / lambda_i``,
    with derivatives by central differences of the noise-free renderer.

    Returns
    -------
    ndarray of shape (3,)
        Lower bounds of the standard deviation of ``u`` [px], ``v`` [px] and
        depth [m].
    """
    g = renderer.geometry
    p = np.asarray(position_m, float)
    uv, w = g.project(p)
    e_u, e_v, b = g.basis
    px_m = g.pixel_size_m * w / g.source_to_detector_m
    ray = g.ray_direction(uv)
    dw = 1e-3 * w
    steps = [step_px * px_m * e_u, step_px * px_m * e_v, ray * dw / float(ray @ b)]
    scales = [step_px, step_px, dw]
    lam0 = renderer.expected_photons(p)
    r0, c0, patch = renderer.tracer_patch(p)
    sl = (slice(max(r0, 0), r0 + patch.shape[0]), slice(max(c0, 0), c0 + patch.shape[1]))
    derivs = []
    for step, scale in zip(steps, scales):
        hi = renderer.expected_photons(p + step)[sl]
        lo = renderer.expected_photons(p - step)[sl]
        derivs.append((hi - lo) / (2 * scale))
    lam = lam0[sl]
    rr, cc = np.mgrid[sl[0], sl[1]]
    derivs.append(lam)                       # d lambda / d (log background scale)
    derivs.append(lam * (cc - uv[0]))        # ... / d (background slope along u)
    derivs.append(lam * (rr - uv[1]))        # ... / d (background slope along v)
    derivs.append(lam * (cc - uv[0]) ** 2)   # ... / d (background curvatures)
    derivs.append(lam * (rr - uv[1]) ** 2)
    derivs.append(lam * (cc - uv[0]) * (rr - uv[1]))
    derivs.append(renderer.settings.photons_per_pixel * renderer.gain_map[sl])  # ... / d offset
    fisher = np.array([[np.sum(a * c / lam) for c in derivs] for a in derivs])
    cov = np.linalg.inv(fisher)
    return np.sqrt(np.diag(cov)[:3])


def circulation_path(geometry: Geometry, n_frames: int, frame_rate_hz: float, *,
                     radii_m=(0.045, 0.055), x_m=-0.03, flowing_speed_m_s=0.15,
                     layer_depth_m=5e-3, jitter_m=0.0,
                     axial_step_m=0.0, repose_angle_rad=math.radians(30.0),
                     fill_fraction=None, start_angle_rad=None, rng=None):
    """A kinematic tracer path through the fixed bed and the flowing layer.

    In the fixed bed the tracer turns rigidly at ``geometry.omega_rad_s`` on a
    circle of radius ``rho`` (cycling through ``radii_m``) at axial position
    ``x``; when it reaches the free surface (the plane through the fill level
    tilted by ``repose_angle_rad``, rising towards ``+y``) it runs straight
    down the surface at ``flowing_speed_m_s`` to where its next circle meets
    the surface (``layer_depth_m`` below it), with an axial step of
    ``axial_step_m`` (times a standard
    normal when ``rng`` is given). ``jitter_m`` adds an independent Gaussian
    deviation of that size to every coordinate of every sample (a rattling
    tracer and a creeping bed; needs ``rng``).

    Returns
    -------
    ndarray of shape (n_frames, 4)
        Columns ``t`` [s], ``x, y, z`` [m].
    """
    omega = geometry.omega_rad_s
    if omega is None or omega <= 0:
        raise TumblerError("circulation_path: the geometry needs omega_rad_s > 0")
    fill = geometry.case["fill_fraction"] if fill_fraction is None else fill_fraction
    h = fill_level_z(fill, geometry.tumbler_radius_m)
    beta = repose_angle_rad
    gen = None if rng is None else np.random.default_rng(rng)
    t_out = np.arange(n_frames) / frame_rate_hz
    out = np.empty((n_frames, 4))
    out[:, 0] = t_out

    def arc_limits(rho):
        a = math.asin(max(-1.0, min(1.0, h / rho)))
        return math.pi - a + beta, 2 * math.pi + a + beta   # entry (downstream), exit (upstream)

    # build segments until the path covers the duration
    segs = []  # (t0, t1, kind, data)
    t0, k, x = 0.0, 0, x_m
    rho = radii_m[0]
    phi_in, phi_out = arc_limits(rho)
    phi = phi_in + 0.3 * (phi_out - phi_in) if start_angle_rad is None else start_angle_rad
    t_end = t_out[-1] + 1.0 / frame_rate_hz
    while t0 <= t_end:
        dur = (phi_out - phi) / omega
        segs.append((t0, t0 + dur, "bed", (x, rho, phi)))
        t0 += dur
        p_exit = np.array([x, rho * math.cos(phi_out), rho * math.sin(phi_out)])
        k += 1
        rho = radii_m[k % len(radii_m)]
        phi_in, phi_out = arc_limits(rho)
        dx = axial_step_m * (gen.standard_normal() if gen is not None else 1.0)
        x = x + dx
        p_entry = np.array([x, rho * math.cos(phi_in), rho * math.sin(phi_in)])
        sink = -layer_depth_m * np.array([0.0, -math.sin(beta), math.cos(beta)])
        dur = float(np.linalg.norm(p_entry - p_exit)) / flowing_speed_m_s
        segs.append((t0, t0 + dur, "layer", (p_exit, p_entry, sink)))
        t0 += dur
        phi = phi_in
    for s0, s1, kind, data in segs:
        sel = (t_out >= s0) & (t_out < s1)
        tt = t_out[sel] - s0
        if kind == "bed":
            xb, rb, pb = data
            ang = pb + omega * tt
            out[sel, 1] = xb
            out[sel, 2] = rb * np.cos(ang)
            out[sel, 3] = rb * np.sin(ang)
        else:
            a, b, sink = data
            f = (tt / (s1 - s0))[:, None]
            # straight down the surface, dipping ``layer_depth_m`` below it mid-way
            out[sel, 1:] = a + f * (b - a) + np.sin(np.pi * f) * sink
    if jitter_m > 0:
        if gen is None:
            raise TumblerError("circulation_path: jitter_m needs an rng")
        out[:, 1:] += jitter_m * gen.standard_normal((n_frames, 3))
    return out
