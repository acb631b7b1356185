"""Cone-beam imaging geometry of a tumbler recording, read from a TOML file.

Conventions
-----------
- Image coordinates are ``(u, v)`` in pixels: ``u`` is the column index,
  ``v`` the row index, and the centre of pixel ``[row, col]`` is at
  ``(u, v) = (col, row)``. Arrays are indexed ``[row, col] = [v, u]``.
- The X-ray source is a point ``S``; the beam's central direction ``b``
  (unit vector, source towards detector) is normal to the flat detector, at
  ``source_to_detector_m`` (SDD) from the source. The foot of that normal is
  the principal point ``(u_p, v_p)``.
- The plane through the tumbler centre normal to ``b`` lies
  ``source_to_axis_m`` (SOD) from the source. The tumbler centre (the point
  of the rotation axis on the equator) images at ``centre_px``.
- "Depth" ``w`` of a point is its distance from the source along ``b``;
  its magnification is ``SDD / w``.
- Top view (default): ``b = (0, 0, -1)``, looking down along gravity; the
  image shows ``x`` (the axis) and ``y``; depth is ``-z`` measured from the
  source above. Side view: ``b = (-1, 0, 0)``, looking along the axis; the
  image shows ``y`` and ``z``.
- ``axis_angle_rad`` is the angle from the image's ``+u`` direction to the
  image of the reference direction (``+x`` for a top view or any oblique
  view, ``+y`` for a side view), positive towards ``+v``. With angle 0 a top
  view has ``+x`` along ``+u`` and ``+y`` along ``-v`` (up on a screen); a side
  view has ``+y`` along ``+u`` and ``+z`` along ``-v``. ``image_mirrored``
  flips ``v``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from tumblerlab.config import (check_table, check_value, choice, dumps_toml, flag, number,
                               parse_toml, text, vector)
from tumblerlab.errors import ConfigError
from tumblerlab.frame import rpm_to_rad_s

__all__ = ["Geometry", "TOP_VIEW", "SIDE_VIEW", "paper_like_geometry"]

#: Beam direction (source towards detector) of a top view, looking down along gravity.
TOP_VIEW = (0.0, 0.0, -1.0)
#: Beam direction of a side view, looking along the rotation axis from ``+x``.
SIDE_VIEW = (-1.0, 0.0, 0.0)

_CASE_DEFAULTS = {
    "wall_kind": "smooth",
    "wall_particle_diameter_m": 0.0,
    "fill_fraction": 0.3,
    "bed_particle_diameter_m": 2e-3,
    "bed_particle_density_kg_m3": 2500.0,
    "tracer_density_kg_m3": 2500.0,
    "label": "",
}
#: The ``[case]`` table's keys, declared with their ranges and units.
_CASE_FIELDS = {
    "wall_kind": choice("smooth", "rough", doc="tumbler wall"),
    "wall_particle_diameter_m": number(0.0, None, doc="rough-wall particle diameter "
                                       "(0 for smooth)", unit="m"),
    "fill_fraction": number(0.0, 1.0, lo_open=True, hi_open=True, doc="volume fill"),
    "bed_particle_diameter_m": number(0.0, None, lo_open=True, unit="m"),
    "bed_particle_density_kg_m3": number(0.0, None, lo_open=True, unit="kg/m^3"),
    "tracer_density_kg_m3": number(0.0, None, lo_open=True, unit="kg/m^3"),
    "label": text(doc="the case's name in reports"),
}


@functools.lru_cache(maxsize=64)
def _basis(beam_direction, axis_angle_rad, image_mirrored):
    """Rows ``e_u, e_v, b`` of :attr:`Geometry.basis` (read-only, cached)."""
    b = np.asarray(beam_direction, float)
    b = b / np.linalg.norm(b)
    ref = np.array([1.0, 0.0, 0.0]) if abs(b[0]) < 0.99 else np.array([0.0, 1.0, 0.0])
    a = ref - b * (ref @ b)
    a /= np.linalg.norm(a)
    q = np.cross(b, a)
    c, s = math.cos(axis_angle_rad), math.sin(axis_angle_rad)
    e_u = c * a - s * q
    e_v = s * a + c * q
    if image_mirrored:
        e_v = -e_v
    out = np.stack([e_u, e_v, b])
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Geometry:
    """Everything about a recording that the images alone do not tell.

    Parameters
    ----------
    source_to_detector_m : float
        Source-to-detector distance SDD along the central ray [m].
    source_to_axis_m : float
        Distance from the source to the plane through the tumbler centre
        normal to the beam, SOD [m].
    pixel_size_m : float
        Detector pixel pitch [m].
    image_shape_px : tuple of int
        ``(rows, cols)`` of a frame.
    centre_px : tuple of float
        ``(u, v)`` [px] of the image of the tumbler centre.
    principal_point_px : tuple of float or None
        ``(u, v)`` [px] of the foot of the source's normal on the detector;
        ``None`` means ``centre_px`` (the central ray through the centre).
    beam_direction : tuple of float
        Unit vector (source towards detector) in the tumbler frame.
    axis_angle_rad : float
        In-image rotation, see the module notes [rad].
    image_mirrored : bool
        The detector's rows run the other way.
    tumbler_radius_m : float
        Inner radius of the spherical tumbler [m].
    wall_thickness_m : float
        Thickness of the container wall [m] (for the outline and the renderer).
    omega_rad_s : float or None
        Rotation rate [rad/s] about ``+x``; ``None`` when it is to be
        estimated from the recording.
    tracer_diameter_m : float
        Outer diameter of the tracer [m].
    opaque_diameter_m : float
        Diameter of the tracer's X-ray-opaque core [m]; the size of the shadow
        and so the depth from size use this, not the outer diameter.
    core_attenuation_1_m : float
        Linear attenuation coefficient of the core [1/m].
    focal_spot_sigma_m : float
        Gaussian focal-spot size (one sigma) [m]; the blur it casts on the
        detector is ``sigma * (M - 1)`` for magnification ``M``.
    detector_blur_px : float
        Gaussian blur of the detector (one sigma) [px].
    frame_rate_hz : float or None
        Frame rate [Hz] when the recording does not carry it.
    exposure_s : float or None
        Exposure of one frame [s]: how long the detector integrates while the
        tracer moves (a pulsed source: the pulse length). ``None``: the
        recording's value, else one frame period.
    row_readout_s : float
        Rolling shutter: the delay [s] between the exposures of two successive
        rows (0 for a global shutter); row ``v`` of frame ``i`` is exposed from
        ``i / rate + v * row_readout_s``.
    case : dict
        Track-file metadata not knowable from images (wall kind, fill, bed
        particle diameter and density, tracer density, label).
    source_text : str
        The TOML text the geometry was read from (kept in the track file).
    path : str
        Where it was read from (for messages).
    unspecified : tuple of str
        Fields the file left out that the recording can tell
        (``"centre_px"``, ``"axis_angle_rad"``, ``"opaque_diameter_m"``): the
        pipeline estimates them. A file without ``opaque_diameter_m`` gets a
        provisional half the tracer's diameter, which the pipeline replaces by
        the estimate from the fixed bed (never used silently).
    """

    source_to_detector_m: float = 1.0
    source_to_axis_m: float = 0.5
    pixel_size_m: float = 4e-4
    image_shape_px: tuple = (1024, 1024)
    centre_px: tuple = (511.5, 511.5)
    principal_point_px: tuple | None = None
    beam_direction: tuple = TOP_VIEW
    axis_angle_rad: float = 0.0
    image_mirrored: bool = False
    tumbler_radius_m: float = 0.07
    wall_thickness_m: float = 3e-3
    omega_rad_s: float | None = 6.5 * 2 * math.pi / 60
    tracer_diameter_m: float = 3e-3
    opaque_diameter_m: float = 2e-3
    core_attenuation_1_m: float = 3000.0
    focal_spot_sigma_m: float = 5e-5
    detector_blur_px: float = 0.5
    frame_rate_hz: float | None = None
    exposure_s: float | None = None
    row_readout_s: float = 0.0
    case: dict = field(default_factory=lambda: dict(_CASE_DEFAULTS))
    source_text: str = ""
    path: str = "<geometry>"
    unspecified: tuple = ()

    # ------------------------------------------------------------ building
    def __post_init__(self):
        self.validate()

    @classmethod
    def from_toml(cls, path) -> "Geometry":
        """Read and validate a geometry file.

        The file has tables ``[geometry]``, ``[tumbler]``, ``[tracer]`` and
        optionally ``[recording]`` and ``[case]``; see ``docs/tracking.md``.
        Unknown keys are an error (a typo must not be silently ignored).

        Raises
        ------
        ConfigError
            Naming the file and the field, for a missing file, bad TOML, an
            unknown key, a wrong type or impossible numbers.
        """
        path = Path(path)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ConfigError(f"{path}: geometry file not found") from None
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read the geometry file ({exc})") from None
        return cls.from_toml_text(text, str(path))

    @classmethod
    def from_toml_text(cls, text: str, where: str = "<geometry>") -> "Geometry":
        """Parse geometry TOML text (see :meth:`from_toml`)."""
        doc = parse_toml(text, where)
        known_tables = {"geometry", "tumbler", "tracer", "recording", "case"}
        for key in doc:
            if key not in known_tables:
                raise ConfigError(f"{where}: unknown table or key '{key}' (expected tables "
                                  f"{sorted(known_tables)})")
        kw = {}
        g = dict(doc.get("geometry", {}))
        _take(g, kw, where, "geometry", {
            "source_to_detector_m": float, "source_to_axis_m": float, "pixel_size_m": float,
            "image_shape_px": "pair_int", "centre_px": "pair", "principal_point_px": "pair",
            "beam_direction": "triple", "axis_angle_rad": float, "image_mirrored": bool,
            "focal_spot_sigma_m": float, "detector_blur_px": float})
        view = g.pop("view", None)
        if view is not None:
            if "beam_direction" in kw:
                raise ConfigError(f"{where}: [geometry] give either 'view' or 'beam_direction', "
                                  f"not both")
            if view not in ("top", "side"):
                raise ConfigError(f"{where}: [geometry] 'view' must be \"top\" or \"side\"; "
                                  f"got {view!r}")
            kw["beam_direction"] = TOP_VIEW if view == "top" else SIDE_VIEW
        _no_leftovers(g, where, "geometry")
        t = dict(doc.get("tumbler", {}))
        _take(t, kw, where, "tumbler", {"radius_m": float, "wall_thickness_m": float,
                                        "omega_rad_s": float, "rotation_rate_rpm": float})
        if "radius_m" in kw:
            kw["tumbler_radius_m"] = kw.pop("radius_m")
        if "rotation_rate_rpm" in kw:
            if "omega_rad_s" in kw:
                raise ConfigError(f"{where}: [tumbler] give either 'omega_rad_s' or "
                                  f"'rotation_rate_rpm', not both")
            kw["omega_rad_s"] = float(rpm_to_rad_s(kw.pop("rotation_rate_rpm")))
        elif "omega_rad_s" not in kw:
            kw["omega_rad_s"] = None
        _no_leftovers(t, where, "tumbler")
        tr = dict(doc.get("tracer", {}))
        _take(tr, kw, where, "tracer", {"diameter_m": float, "opaque_diameter_m": float,
                                        "core_attenuation_1_m": float})
        if "diameter_m" in kw:
            kw["tracer_diameter_m"] = kw.pop("diameter_m")
        core_given = "opaque_diameter_m" in kw
        if not core_given:
            # provisional; the pipeline estimates the core from the fixed bed
            kw["opaque_diameter_m"] = 0.5 * kw.get("tracer_diameter_m",
                                                   cls.tracer_diameter_m)
        _no_leftovers(tr, where, "tracer")
        rec = dict(doc.get("recording", {}))
        _take(rec, kw, where, "recording", {"frame_rate_hz": float, "exposure_s": float,
                                            "row_readout_s": float})
        _no_leftovers(rec, where, "recording")
        case = dict(_CASE_DEFAULTS)
        case.update(check_table(doc.get("case", {}), _CASE_FIELDS, f"{where}: [case]"))
        kw["case"] = case
        unspecified = tuple(k for k in ("centre_px", "axis_angle_rad") if k not in kw)
        if not core_given:
            unspecified += ("opaque_diameter_m",)
        if "centre_px" not in kw and "image_shape_px" in kw:
            rows, cols = kw["image_shape_px"]
            kw["centre_px"] = ((cols - 1) / 2.0, (rows - 1) / 2.0)
        return cls(**kw, source_text=text, path=where, unspecified=unspecified)

    def replace(self, **changes) -> "Geometry":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    # ---------------------------------------------------------- validation
    def validate(self) -> "Geometry":
        """Check every number; raise :class:`ConfigError` naming the field."""
        w = self.path
        for f in fields(self):
            if f.name in ("case", "source_text", "path", "image_mirrored", "image_shape_px",
                          "centre_px", "principal_point_px", "beam_direction", "unspecified"):
                continue
            value = getattr(self, f.name)
            if value is None and f.name in ("omega_rad_s", "frame_rate_hz", "exposure_s"):
                continue
            if not isinstance(value, (int, float)) or isinstance(value, bool) \
                    or not math.isfinite(value):
                raise ConfigError(f"{w}: '{f.name}' must be a finite number; got {value!r}")
        for name in ("source_to_detector_m", "source_to_axis_m", "pixel_size_m",
                     "tumbler_radius_m", "tracer_diameter_m", "opaque_diameter_m"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{w}: '{name}' must be > 0; got {getattr(self, name)}")
        for name in ("wall_thickness_m", "core_attenuation_1_m", "focal_spot_sigma_m",
                     "detector_blur_px"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{w}: '{name}' must be >= 0; got {getattr(self, name)}")
        if self.core_attenuation_1_m * self.opaque_diameter_m < 1.0:
            tau = self.core_attenuation_1_m * self.opaque_diameter_m
            raise ConfigError(f"{w}: the tracer core barely attenuates (core_attenuation_1_m * "
                              f"opaque_diameter_m = {tau:.3g}"
                              f" < 1); give the core's attenuation in 1/m")
        if self.exposure_s is not None and self.exposure_s < 0:
            raise ConfigError(f"{w}: [recording] 'exposure_s' must be >= 0; got {self.exposure_s}")
        if self.row_readout_s < 0:
            raise ConfigError(f"{w}: [recording] 'row_readout_s' must be >= 0; got "
                              f"{self.row_readout_s}")
        if self.frame_rate_hz is not None and self.frame_rate_hz <= 0:
            raise ConfigError(f"{w}: 'frame_rate_hz' must be > 0; got {self.frame_rate_hz}")
        r_outer = self.tumbler_radius_m + self.wall_thickness_m
        if self.source_to_axis_m <= r_outer:
            raise ConfigError(f"{w}: the source is inside the tumbler: source_to_axis_m = "
                              f"{self.source_to_axis_m} m but the tumbler's outer radius is "
                              f"{r_outer} m; expected source_to_axis_m > {r_outer}")
        if self.source_to_detector_m <= self.source_to_axis_m + r_outer:
            raise ConfigError(f"{w}: the detector is nearer than the object: "
                              f"source_to_detector_m = {self.source_to_detector_m} m must exceed "
                              f"source_to_axis_m + outer radius = "
                              f"{self.source_to_axis_m + r_outer} m")
        if self.tracer_diameter_m >= self.tumbler_radius_m:
            raise ConfigError(f"{w}: the tracer (diameter_m = {self.tracer_diameter_m} m) is "
                              f"not smaller than the tumbler (radius_m = {self.tumbler_radius_m}"
                              f" m); expected a tracer much smaller than the tumbler")
        if self.opaque_diameter_m > self.tracer_diameter_m:
            raise ConfigError(f"{w}: [tracer] opaque_diameter_m = {self.opaque_diameter_m} m "
                              f"exceeds the tracer's diameter_m = {self.tracer_diameter_m} m")
        shape = self.image_shape_px
        if len(shape) != 2 or any(int(s) != s or s < 16 for s in shape):
            raise ConfigError(f"{w}: 'image_shape_px' must be [rows, cols], each >= 16; "
                              f"got {shape}")
        for name in ("centre_px", "principal_point_px"):
            value = getattr(self, name)
            if value is None:
                continue
            if len(value) != 2 or not all(math.isfinite(c) for c in value):
                raise ConfigError(f"{w}: '{name}' must be [u, v] in pixels; got {value}")
        b = np.asarray(self.beam_direction, float)
        if b.shape != (3,) or not np.all(np.isfinite(b)) or np.linalg.norm(b) < 1e-9:
            raise ConfigError(f"{w}: 'beam_direction' must be a non-zero [bx, by, bz]; "
                              f"got {self.beam_direction}")
        if self.apparent_diameter_px(self.source_to_axis_m) < 2.0:
            raise ConfigError(f"{w}: the tracer's opaque core images to "
                              f"{self.apparent_diameter_px(self.source_to_axis_m):.2f} px; "
                              f"at least 2 px are needed (check pixel_size_m and "
                              f"opaque_diameter_m)")
        if self.case.get("wall_kind") not in ("smooth", "rough"):
            raise ConfigError(f"{w}: [case] 'wall_kind' must be \"smooth\" or \"rough\"; "
                              f"got {self.case.get('wall_kind')!r}")
        return self

    # ------------------------------------------------------------- the frame
    @property
    def beam(self) -> np.ndarray:
        """Unit beam direction ``b`` (source towards detector), shape (3,)."""
        b = np.asarray(self.beam_direction, float)
        return b / np.linalg.norm(b)

    @property
    def basis(self) -> np.ndarray:
        """Rows ``e_u, e_v, b``: tumbler-frame directions of +u, +v and the beam, (3, 3).

        Read-only (computed once per beam, axis angle and mirroring: the geometry is
        frozen, and the projection calls it per point set)."""
        return _basis(tuple(float(c) for c in self.beam_direction), float(self.axis_angle_rad),
                      bool(self.image_mirrored))

    @functools.cached_property
    def principal_point(self) -> np.ndarray:
        """``(u_p, v_p)`` [px] of the central ray (read-only; computed once: the geometry
        is frozen and the projection reads it per point set)."""
        pp = self.centre_px if self.principal_point_px is None else self.principal_point_px
        out = np.array(pp, float)
        out.flags.writeable = False
        return out

    @functools.cached_property
    def source_position_m(self) -> np.ndarray:
        """Source position ``S`` [m] in the tumbler frame, shape (3,) (read-only; computed
        once, as :attr:`principal_point`)."""
        e_u, e_v, b = self.basis
        du = self.centre_px[0] - self.principal_point[0]
        dv = self.centre_px[1] - self.principal_point[1]
        scale = self.pixel_size_m * self.source_to_axis_m / self.source_to_detector_m
        out = -self.source_to_axis_m * b - scale * (du * e_u + dv * e_v)
        out.flags.writeable = False
        return out

    @property
    def outer_radius_m(self) -> float:
        return self.tumbler_radius_m + self.wall_thickness_m

    # ----------------------------------------------------------- projection
    def project(self, points_m):
        """Cone-beam projection of tumbler-frame points.

        Parameters
        ----------
        points_m : array_like of shape (..., 3)
            Positions [m] in the tumbler frame.

        Returns
        -------
        uv_px : ndarray of shape (..., 2)
            Image position ``(u, v)`` [px] of the ray through each point.
        depth_m : ndarray of shape (...)
            Depth ``w`` along the beam from the source [m].

        Examples
        --------
        With the source 0.5 m from the axis and the detector 1.0 m from the source, the
        magnification at the axis is 2: 10 mm along the axis images 20 mm away, 66.7 px of
        0.3 mm:

        >>> g = paper_like_geometry()
        >>> uv_px, depth_m = g.project([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
        >>> uv_px.round(2).tolist(), depth_m.tolist()
        ([[511.5, 511.5], [578.22, 511.5]], [0.5, 0.5])
        >>> g.deproject(uv_px, depth_m).round(9).tolist()
        [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]]
        """
        p = np.asarray(points_m, float)
        e_u, e_v, b = self.basis
        d = p - self.source_position_m
        w = d @ b
        scale = self.source_to_detector_m / (w * self.pixel_size_m)
        pp = self.principal_point
        uv = np.stack([pp[0] + (d @ e_u) * scale, pp[1] + (d @ e_v) * scale], axis=-1)
        return uv, w

    def deproject(self, uv_px, depth_m):
        """Point on the ray through ``uv_px`` at depth ``depth_m``.

        Parameters
        ----------
        uv_px : array_like of shape (..., 2)
            Image positions [px].
        depth_m : array_like of shape (...)
            Depth along the beam from the source [m].

        Returns
        -------
        ndarray of shape (..., 3)
            Tumbler-frame positions [m]: ``X = u * w / SDD`` laterally.
        """
        uv = np.asarray(uv_px, float)
        w = np.asarray(depth_m, float)[..., None]
        e_u, e_v, b = self.basis
        pp = self.principal_point
        lat = (uv - pp) * self.pixel_size_m / self.source_to_detector_m
        return self.source_position_m + w * (b + lat[..., :1] * e_u + lat[..., 1:] * e_v)

    def ray_direction(self, uv_px) -> np.ndarray:
        """Unit direction (..., 3) of the ray from the source through ``uv_px``."""
        d = self.deproject(uv_px, 1.0) - self.source_position_m
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def off_axis_cos(self, uv_px) -> np.ndarray:
        """``cos(gamma)`` of the angle between the ray through ``uv_px`` and the beam."""
        uv = np.asarray(uv_px, float)
        rho = np.hypot(*(uv - self.principal_point).T) * self.pixel_size_m
        return self.source_to_detector_m / np.hypot(self.source_to_detector_m, rho)

    def depth_from_apparent_diameter(self, diameter_px, uv_px):
        """Depth [m] of the tracer from the width of its core's shadow.

        ``diameter_px`` is the shadow's width across the radial direction
        (the minor axis of the ellipse that an off-axis sphere casts). The
        core of diameter ``D`` seen under half-angle ``alpha`` has
        ``tan(alpha) = d_img * p * cos(gamma) / (2 SDD)``; it lies at
        ``L = D / (2 sin(alpha))`` along the ray, depth ``w = L cos(gamma)``.
        On the central ray this is ``L = SDD * D / D_img``.

        Examples
        --------
        A 2 mm core on the axis images 13.34 px wide; 1 mm deeper it shrinks by only
        0.027 px, which is why depth from size alone needs a very precise size:

        >>> g = paper_like_geometry()
        >>> at_axis = g.principal_point
        >>> round(float(g.apparent_diameter_px(0.500, at_axis)), 3)
        13.343
        >>> round(float(g.apparent_diameter_px(0.500, at_axis) - g.apparent_diameter_px(0.501, at_axis)), 3)
        0.027
        >>> round(float(g.depth_from_apparent_diameter(13.343380482, at_axis)), 6)
        0.5
        """
        cg = self.off_axis_cos(uv_px)
        tan_a = np.asarray(diameter_px, float) * self.pixel_size_m * cg / (
            2 * self.source_to_detector_m)
        sin_a = tan_a / np.sqrt(1 + tan_a ** 2)
        return 0.5 * self.opaque_diameter_m / sin_a * cg

    def apparent_diameter_px(self, depth_m, uv_px=None):
        """Inverse of :meth:`depth_from_apparent_diameter` [px]."""
        uv = self.principal_point if uv_px is None else uv_px
        cg = self.off_axis_cos(uv)
        sin_a = 0.5 * self.opaque_diameter_m * cg / np.asarray(depth_m, float)
        tan_a = sin_a / np.sqrt(1 - sin_a ** 2)
        return 2 * self.source_to_detector_m * tan_a / (self.pixel_size_m * cg)

    def blur_sigma_px(self, depth_m):
        """Total Gaussian blur (one sigma) [px] of an object at ``depth_m``."""
        m = self.source_to_detector_m / np.asarray(depth_m, float)
        spot = self.focal_spot_sigma_m * (m - 1) / self.pixel_size_m
        return np.sqrt(spot ** 2 + self.detector_blur_px ** 2)

    def diameter_range_px(self):
        """Smallest and largest apparent core diameter [px] inside the tumbler."""
        near = self.source_to_axis_m - self.tumbler_radius_m
        far = self.source_to_axis_m + self.tumbler_radius_m
        return float(self.apparent_diameter_px(far)), float(self.apparent_diameter_px(near))

    def outline_radius_px(self) -> float:
        """Radius [px] of the silhouette of the container's outer sphere."""
        sin_a = self.outer_radius_m / self.source_to_axis_m
        return self.source_to_detector_m * sin_a / math.sqrt(1 - sin_a ** 2) / self.pixel_size_m

    def case_metadata(self, omega_rad_s: float | None = None):
        """:class:`~tumblerlab.trackfile.TrackMetadata` fields from the file."""
        c = self.case
        omega = self.omega_rad_s if omega_rad_s is None else omega_rad_s
        return dict(wall_kind=c["wall_kind"],
                    wall_particle_diameter_m=float(c["wall_particle_diameter_m"]),
                    tumbler_radius_m=self.tumbler_radius_m,
                    fill_fraction=float(c["fill_fraction"]),
                    omega_rad_s=float(omega if omega is not None else 0.0),
                    bed_particle_diameter_m=float(c["bed_particle_diameter_m"]),
                    bed_particle_density_kg_m3=float(c["bed_particle_density_kg_m3"]),
                    tracer_diameter_m=self.tracer_diameter_m,
                    tracer_density_kg_m3=float(c["tracer_density_kg_m3"]),
                    label=str(c.get("label", "")))

    def to_toml(self) -> str:
        """TOML text that :meth:`from_toml_text` reads back to this geometry."""
        def nums(v):
            return None if v is None else [float(c) for c in v]
        geometry = {
            "source_to_detector_m": float(self.source_to_detector_m),
            "source_to_axis_m": float(self.source_to_axis_m),
            "pixel_size_m": float(self.pixel_size_m),
            "image_shape_px": [int(self.image_shape_px[0]), int(self.image_shape_px[1])],
            "centre_px": nums(self.centre_px),
            "principal_point_px": nums(self.principal_point_px),
            "beam_direction": nums(self.beam_direction),
            "axis_angle_rad": float(self.axis_angle_rad),
            "image_mirrored": bool(self.image_mirrored),
            "focal_spot_sigma_m": float(self.focal_spot_sigma_m),
            "detector_blur_px": float(self.detector_blur_px)}
        tumbler = {"radius_m": float(self.tumbler_radius_m),
                   "wall_thickness_m": float(self.wall_thickness_m),
                   "omega_rad_s": self.omega_rad_s}
        tracer = {"diameter_m": float(self.tracer_diameter_m),
                  "opaque_diameter_m": (None if "opaque_diameter_m" in self.unspecified
                                        else float(self.opaque_diameter_m)),
                  "core_attenuation_1_m": float(self.core_attenuation_1_m)}
        recording = {"frame_rate_hz": self.frame_rate_hz, "exposure_s": self.exposure_s,
                     "row_readout_s": self.row_readout_s or None}
        doc = {"geometry": geometry, "tumbler": tumbler, "tracer": tracer}
        if any(v is not None for v in recording.values()):
            doc["recording"] = recording
        doc["case"] = {k: (v if isinstance(v, str) else float(v)) for k, v in self.case.items()}
        return dumps_toml(doc, self.path)


def paper_like_geometry(image_shape_px=(1024, 1024), **changes) -> Geometry:
    """The geometry the tests and benchmarks use, close to the reference paper.

    A 14 cm spherical tumbler (radius 0.07 m, 3 mm wall) with the source
    0.5 m from the axis and the detector 1.0 m from the source (magnification
    2 at the axis, 1.75 to 2.33 across the tumbler), looking down along
    gravity; a 3 mm tracer with a 2 mm lead-solder core; 6.5 rpm. The pixel
    pitch is chosen so that the container's outline fills the frame.
    """
    rows, cols = image_shape_px
    base = dict(source_to_detector_m=1.0, source_to_axis_m=0.5,
                image_shape_px=(int(rows), int(cols)),
                centre_px=((cols - 1) / 2.0, (rows - 1) / 2.0))
    r_img_m = 1.0 * (0.073 / 0.5) / math.sqrt(1 - (0.073 / 0.5) ** 2)
    base["pixel_size_m"] = 2 * r_img_m * 1.04 / min(rows, cols)
    base.update(changes)
    return Geometry(**base)


def _take(table, kw, where, name, spec):
    for key, kind in spec.items():
        if key not in table:
            continue
        value = table.pop(key)
        kw[key] = _convert(value, kind, where, name, key)


#: How each typed key of a geometry file is declared (ranges are checked by
#: :meth:`Geometry.validate`, which sees the whole geometry).
_KINDS = {float: number(), bool: flag(), "pair": vector(2, labels="u, v"),
          "pair_int": vector(2, labels="rows, cols"), "triple": vector(3)}


def _convert(value, kind, where, table, key):
    value = check_value(_KINDS[kind], value, f"{where}: [{table}]", key)
    if kind == "pair_int":
        if not all(float(c).is_integer() for c in value):
            raise ConfigError(f"{where}: [{table}] {key} = {value!r}: expected whole numbers "
                              f"[rows, cols]")
        return tuple(int(c) for c in value)
    return tuple(value) if isinstance(value, list) else value


def _no_leftovers(table, where, name):
    if table:
        raise ConfigError(f"{where}: [{name}] unknown key(s) {sorted(table)}")
