"""The fast preprocessing and detection paths against their slow references (issue 19 item 7).

The fast paths: whole-frame binning fused with flat/dark correction in one numba pass
(float32), float32 window correction, and the noise of a response map from a sparse
subsample. Each is checked against the reference it replaced (strided sums, float64
correction, a stride-2 median), and the whole pipeline is run both ways on an independent
recording (``tests/xray_truth.py``, no code shared with the fitter) with a core wide
enough (about 9 px) that the whole-frame search runs binned 2 x 2: the same frames must be
found at the same positions, to 0.01 px, and both near the truth.
"""

from __future__ import annotations

import numpy as np
import pytest

import xray_truth as xt
from tracking.detect import MatchedFilter
from tracking.preprocess import Corrector, bin_mean, bin_mean_reference


@pytest.mark.parametrize("b", [2, 3, 4])
def test_bin_mean_equals_strided_reference(b):
    rng = np.random.default_rng(b)
    raw = rng.integers(0, 65536, (203, 157)).astype(np.uint16)
    # integer sums are exact in float32: the two agree bit for bit
    assert np.array_equal(bin_mean(raw, b), bin_mean_reference(raw, b))
    f = rng.uniform(0, 1, (203, 157)).astype(np.float32)
    np.testing.assert_allclose(bin_mean(f, b), bin_mean_reference(f, b), rtol=2e-6)
    big_endian = raw.astype(">u2")
    assert np.array_equal(bin_mean(big_endian, b), bin_mean_reference(raw, b))


@pytest.mark.parametrize("polarity", [1, -1])
@pytest.mark.parametrize("with_flat", [True, False])
def test_float32_corrector_matches_float64_reference(polarity, with_flat):
    rng = np.random.default_rng(7)
    shape = (130, 98)
    dark = rng.uniform(90, 110, shape)
    flat = rng.uniform(40000, 60000, shape) if with_flat else None
    raw = rng.integers(200, 65000, shape).astype(np.uint16)
    kw = dict(flat=flat, dark=dark, i0=None if with_flat else 5e4, polarity=polarity)
    fast = Corrector(shape, **kw)
    ref = Corrector(shape, dtype=np.float64, **kw)
    assert fast.dtype == np.float32 and ref.dtype == np.float64
    t, w = fast.transmission(raw[10:50, 20:77], 10, 20)
    t_ref, w_ref = ref.transmission(raw[10:50, 20:77], 10, 20)
    assert t.dtype == np.float32 and not w.flags.writeable
    np.testing.assert_allclose(t, t_ref, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(w, w_ref, rtol=1e-6)
    np.testing.assert_allclose(fast.attenuation(raw), ref.attenuation(raw), atol=2e-5)
    for b in (2, 3):
        np.testing.assert_allclose(fast.binned_attenuation(raw, b),
                                   ref.binned_attenuation(raw, b), atol=2e-5)


def test_response_equals_direct_correlation():
    """The matched filter's response (``cv2.matchTemplate``) against the correlation
    summed directly over every template position, in float64."""
    from numpy.lib.stride_tricks import sliding_window_view

    rng = np.random.default_rng(3)
    for d_px, shape in ((4.5, (300, 211)), (9.0, (97, 120))):
        filt = MatchedFilter(d_px)
        img = rng.normal(0.0, 1.0, shape).astype(np.float32)
        k = filt.kernel.astype(np.float64)
        want = np.einsum("ijkl,kl->ij", sliding_window_view(img.astype(np.float64), k.shape), k)
        got = filt.response(img)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=2e-5)


def test_subsampled_noise_matches_reference_and_truth():
    """On a filtered white-noise frame the response's noise is known: 1 (unit-norm template)."""
    rng = np.random.default_rng(11)
    filt = MatchedFilter(9.0)
    # a whole (binned) frame: 4096 of 254k positions, against the stride-2 median's 64k
    for seed in range(3):
        img = rng.normal(0.0, 1.0, (512, 512)).astype(np.float32)
        resp = filt.response(img)
        fast, ref = MatchedFilter.noise(resp), MatchedFilter.noise_reference(resp)
        assert abs(fast - 1.0) < 0.06, fast
        assert abs(fast - ref) < 0.05 * ref, (fast, ref)
    # a search window (72 x 72 responses): both take the same stride-2 grid
    resp = filt.response(rng.normal(0.0, 1.0, (90, 90)).astype(np.float32))
    assert abs(MatchedFilter.noise(resp) - MatchedFilter.noise_reference(resp)) < 0.02


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """30 frames of an independent top-view recording, 0.35 mm pixels (core ~9 px)."""
    d = tmp_path_factory.mktemp("speed")
    cam = xt.Camera(shape=(400, 240), pixel_m=3.5e-4, principal_px=(120.0 + 150.0, 200.0 - 5.0))
    rec = xt.render_recording(d, camera=cam, rate_hz=30.0, n_frames=30, rng=5)
    (d / "geom.toml").write_text(xt.geometry_toml(rec))
    return rec, d


