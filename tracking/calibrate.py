"""What the recording itself tells about its geometry, with uncertainties.

- :func:`estimate_polarity`: whether attenuating objects are dark (+1, a
  normal radiograph) or bright (-1, an inverted video).
- :func:`estimate_outline`: centre and radius [px] of the container's
  silhouette (a sphere of known outer radius), hence the image centre and
  the scale: ``source_to_axis_m = R_outer / sin(atan(r_img p / SDD))``.
- :func:`estimate_axis_angle`: the rotation axis' direction in the image from
  the fixed-bed segments (each stays in a plane ``x = const``).
- The rotation rate from the steady advance in the fixed bed is
  :func:`tracking.correct.estimate_omega_from_positions`, refined per
  segment by :func:`tracking.correct.refine_solid_body`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import Geometry

__all__ = ["Outline", "estimate_outline", "estimate_polarity", "estimate_axis_angle"]


@dataclass
class Outline:
    """The container's silhouette in one frame.

    Attributes
    ----------
    centre_px : (float, float)
        ``(u, v)`` of the circle's centre, with one-sigma ``centre_err_px``.
    radius_px, radius_err_px : float
        Radius and its one-sigma error (fit scatter plus a 2.5 px allowance
        for where on the blurred, sqrt-shaped edge of the wall the threshold
        falls: the scale from the outline is a check to about 1 %, the centre is
        good to a few hundredths of a pixel).
    n_points : int
        Edge points fitted.
    """

    centre_px: tuple
    centre_err_px: float
    radius_px: float
    radius_err_px: float
    n_points: int

    def source_to_axis_m(self, geometry: Geometry):
        """Source-to-axis distance [m] implied by the radius, and its error."""
        def sod(r_px):
            tan_a = r_px * geometry.pixel_size_m / geometry.source_to_detector_m
            return geometry.outer_radius_m / math.sin(math.atan(tan_a))
        value = sod(self.radius_px)
        r, e = self.radius_px, self.radius_err_px
        err = abs(sod(r + e) - sod(r - e)) / 2
        return value, err


def _signal(frame, dark, polarity, full_scale):
    f = np.asarray(frame, np.float64)
    if polarity < 0:
        f = full_scale - f
    if dark is not None:
        f = f - dark
    return f


def estimate_polarity(frame, geometry: Geometry, dark=None, full_scale=65535.0):
    """+1 when the container is darker than the open beam around it, else -1.

    Returns
    -------
    polarity : int
    contrast : float
        Relative brightness difference outside minus inside (positive for +1).
    """
    f = _signal(frame, dark, 1, full_scale)
    rows, cols = f.shape
    vv, uu = np.mgrid[0:rows:2, 0:cols:2]
    uc, vc = geometry.centre_px
    rr = np.hypot(uu - uc, vv - vc)
    r_out = geometry.outline_radius_px()
    sub = f[::2, ::2]
    inside = sub[rr < 0.7 * r_out]
    outside = sub[rr > 1.08 * r_out]
    if inside.size < 100 or outside.size < 100:
        # outline fills the frame: the middle of a radiograph is its darkest part
        inside = sub[rr < 0.3 * min(rows, cols)]
        outside = sub[rr > 0.45 * min(rows, cols)]
    a, b = float(np.median(inside)), float(np.median(outside))
    contrast = (b - a) / max(abs(a) + abs(b), 1e-12)
    return (1 if contrast >= 0 else -1), contrast


def estimate_outline(attenuation, threshold=None) -> Outline | None:
    """Fit a circle to the silhouette of the container in an attenuation image.

    Parameters
    ----------
    attenuation : ndarray (rows, cols)
        ``-ln(I/I0)`` of a frame.
    threshold : float, optional
        Attenuation level of the edge; Otsu's threshold by default.

    Returns
    -------
    Outline or None
        ``None`` when less than 60 % of the outline is in view.
    """
    import cv2
    from skimage.filters import threshold_otsu

    from scipy.ndimage import gaussian_filter

    a = gaussian_filter(np.asarray(attenuation, np.float64), 1.0)
    if threshold is None:
        # the silhouette's outer edge: just above the open beam (a bed inside may be far
        # darker than the container, so not Otsu's mid-level)
        sub = a[::2, ::2]
        outside = sub[sub <= np.percentile(sub, 4)]          # the open beam's corners
        lo = float(np.median(outside))
        noise = float(1.4826 * np.median(np.abs(outside - lo)))
        mid = float(threshold_otsu(sub))
        level = lo + min(max(8 * noise, 0.01), 0.5 * (mid - lo))
    else:
        level = threshold
    mask = (a > level).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)[:, 0, :].astype(float)
    rows, cols = a.shape
    keep = (c[:, 0] > 1) & (c[:, 0] < cols - 2) & (c[:, 1] > 1) & (c[:, 1] < rows - 2)
    c = c[keep]
    if len(c) < 50:
        return None
    # sub-pixel edge: move each contour point along the local radial direction
    u, v = c[:, 0], c[:, 1]
    A = np.column_stack([u, v, np.ones_like(u)])
    rhs = u ** 2 + v ** 2
    sol, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    uc, vc = sol[0] / 2, sol[1] / 2
    radius = math.sqrt(sol[2] + uc ** 2 + vc ** 2)
    uc, vc, radius = _refine_edge(a, level, uc, vc, radius)
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    pts_r = _edge_radii(a, level, uc, vc, radius, ang)
    ok = np.isfinite(pts_r)
    if ok.sum() < 50 or ok.mean() < 0.6:
        return None   # less than 60 % of the outline in view: not a reliable circle
    resid = pts_r[ok] - radius
    scatter = float(np.std(resid))
    n = int(ok.sum())
    return Outline(centre_px=(float(uc), float(vc)),
                   centre_err_px=float(scatter * math.sqrt(2.0 / n)),
                   radius_px=float(radius),
                   radius_err_px=float(math.hypot(scatter / math.sqrt(n), 2.5)),
                   n_points=n)


def _edge_radii(a, level, uc, vc, radius, ang):
    """Radius at which the attenuation crosses ``level`` along rays from the centre."""
    from scipy.ndimage import map_coordinates

    rs = np.linspace(radius - 12, radius + 12, 241)
    uu = uc + np.outer(np.cos(ang), rs)
    vv = vc + np.outer(np.sin(ang), rs)
    prof = map_coordinates(a, [vv.ravel(), uu.ravel()], order=1, cval=np.nan).reshape(uu.shape)
    out = np.full(len(ang), np.nan)
    for k in range(len(ang)):
        p = prof[k]
        if not np.all(np.isfinite(p)):
            continue
        above = p > level
        idx = np.flatnonzero(above[:-1] & ~above[1:])
        if len(idx) == 0:
            continue
        i = idx[-1]
        f = (p[i] - level) / (p[i] - p[i + 1])
        out[k] = rs[i] + f * (rs[1] - rs[0])
    return out


def _refine_edge(a, level, uc, vc, radius):
    ang = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    for _ in range(2):
        r = _edge_radii(a, level, uc, vc, radius, ang)
        ok = np.isfinite(r)
        if ok.sum() < 50:
            break
        u = uc + r[ok] * np.cos(ang[ok])
        v = vc + r[ok] * np.sin(ang[ok])
        A = np.column_stack([u, v, np.ones_like(u)])
        sol, *_ = np.linalg.lstsq(A, u ** 2 + v ** 2, rcond=None)
        uc, vc = sol[0] / 2, sol[1] / 2
        radius = math.sqrt(sol[2] + uc ** 2 + vc ** 2)
    return uc, vc, radius


def estimate_axis_angle(geometry: Geometry, uv_px, depth_m, segment):
    """The rotation axis' direction in the image from the fixed-bed segments.

    Each segment keeps ``x`` constant, so the axis is the lateral direction
    along which the pooled within-segment scatter of the de-projected
    positions is smallest.

    Returns
    -------
    angle_rad, err_rad : float
        ``axis_angle_rad`` of the geometry (see :mod:`tracking.geometry`) and
        its one-sigma error; NaN without at least two segments.
    """
    g = geometry.replace(axis_angle_rad=0.0, image_mirrored=False)
    seg = np.asarray(segment)
    ids = [s for s in np.unique(seg) if s >= 0]
    if len(ids) < 1:
        return math.nan, math.nan
    pos = g.deproject(np.asarray(uv_px, float), np.asarray(depth_m, float))
    e_u, e_v, _ = g.basis
    cov = np.zeros((2, 2))
    angles = []
    for s in ids:
        sel = seg == s
        lat = np.column_stack([pos[sel] @ e_u, pos[sel] @ e_v])
        lat -= lat.mean(axis=0)
        c = lat.T @ lat
        cov += c
        wv, vec = np.linalg.eigh(c)
        angles.append(math.atan2(vec[1, 0], vec[0, 0]))
    wv, vec = np.linalg.eigh(cov)
    angle = math.atan2(vec[1, 0], vec[0, 0])
    # the axis image of angle 0 is +u; fold into (-pi/2, pi/2]
    angle = (angle + math.pi / 2) % math.pi - math.pi / 2
    if geometry.image_mirrored:
        angle = -angle
    folded = [((x - angle + math.pi / 2) % math.pi) - math.pi / 2 for x in angles]
    err = float(np.std(folded) / math.sqrt(len(folded))) if len(folded) > 1 else \
        float(math.sqrt(wv[0] / max(wv[1], 1e-30)))
    return float(angle), err
