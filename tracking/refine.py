"""Sub-pixel position and apparent diameter of the tracer by a model fit.

The model is the projected Beer-Lambert sphere of the opaque core, blurred
by the focal spot and the detector (plus the pixel's own box, as a Gaussian
of variance 1/12 px^2), on a local background plane, fitted to the
transmission ``I / I0`` of a small window (the background a quadratic
surface: the bed's thickness curves near the wall; plus a constant the core
does not block: scattered X-rays or a residual dark offset) by Levenberg-Marquardt with
Poisson weights (see :mod:`tracking._refine_kernels`). Its competitor is
trackpy's centroid refinement (:func:`refine_trackpy`); on rendered stacks
the model fit is the better of the two (``BENCHMARKS.md``), and it alone
gives the diameter that depth from size needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _refine_kernels as rk
from .geometry import Geometry

__all__ = ["SphereFitter", "FitResult", "refine_trackpy", "FIT_OK"]

FIT_OK = rk.FIT_OK
_H_PX = 0.2  # table step of the radial profile [px]; a finer one moves depth < 0.005 mm


@dataclass
class FitResult:
    """Fits of a batch of windows.

    Attributes
    ----------
    uv_px : ndarray (n, 2)
        Shadow centre ``(u, v)`` [px].
    radius_px : ndarray (n,)
        Half the shadow's width across the radial direction [px].
    background : ndarray (n, 6)
        Local background ``c0 + c1 x + c2 y + c3 x^2 + c4 y^2 + c5 x y`` of the
        transmission (``x, y`` [px] from the window's centre).
    offset : ndarray (n,)
        Transmission the core does not block (scatter, a residual dark offset).
    err : ndarray (n, 10)
        One-sigma errors of ``uc, vc, r, c0 .. c5, offset``.
    chi2 : ndarray (n,)
        Reduced chi-square (in units of the detector gain).
    status : ndarray (n,) of int
        :data:`FIT_OK` or a failure code.
    iterations : ndarray (n,) of int
    """

    uv_px: np.ndarray
    radius_px: np.ndarray
    background: np.ndarray
    offset: np.ndarray
    err: np.ndarray
    chi2: np.ndarray
    status: np.ndarray
    iterations: np.ndarray


class SphereFitter:
    """Fits the projected sphere model to windows of one geometry.

    Parameters
    ----------
    geometry : Geometry
    max_iter : int
        Levenberg-Marquardt iterations per window.

    Attributes
    ----------
    tol_px : float
        Converged when an accepted step moves the centre and the radius by less
        than this [px] (1e-4; see ``TrackOptions.fit_tol_px``).
    wander_px : float
        A fit whose centre moves farther than this from its start [px] is stopped as
        out of range (it would be refused beyond 2 px at the end); 0 never stops.
    """

    #: default of :meth:`fit`'s ``sampled`` (benchmarks set it to time the reference)
    sampled_default = False

    def __init__(self, geometry: Geometry, max_iter: int = 30):
        self.geometry = geometry
        d_min, d_max = geometry.diameter_range_px()
        self.r_min = 0.5 * d_min * 0.8
        self.r_max = 0.5 * d_max * 1.25
        sigma_min = self.blur_px(geometry.source_to_axis_m + geometry.tumbler_radius_m)
        n_nodes = int(min(256, max(32, math.ceil(3 * self.r_max / sigma_min))))
        x, w = np.polynomial.legendre.leggauss(n_nodes)
        self.nodes = np.ascontiguousarray((x + 1) * (math.pi / 4))
        self.weights = np.ascontiguousarray(w * (math.pi / 4))
        self.n_tab = int((self.r_max * 1.3 + 8 * self.blur_px(geometry.source_to_axis_m -
                                                               geometry.tumbler_radius_m))
                         / _H_PX) + 8
        self.max_iter = int(max_iter)
        self.tol_px = 1e-4
        self.wander_px = 0.0

    def blur_px(self, depth_m):
        """Model blur [px]: geometric blur plus the pixel box (variance 1/12)."""
        return float(np.sqrt(self.geometry.blur_sigma_px(depth_m) ** 2 + 1.0 / 12.0))

    @property
    def tau(self) -> float:
        """Central optical depth ``mu D`` of the opaque core."""
        return float(self.geometry.core_attenuation_1_m * self.geometry.opaque_diameter_m)

    def window_parameters(self, uv_px):
        """Per-window blur coefficients, radial direction and off-axis cosine."""
        g = self.geometry
        uv = np.atleast_2d(np.asarray(uv_px, float))
        d = uv - g.principal_point
        norm = np.hypot(d[:, 0], d[:, 1])
        er = np.where(norm[:, None] > 1e-9, d / np.maximum(norm, 1e-9)[:, None],
                      np.array([1.0, 0.0]))
        cg = np.atleast_1d(g.off_axis_cos(uv))
        bc = np.empty((len(uv), 6))
        bc[:, 0] = g.pixel_size_m * cg / g.source_to_detector_m
        bc[:, 1] = 0.5 * g.opaque_diameter_m
        bc[:, 2] = cg
        bc[:, 3] = g.source_to_detector_m
        bc[:, 4] = g.focal_spot_sigma_m / g.pixel_size_m
        bc[:, 5] = g.detector_blur_px ** 2 + 1.0 / 12.0
        return bc, np.ascontiguousarray(er), cg

    def fit(self, data, wbase, origins, uv0_px, radius0_px, background0,
            smear_px=None, *, sampled=None) -> FitResult:
        """Fit a batch of windows.

        Parameters
        ----------
        data : ndarray (n, rows, cols)
            Transmission of each window (flat/dark corrected).
        wbase : ndarray (n, rows, cols)
            Base weights (``flat - dark`` in ADU, or ones).
        origins : ndarray (n, 2) of int
            ``(row0, col0)`` of each window.
        uv0_px : ndarray (n, 2)
            Initial centres [px].
        radius0_px : ndarray (n,)
            Initial apparent radii [px].
        background0 : ndarray (n,)
            Initial background transmission.
        smear_px : ndarray (n, 2), optional
            Image displacement ``(du, dv)`` [px] of the tracer during each
            window's exposure (the fitted centre is its middle); the model
            averages the shadow over it. Zeros (a sharp frame) by default.
        sampled : bool, optional
            Take the exposure mean by sub-positions (one per 0.4 px: the slow
            reference) instead of the table of line integrals used for smears
            above ``TABLE_MIN_SMEAR_PX`` (see :mod:`tracking._refine_kernels`);
            default :attr:`sampled_default`.
        """
        n = len(data)
        params = np.zeros((n, rk.N_PARAMS))
        params[:, 0:2] = uv0_px
        params[:, 2] = radius0_px
        params[:, 3] = background0
        bc, er, cg = self.window_parameters(uv0_px)
        err = np.empty((n, rk.N_PARAMS))
        chi2 = np.empty(n)
        status = np.empty(n, np.int64)
        iters = np.empty(n, np.int64)
        data = np.ascontiguousarray(data, dtype=np.float64)
        wbase = np.ascontiguousarray(wbase, dtype=np.float64)
        origins = np.ascontiguousarray(origins, dtype=np.int64)
        smear = (np.zeros((n, 2)) if smear_px is None else
                 np.ascontiguousarray(np.nan_to_num(np.asarray(smear_px, float)).reshape(n, 2)))
        rk.fit_batch(data, wbase, origins, params, bc, self.tau, er, cg, self.nodes, self.weights,
                     _H_PX, self.r_min, self.r_max, self.max_iter, self.n_tab, err, chi2, status,
                     iters, smear,
                     1 if (self.sampled_default if sampled is None else sampled) else 0,
                     float(self.tol_px), float(self.wander_px))
        return FitResult(uv_px=params[:, :2].copy(), radius_px=params[:, 2].copy(),
                         background=params[:, 3:9].copy(), offset=params[:, 9].copy(),
                         err=err, chi2=chi2, status=status,
                         iterations=iters)

    def model(self, shape, origin, uv_px, radius_px, background, offset=0.0, smear_px=(0, 0),
              *, sampled=False):
        """The model window (rows, cols) for given parameters (for QA and tests).

        ``sampled``: the exposure mean by sub-positions (see :meth:`fit`)."""
        bc, er, cg = self.window_parameters(uv_px)
        out = np.empty(shape)
        tab = np.empty(self.n_tab)
        tab2 = np.empty(self.n_tab)
        tab3 = np.empty(self.n_tab)
        p = np.zeros(rk.N_PARAMS)
        p[:3] = uv_px[0], uv_px[1], radius_px
        p[3:3 + len(background)] = background
        p[9] = offset
        rk.model_window(shape[0], shape[1], float(origin[0]), float(origin[1]), p, bc[0],
                        self.tau, er[0, 0], er[0, 1], cg[0], self.nodes, self.weights, _H_PX, out,
                        tab, tab2, tab3, float(smear_px[0]), float(smear_px[1]),
                        1 if sampled else 0)
        return out


def refine_trackpy(attenuation_window, uv0_px, origin, diameter_px):
    """trackpy's centroid refinement of one window, for comparison.

    Parameters
    ----------
    attenuation_window : ndarray (rows, cols)
        ``-ln(I/I0)`` of the window (the tracer bright).
    uv0_px : (float, float)
        Starting position [px] in frame coordinates.
    origin : (int, int)
        ``(row0, col0)`` of the window.
    diameter_px : float
        Expected apparent diameter [px].

    Returns
    -------
    ndarray (2,)
        Refined ``(u, v)`` [px] in frame coordinates.
    """
    from trackpy.refine import refine_com

    img = np.asarray(attenuation_window, float)
    img = img - np.median(img)
    img = np.clip(img, 0, None)
    radius = int(math.ceil(0.5 * diameter_px + 1))
    coords = np.array([[uv0_px[1] - origin[0], uv0_px[0] - origin[1]]])
    out = refine_com(img, img, radius, coords, max_iterations=10, characterize=False)
    return np.array([out["x"].iloc[0] + origin[1], out["y"].iloc[0] + origin[0]])