def _track(rec, d, name, reference):
    from tracking.pipeline import track

    old = Corrector.default_dtype, MatchedFilter.reference
    Corrector.default_dtype = np.float64 if reference else np.float32
    MatchedFilter.reference = reference
    try:
        return track(rec.stack, d / "geom.toml", d / f"{name}.h5", flat=rec.flat, dark=rec.dark,
                     progress=False)
    finally:
        Corrector.default_dtype, MatchedFilter.reference = old


def test_fast_path_tracks_like_the_reference_on_independent_frames(recording):
    rec, d = recording
    fast = _track(rec, d, "fast", reference=False)
    ref = _track(rec, d, "ref", reference=True)
    cf, cr = fast.columns, ref.columns
    found_f, found_r = np.isfinite(cf["u_px"]), np.isfinite(cr["u_px"])
    assert found_r.mean() >= 0.9          # the reference itself works here
    assert np.array_equal(found_f, found_r)
    both = found_f & found_r
    duv = np.hypot(cf["u_px"][both] - cr["u_px"][both], cf["v_px"][both] - cr["v_px"][both])
    assert duv.max() < 0.01, duv.max()
    # and both are right: lateral (x, y; the beam is along z) error against the renderer's
    # truth, the median (the first and last frames, without neighbours on both sides, are
    # fitted without their smear and miss by up to 2 mm in either path)
    truth = rec.mid_positions_m
    for cols in (cf, cr):
        ok = np.isfinite(cols["x"])
        lat = np.hypot(cols["x"][ok] - truth[ok, 0], cols["y"][ok] - truth[ok, 1])
        assert np.median(lat) < 0.1e-3, np.median(lat)


def test_the_fixture_exercises_the_binned_search(recording):
    """The whole-frame search runs 2 x 2 binned for a shadow >= 8 px wide (pipeline._Run)."""
    from tracking.geometry import Geometry

    rec, d = recording
    g = Geometry.from_toml(d / "geom.toml")
    assert g.apparent_diameter_px(g.source_to_axis_m) >= 8.0


def test_projected_run_equals_projecting_each_point():
    """The flowing-layer search projects its straight runs by their ends' images
    (``motion._projected_run``); against projecting every 3-D point of the run, with
    the principal point off the image centre."""
    from tracking.geometry import paper_like_geometry
    from tracking.motion import _projected_run

    g = paper_like_geometry(principal_point_px=(400.0, 620.0))
    rng = np.random.default_rng(4)
    pe, pn = rng.uniform(-0.06, 0.06, (40, 3)), rng.uniform(-0.06, 0.06, (40, 3))
    f = rng.uniform(0.0, 1.0, (40, 9))
    ref, _ = g.project(pe[:, None, :] + f[..., None] * (pn - pe)[:, None, :])
    ue, we = g.project(pe)
    un, wn = g.project(pn)
    np.testing.assert_allclose(_projected_run(g.principal_point, ue, we, un, wn, f), ref,
                               rtol=0, atol=1e-9)


def _arc(rho_m, phi0_rad, omega_rad_s, x0_m=0.004):
    return dict(x0_m=x0_m, rho_m=rho_m, phi0_rad=phi0_rad, t_ref_s=0.0, omega_rad_s=omega_rad_s)


