"""The fixed bed's depth errors (issue 19 item 3): the rigid-rotation fit's sandwich
covariance and the split of the image residuals' excess into noise and the tracer's own
motion, checked against Monte-Carlo truth (synthetic image paths, no renderer)."""

from __future__ import annotations

import math

import numpy as np

from tracking.geometry import paper_like_geometry
from tracking.motion import fit_arc, rattle_variance, segment_point

OMEGA = 6.5 * 2 * math.pi / 60            # rad/s


def _arc_path(g, n=60, rate_hz=30.0):
    """A fixed-bed point's true image path and depth: 1.7 rad of rotation below the axis."""
    seg = dict(x0_m=-0.02, rho_m=0.05, phi0_rad=math.radians(200.0), t_ref_s=0.0,
               omega_rad_s=OMEGA)
    t = np.arange(n) / rate_hz
    uv, w = g.project(segment_point(seg, t))
    return t, uv, w


def test_sandwich_depth_error_matches_monte_carlo_with_uneven_frame_errors():
    """Each frame's image error is its own (0.03-0.3 px, the smear and the bed's thickness
    vary along a segment); the fit weights them all by their common scatter. Over 200
    realisations the RMS depth error over the reported sigma_depth_cov is 1 within
    +-0.2 (the ratio's scatter from 200 samples is about 1 / sqrt(400) = 0.05)."""
    g = paper_like_geometry((512, 512), pixel_size_m=6e-4, frame_rate_hz=30.0)
    t, uv0, w0 = _arc_path(g)
    gen = np.random.default_rng(4)
    s_true = np.column_stack([np.linspace(0.03, 0.3, len(t))] * 2)
    s_w = np.full(len(t), 0.02)              # a weak size prior, as in the tracker
    err, sig = [], []
    for _ in range(200):
        uv = uv0 + s_true * gen.standard_normal(uv0.shape)
        w = w0 + s_w * gen.standard_normal(len(t))
        f = fit_arc(g, t, uv, s_true, w, s_w, OMEGA)
        err.append(f["depth_fit"] - w0)
        sig.append(f["sigma_depth_cov"])
    err, sig = np.array(err), np.array(sig)
    ratio = np.sqrt(np.mean(err ** 2, axis=0)) / np.median(sig, axis=0)
    assert 0.8 < float(np.median(ratio)) < 1.2, np.median(ratio)


def _residuals(gen, n, a, b, s_lo=0.02, s_hi=0.2):
    s = np.column_stack([np.linspace(s_lo, s_hi, n)] * 2)
    r = np.sqrt(a ** 2 * s ** 2 + b ** 2) * gen.standard_normal(s.shape)
    return r, s


def test_rattle_variance_finds_a_rattle_beside_scaled_noise():
    """Noise 2.5 times the frames' own errors and a 0.05 px rattle, 1,000 frames: the
    fitted rattle variance lies within 3 of its reported errors of the truth, and the
    upper bound used (2 errors above the fit) is not below the truth."""
    gen = np.random.default_rng(1)
    r, s = _residuals(gen, 1000, 2.5, 0.05)
    b2, info = rattle_variance(r, s)
    assert abs(info["b2_px2"] - 0.05 ** 2) < 3 * info["b2_err_px2"], info
    assert 0.05 ** 2 <= b2 <= info["excess_px2"]
    assert abs(info["noise_scale"] - 2.5) < 0.25, info


def test_rattle_variance_leaves_textured_noise_out():
    """Noise alone, 2.5 times the frames' own errors (a textured bed): the deviation kept
    is a small part of the excess (the whole excess was counted before)."""
    gen = np.random.default_rng(2)
    r, s = _residuals(gen, 500, 2.5, 0.0)
    b2, info = rattle_variance(r, s)
    assert b2 < 0.15 * info["excess_px2"], (b2, info)


def test_rattle_variance_keeps_the_whole_excess_when_it_cannot_tell():
    """Frame errors that hardly vary (a sharp, even recording) cannot separate noise from
    motion: a 0.3 px rattle on 0.003 px errors (tests/test_tracking.py's case) is kept
    whole, as is any excess of too few frames."""
    gen = np.random.default_rng(3)
    r, s = _residuals(gen, 200, 1.0, 0.3, s_lo=0.0029, s_hi=0.0031)
    b2, info = rattle_variance(r, s)
    assert b2 == info["excess_px2"] and math.sqrt(b2) > 0.25
    b2, info = rattle_variance(r[:5], s[:5])
    assert b2 == info["excess_px2"]