def test_passage_kernels_equal_the_numpy_reference():
    """The passage search's numba paths (``fast=True``) and response means against the
    numpy versions they replace (``layer_trail_paths(fast=False)``, ``sample_response``),
    on a grid with runs (at constant speed and accelerating), arcs before the exit and
    after the entry, dips and points outside the response map."""
    from tracking._layer_kernels import mean_response, points_box
    from tracking.geometry import paper_like_geometry
    from tracking.motion import layer_trail_paths, sample_response

    g = paper_like_geometry(principal_point_px=(400.0, 620.0))
    a, b = _arc(0.05, -2.0, 0.68), _arc(0.045, -2.9, 0.68, x0_m=-0.002)
    args = (g, a, b, np.linspace(0.1, 0.5, 7), np.linspace(0.6, 1.1, 7), np.linspace(-20, 20, 5),
            np.linspace(0.0, 1.2, 31))
    alpha = (0.0, -0.3, 0.45)                   # constant speed and two accelerations
    ref, combos, ends = layer_trail_paths(*args, alpha=alpha, max_speed_m_s=2.3)
    fast, combos_f, ends_f = layer_trail_paths(*args, alpha=alpha, max_speed_m_s=2.3, fast=True)
    assert set(np.unique(combos[:, 3])) == set(alpha)
    assert len(combos) > 20 and np.array_equal(combos, combos_f) and np.array_equal(ends, ends_f)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-9)
    uv = ref.reshape(len(combos), 1, 31, 2)
    pts = uv[:, 0, :12].reshape(-1, 2)
    np.testing.assert_array_equal(points_box(uv, 12)[0], np.r_[pts.min(axis=0), pts.max(axis=0)])
    rng = np.random.default_rng(5)
    lo = np.floor(pts.min(axis=0)).astype(int)
    resp = rng.normal(0, 1, (60, 90)).astype(np.float32)     # covers part of the points only
    origin = (lo[1] + 10, lo[0] + 10)
    want = np.mean(sample_response(resp, origin, uv[:, 0, :12]), axis=1)
    got = mean_response(resp.astype(np.float64), float(origin[0]), float(origin[1]),
                        np.ascontiguousarray(uv[:, 0]), 12)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_arc_jacobian_equals_finite_differences():
    """``motion.arc_jacobian`` (the rigid-rotation fits' analytic Jacobian) against
    central differences of ``Geometry.project``, off-centre principal point, top and
    oblique beams."""
    from tracking.geometry import paper_like_geometry
    from tracking.motion import _circle, arc_jacobian

    for beam in ((0.0, 0.0, -1.0), (0.3, 0.2, -0.9)):
        g = paper_like_geometry(principal_point_px=(400.0, 620.0), beam_direction=beam)
        phi = np.linspace(-3.0, 3.0, 11)
        uv, w, jac = arc_jacobian(g, 0.01, 0.05, phi)
        u0, w0 = g.project(_circle(0.01, 0.05, phi))
        np.testing.assert_allclose(uv, u0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(w, w0, rtol=0, atol=1e-15)
        h = 1e-7
        for k, d in enumerate(np.eye(3) * h):
            up, wp = g.project(_circle(0.01 + d[0], 0.05 + d[1], phi + d[2]))
            um, wm = g.project(_circle(0.01 - d[0], 0.05 - d[1], phi - d[2]))
            num = np.concatenate([(up - um), (wp - wm)[:, None]], axis=1) / (2 * h)
            np.testing.assert_allclose(jac[..., k], num, rtol=1e-5, atol=1e-3)


@pytest.fixture(scope="module")
def layer_recording(tmp_path_factory):
    """60 frames of an independent top-view recording at 15 frames/s whose tracer leaves
    the fixed bed for the flowing layer (frames 40-46) and comes back: the first pass
    loses it there (448 x 256 px crop at 0.6 mm, core ~5 px)."""
    d = tmp_path_factory.mktemp("speed_layer")
    cam = xt.Camera(shape=(448, 256), principal_px=(128.0 + 88.0, 224.0 - 3.0))
    rec = xt.render_recording(d, camera=cam, rate_hz=15.0, n_frames=60, rng=3)
    (d / "geom.toml").write_text(xt.geometry_toml(rec))
    return rec, d


def test_cheap_first_pass_tracks_like_the_reference(layer_recording):
    """The first pass made cheap (fits stopped once 4 px from their start) against
    ``reference_first_pass`` (fits never stopped), on independent frames with a
    flowing-layer passage: the same frames found and flagged, positions within 0.02 px
    (measured 0.0012), the fixed bed's depth within 0.01 mm of the reference's and both
    under 0.1 mm RMS (measured 0.032)."""
    from tracking.pipeline import TrackOptions, track

    rec, d = layer_recording
    runs = [track(rec.stack, d / "geom.toml", d / f"{name}.h5", flat=rec.flat, dark=rec.dark,
                  options=TrackOptions(reference_first_pass=ref), progress=False)
            for name, ref in (("fast", False), ("reference", True))]
    (cf, cr), truth = (r.columns for r in runs), rec.mid_positions_m
    found = np.isfinite(cf["u_px"])
    assert found.mean() >= 0.95 and np.array_equal(found, np.isfinite(cr["u_px"]))
    assert np.array_equal(cf["flags"], cr["flags"])
    assert (runs[0].calibration["full_frame_searches"]
            == runs[1].calibration["full_frame_searches"])
    duv = np.hypot(cf["u_px"] - cr["u_px"], cf["v_px"] - cr["v_px"])
    assert duv[found].max() < 0.02, duv[found].max()
    fixed = found & (cf["fixed_bed"] > 0)
    assert fixed.sum() >= 40 and np.array_equal(fixed, found & (cr["fixed_bed"] > 0))
    assert np.abs(cf["z"][fixed] - cr["z"][fixed]).max() < 1e-5
    for c in (cf, cr):
        assert np.sqrt(np.mean((c["z"][fixed] - truth[fixed, 2]) ** 2)) < 0.1e-3


def test_wander_stop_keeps_the_fit_on_independent_windows(recording):
    """The model fit's early stop (``wander_px`` 4 px) against the reference (no stop) on
    64 x 64 px windows of independent frames, each fit started 0.5 px off the truth:
    bit-identical (the stop never triggers); started 6 px off, both are refused (a fit
    that moves more than 2 px is), the early stop after fewer iterations. A looser
    tolerance (1e-3 px) keeps these fits within 0.01 px and 0.005 px in radius (it is not
    the default: on a side view it let slowly converging fits off the tracer through)."""
    from tracking.geometry import Geometry
    from tracking.io import open_stack
    from tracking.preprocess import load_reference_frame
    from tracking.refine import FIT_OK, SphereFitter

    rec, d = recording
    g = Geometry.from_toml(d / "geom.toml")
    uv_true, _ = g.project(rec.mid_positions_m)
    with open_stack(rec.stack) as src:
        corr = Corrector(src.shape, load_reference_frame(rec.flat, src.shape, "flat"),
                         load_reference_frame(rec.dark, src.shape, "dark"))
        wins = []
        for i in range(0, len(src), 3):
            r0, c0 = int(round(uv_true[i, 1])) - 32, int(round(uv_true[i, 0])) - 32
            raw = src.read_window(i, r0, r0 + 64, c0, c0 + 64)
            wins.append(((r0, c0), uv_true[i]) + corr.transmission(raw, r0, c0))
    data, wbase = np.stack([w[2] for w in wins]), np.stack([w[3] for w in wins])
    origins = np.array([w[0] for w in wins])
    start = np.array([w[1] for w in wins]) + 0.5
    bg0 = np.array([np.median(w[2][0]) for w in wins])
    r0 = np.full(len(wins), 0.5 * g.apparent_diameter_px(g.source_to_axis_m))
    # the frames' own smear: 30 frames/s, exposure = frame
    smear = np.gradient(uv_true, axis=0)[::3]
    fitter = SphereFitter(g)

    def fit(uv, tol, wander):
        fitter.tol_px, fitter.wander_px = tol, wander
        return fitter.fit(data, wbase, origins, uv, r0, bg0, smear)
    ref, fast, loose = fit(start, 1e-4, 0.0), fit(start, 1e-4, 4.0), fit(start, 1e-3, 4.0)
    assert np.all(ref.status == FIT_OK) and np.array_equal(ref.status, fast.status)
    assert np.array_equal(fast.uv_px, ref.uv_px) and np.array_equal(fast.err, ref.err)
    assert np.array_equal(loose.status, ref.status)
    assert np.abs(loose.uv_px - ref.uv_px).max() < 0.01
    assert np.abs(loose.radius_px - ref.radius_px).max() < 0.005
    far = start + np.array([6.0, 0.0])
    ref_far, fast_far = fit(far, 1e-4, 0.0), fit(far, 1e-4, 4.0)
    assert np.all(ref_far.status != FIT_OK) and np.all(fast_far.status != FIT_OK)
    assert fast_far.iterations.sum() < ref_far.iterations.sum()
