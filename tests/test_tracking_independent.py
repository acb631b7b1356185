"""tracking on recordings it has never seen: rendered by ``tests/xray_truth.py``, not by
``tracking.forward``.

The recordings (a detector crop of 448 x 256 px at 0.6 mm around the tracer's path; source
0.55 m from the axis and 1.10 m from the detector, principal point about 90 px off the
tumbler's image; a 14 cm tumbler 30 % full of 4 mm glass beads ray-cast one by one; a 3 mm
tracer with a 1.5 mm opaque core, about 5 px wide; 6.5 rpm; exposures lasting the whole
frame, integrated in intensity over 12 sub-samples; gain gradient, 10 % scatter, Poisson
noise) are rendered once per module. Targets are asserted with margins over what the
pipeline reaches (the figures are in BENCHMARKS.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import xray_truth as xt
from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import FLAG_LOW_CONFIDENCE, read_track

from tracking.pipeline import TrackOptions, track

CROP = dict(shape=(448, 256), principal_px=(128.0 + 88.0, 224.0 - 3.0))


def _camera(view="top"):
    if view == "top":
        return xt.Camera(**CROP)
    # side view: the image shows y, z; the crop holds the lower half (the bed)
    return xt.Camera(view="side", shape=(320, 448), principal_px=(224.0 + 4.0, 40.0))


def _errors(res, rec):
    c = res.columns
    truth = rec.mid_positions_m
    err = np.column_stack([c[k] - truth[:, i] for i, k in enumerate("xyz")])
    sig = np.column_stack([c["sigma_" + k] for k in "xyz"])
    low = (np.asarray(c["flags"]) & FLAG_LOW_CONFIDENCE) > 0
    found = np.isfinite(c["x"])
    return err, sig, found, low


def _tracked_top_view(d, rate_hz, rng, qa=False):
    """A 150-frame independent top-view recording in ``d``, tracked: (rec, result, d)."""
    rec = xt.render_recording(d, camera=_camera(), rate_hz=rate_hz, n_frames=150, rng=rng)
    (d / "geom.toml").write_text(xt.geometry_toml(rec))
    res = track(rec.stack, d / "geom.toml", d / "track.h5", flat=rec.flat, dark=rec.dark,
                qa_dir=d / "qa" if qa else None, progress=False)
    return rec, res, d


@pytest.fixture(scope="module")
def top15(tmp_path_factory):
    return _tracked_top_view(tmp_path_factory.mktemp("ind15"), 15.0, 3, qa=True)


def test_renderer_is_independent_of_the_fitter():
    import ast
    from pathlib import Path

    tree = ast.parse((Path(__file__).parent / "xray_truth.py").read_text())
    mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not any(m.split(".")[0] == "tracking" for m in mods)


def test_top_view_15fps_targets(top15):
    rec, res, _ = top15
    err, sig, found, low = _errors(res, rec)
    bed = rec.in_bed
    ok = found & ~low
    # the fixed bed is found and recognised from the image motion
    assert found[bed].mean() >= 0.95
    assert len(res.solid.segments) >= 1
    fixed = res.columns["fixed_bed"] > 0
    assert fixed[bed].mean() >= 0.8
    # nothing far from the bed is called fixed bed (a frame whose exposure straddles the
    # entry into the bed may be)
    near_bed = bed | np.roll(bed, 1) | np.roll(bed, -1)
    assert not np.any(fixed & ~near_bed)
    # lateral RMS and fixed-bed depth (top view: depth is z)
    assert np.sqrt(np.mean(err[ok, 0] ** 2)) < 0.3e-3
    assert np.sqrt(np.mean(err[ok, 1] ** 2)) < 0.3e-3
    assert np.sqrt(np.mean(err[fixed, 2] ** 2)) < 0.5e-3
    # no confident sample far off
    assert np.max(np.linalg.norm(err[ok], axis=1)) < 5e-3
    # honest errors: actual / reported (RMS of the ratio) per coordinate; the fixed bed's
    # depth error is conservative (0.4 measured: the bed's lateral scatter is taken as
    # large along the beam)
    for k, (lo, hi) in enumerate([(0.6, 1.6), (0.6, 1.6), (0.25, 1.6)]):
        ratio = math.sqrt(np.mean((err[ok, k] / sig[ok, k]) ** 2))
        assert lo < ratio < hi, ("xyz"[k], ratio)
    # the file reads back (no position outside the tumbler is written)
    tr = read_track(res.path, "tracer")
    assert len(tr.data["t"]) == len(rec.t_s)


def test_exposure_model_recovers_the_core_size(top15):
    rec, res, d = top15
    c = res.columns
    uv, w = rec.camera.project(rec.mid_positions_m)
    # the core's angular size seen from the source, independently of the fitter
    L = np.linalg.norm(rec.mid_positions_m - rec.camera.source, axis=1)
    d_true = 2 * np.tan(np.arcsin(0.5 * rec.scene.core_d_m / L)) * rec.camera.sdd_m / (
        rec.camera.pixel_m * (w / L))
    ok = np.isfinite(c["apparent_diameter_px"]) & rec.in_bed
    ratio = np.median(c["apparent_diameter_px"][ok] / d_true[ok])
    assert abs(ratio - 1) < 0.03
    d_est = res.calibration["opaque_diameter_estimate_m"]
    assert abs(d_est - rec.scene.core_d_m) < 0.03 * rec.scene.core_d_m
    # the same frames fitted as sharp (exposure_s = 0): the smear reads as size
    res0 = track(rec.stack, d / "geom.toml", d / "t0.h5", flat=rec.flat, dark=rec.dark,
                 progress=False, options=TrackOptions(exposure_s=0.0))
    c0 = res0.columns
    ok0 = np.isfinite(c0["apparent_diameter_px"]) & rec.in_bed
    assert np.median(c0["apparent_diameter_px"][ok0] / d_true[ok0]) > 1.08
    assert any("core size looks wrong" in w for w in res0.warnings)


def test_qa_figure_and_movie(top15):
    _, res, d = top15
    assert (d / "qa" / "tracking_qa.png").stat().st_size > 10_000
    assert (d / "qa" / "tracking_qa.gif").stat().st_size > 10_000


def test_rpm_written_as_rad_s_is_an_error_naming_both(top15, tmp_path):
    rec, _, d = top15
    (tmp_path / "g.toml").write_text(xt.geometry_toml(rec, omega_rad_s=6.5))
    with pytest.raises(TumblerError, match=r"omega_rad_s = 6\.5 rad/s.*0\.6[6-9]\d* rad/s.*rpm"):
        track(rec.stack, tmp_path / "g.toml", tmp_path / "t.h5", flat=rec.flat, dark=rec.dark,
              progress=False)


def test_core_diameter_left_out_is_estimated_from_the_fixed_bed(top15, tmp_path):
    rec, _, d = top15
    (tmp_path / "g.toml").write_text(xt.geometry_toml(rec, opaque_diameter_m=None))
    res = track(rec.stack, tmp_path / "g.toml", tmp_path / "t.h5", flat=rec.flat,
                dark=rec.dark, progress=False)
    c = res.calibration
    true = rec.scene.core_d_m
    assert abs(c["opaque_diameter_m_used"] - true) < 0.04 * true
    assert c["opaque_diameter_estimate_err_m"] > 0
    assert res.geometry.opaque_diameter_m == pytest.approx(c["opaque_diameter_m_used"])
    err, _, found, low = _errors(res, rec)
    fixed = res.columns["fixed_bed"] > 0
    assert np.sqrt(np.mean(err[fixed, 2] ** 2)) < 0.5e-3


def test_side_view_30fps_depth_from_size_is_flagged_with_honest_errors(tmp_path):
    """Along the axis the fixed bed cannot calibrate the size: depth from size keeps its
    systematic error (2 %, ~10 mm here), every such position is flagged, errors honest."""
    rec = xt.render_recording(tmp_path, camera=_camera("side"), rate_hz=30.0, n_frames=150,
                              rng=5)
    (tmp_path / "geom.toml").write_text(xt.geometry_toml(rec))
    res = track(rec.stack, tmp_path / "geom.toml", tmp_path / "t.h5", flat=rec.flat,
                dark=rec.dark, progress=False)
    err, sig, found, low = _errors(res, rec)
    assert found[rec.in_bed].mean() >= 0.9
    assert len(res.solid.segments) >= 1
    fixed = res.columns["fixed_bed"] > 0
    # y, z in the image plane: sub-millimetre in the fixed bed despite the depth's error
    assert np.sqrt(np.mean(err[fixed, 1] ** 2)) < 1e-3
    assert np.sqrt(np.mean(err[fixed, 2] ** 2)) < 1e-3
    # x is the depth: not known to 2 mm, so not confident
    assert low[found].mean() > 0.9
    assert any("flagged" in w for w in res.warnings)
    for k in range(3):
        ratio = math.sqrt(np.mean((err[found, k] / sig[found, k]) ** 2))
        assert 0.5 < ratio < 1.6, ("xyz"[k], ratio)


def test_fit_on_radiosphere_projections_with_its_motion_displacements():
    """radioSphere's projector (an independent code; skipped when it is not installed)
    renders the core, sharp and smeared by its own motion displacements; the exposure
    model recovers the centre and the size, the sharp model reads the smear as size."""
    rs = pytest.importorskip("radioSphere.projectSphere")
    from tracking.geometry import SIDE_VIEW, Geometry
    from tracking.refine import SphereFitter

    sod, sdd, pix, mu, r_core = 550.0, 1100.0, 0.6, 3.0, 0.75      # mm, 1/mm
    n = 64
    # radioSphere: source at the origin, beam along +X, +Y to smaller columns, +Z to smaller
    # rows, principal point at the detector's centre; tumbler frame (SOD - X, -Y, Z) in a
    # side view
    g = Geometry(source_to_detector_m=sdd * 1e-3, source_to_axis_m=sod * 1e-3,
                 pixel_size_m=pix * 1e-3, image_shape_px=(n, n),
                 centre_px=((n - 1) / 2, (n - 1) / 2), beam_direction=SIDE_VIEW,
                 opaque_diameter_m=2 * r_core * 1e-3, core_attenuation_1_m=mu * 1e3,
                 focal_spot_sigma_m=0.0, detector_blur_px=0.0, tracer_diameter_m=3e-3)
    fitter = SphereFitter(g)
    rng = np.random.default_rng(1)
    out = {}
    for label, disp in (("sharp", np.zeros(3)), ("smeared", np.array([0.0, 2.4, -1.2]))):
        errs, ratios, ratios0 = [], [], []
        for k in range(6):
            pos = np.array([sod + rng.uniform(-40, 40), rng.uniform(-4, 4), rng.uniform(-4, 4)])
            # its projector samples pixel centres: 4 x 4 finer pixels, averaged in intensity
            length = rs.projectSphereMM(pos[None], np.array([r_core]), sourceDetectorDistMM=sdd,
                                        pixelSizeMM=pix / 4, detectorResolution=[4 * n, 4 * n],
                                        displacementsMM=disp[None] if disp.any() else None)
            trans = np.exp(-mu * length).reshape(n, 4, n, 4).mean(axis=(1, 3))
            photons = 2e4 * trans
            t = rng.poisson(photons) / 2e4
            p_t = np.array([(sod - pos[0]) * 1e-3, -pos[1] * 1e-3, pos[2] * 1e-3])
            uv, w = g.project(p_t)
            # radioSphere's displacement is centred on the position: the image path
            d_uv = g.project(p_t + 0.5 * np.array([-disp[0], -disp[1], disp[2]]) * 1e-3)[0] - \
                g.project(p_t - 0.5 * np.array([-disp[0], -disp[1], disp[2]]) * 1e-3)[0]
            d_true = g.apparent_diameter_px(w, uv)
            args = (t[None], np.full((1, n, n), 2e4), np.array([[0, 0]]), uv[None] + 0.3,
                    np.array([0.5 * d_true]), np.array([1.0]))
            res = fitter.fit(*args, smear_px=d_uv[None])
            res0 = fitter.fit(*args)
            errs.append(np.hypot(*(res.uv_px[0] - uv)))
            ratios.append(2 * res.radius_px[0] / d_true)
            ratios0.append(2 * res0.radius_px[0] / d_true)
        out[label] = (np.max(errs), np.median(ratios), np.median(ratios0))
    assert out["sharp"][0] < 0.1 and abs(out["sharp"][1] - 1) < 0.02
    assert out["smeared"][0] < 0.15 and abs(out["smeared"][1] - 1) < 0.03
    assert out["smeared"][2] > out["smeared"][1] + 0.05      # without the model: too large


def test_window_only_path_tracks_like_the_whole_frame_reference(top15, tmp_path):
    """The default path (while lost, a whole-frame search every ``acquire_every_frames``
    frames; one fit per frame, its smear from the detections on both sides) against the
    reference (every lost frame searched whole, every frame refitted): the same frames
    found, positions within 0.1 px (median 0.02 px), with far fewer whole-frame searches
    and second fits."""
    rec, res, d = top15
    ref = track(rec.stack, d / "geom.toml", tmp_path / "ref.h5", flat=rec.flat, dark=rec.dark,
                options=TrackOptions(acquire_every_frames=1, refit_smear_tol_px=0.0),
                progress=False)
    cw, cr = res.columns, ref.columns
    fw, fr = np.isfinite(cw["u_px"]), np.isfinite(cr["u_px"])
    assert fr.mean() >= 0.9
    assert np.array_equal(fw, fr)
    duv = np.hypot(cw["u_px"][fw] - cr["u_px"][fw], cw["v_px"][fw] - cr["v_px"][fw])
    assert duv.max() < 0.1 and np.median(duv) < 0.02, (duv.max(), np.median(duv))
    assert res.calibration["full_frame_searches"] < ref.calibration["full_frame_searches"]
    assert res.calibration["exposure_refits"] < 0.5 * ref.calibration["exposure_refits"]
    # and the fixed bed's depth is as good either way (top view: depth is z)
    for r in (res, ref):
        err, _, found, low = _errors(r, rec)
        ok = found & ~low & (r.columns["fixed_bed"] > 0)
        assert np.sqrt(np.mean(err[ok, 2] ** 2)) < 0.5e-3


def test_cheap_post_pass_tracks_like_the_reference(top15, tmp_path):
    """The stages after the pass made cheap (the flowing-layer passage grid's paths and
    scores by numba kernels, the rigid-rotation fits with analytic Jacobians) against the
    reference (``reference_post_pass``: numpy arrays, finite-difference Jacobians), on an
    independent recording with flowing-layer passages: the same frames found, the same
    passages, segments and flags, positions within 0.05 px and 0.1 mm and errors within
    1 % (measured on the bench's recordings: positions equal to 1e-8 px, errors to 2e-8
    relative). Its speed is the bench's to show (bench/bench_tracking_speed.py), not a
    test's: a CPU-time comparison fails on a loaded machine."""
    rec, res, d = top15
    fast = track(rec.stack, d / "geom.toml", tmp_path / "fast.h5", flat=rec.flat,
                 dark=rec.dark, progress=False)
    ref = track(rec.stack, d / "geom.toml", tmp_path / "ref.h5", flat=rec.flat, dark=rec.dark,
                options=TrackOptions(reference_post_pass=True), progress=False)
    cf, cr = fast.columns, ref.columns
    ff, fr = np.isfinite(cf["u_px"]), np.isfinite(cr["u_px"])
    assert fr.mean() >= 0.9
    assert np.array_equal(ff, fr)
    assert ref.calibration["layer_passages_detected"] >= 1
    for key in ("layer_passages", "layer_passages_detected", "n_fixed_bed_segments"):
        assert fast.calibration[key] == ref.calibration[key], key
    duv = np.hypot(cf["u_px"][ff] - cr["u_px"][ff], cf["v_px"][ff] - cr["v_px"][ff])
    dxyz = np.linalg.norm(np.column_stack([cf[k][ff] - cr[k][ff] for k in "xyz"]), axis=1)
    assert duv.max() < 0.05 and dxyz.max() < 1e-4, (duv.max(), dxyz.max())
    assert np.array_equal(cf["fixed_bed"], cr["fixed_bed"])
    assert np.array_equal(cf["flags"], cr["flags"])
    for k in ("sigma_x", "sigma_y", "sigma_z"):
        rel = np.abs(cf[k][ff] - cr[k][ff]) / cr[k][ff]
        assert rel.max() < 0.01, (k, rel.max())


def test_flowing_layer_frames_found_at_15fps_with_honest_depth(top15):
    """The layer's frames, smeared over several diameters, are found by the passage search
    (exit, straight run, entry); none far off unflagged; depth carried across the layer."""
    rec, res, _ = top15
    err, sig, found, low = _errors(res, rec)
    layer = ~rec.in_bed
    assert layer.sum() >= 8
    assert found[layer].mean() >= 0.9
    assert found.mean() >= 0.97
    ok = found & ~low
    assert np.max(np.linalg.norm(err[ok], axis=1)) < 5e-3
    # depth over the path from the first segment to the last (the layer's included); before
    # and after them depth is the size's, and flagged
    segs = res.solid.segments
    inner = np.zeros(len(found), bool)
    inner[segs[0]["first_frame"]:segs[-1]["last_frame"] + 1] = True
    assert np.sqrt(np.mean(err[found & inner, 2] ** 2)) < 2.5e-3
    assert low[found & ~inner].all()
    lay = found & layer
    assert np.sqrt(np.mean(err[lay, 2] ** 2)) < 6e-3
    ratio = math.sqrt(np.mean((err[lay, 2] / sig[lay, 2]) ** 2))
    assert 0.5 < ratio < 2.0, ratio
    assert res.calibration["layer_passages_detected"] >= 1


def test_slipping_bed_is_found_with_its_own_rate(tmp_path):
    """A bed turning at 0.65 of the wall's rate (a smooth wall): the segments are found
    with their own fitted rate, written per segment in the track file, and the fixed bed's
    depth is the rotation's, not the size's."""
    scene = xt.TruthScene(bed_slip=0.65)
    rec = xt.render_recording(tmp_path, camera=_camera(), scene=scene, rate_hz=15.0,
                              n_frames=120, rng=4)
    (tmp_path / "geom.toml").write_text(xt.geometry_toml(rec))
    res = track(rec.stack, tmp_path / "geom.toml", tmp_path / "t.h5", flat=rec.flat,
                dark=rec.dark, progress=False)
    err, sig, found, low = _errors(res, rec)
    assert len(res.solid.segments) >= 1
    fixed = res.columns["fixed_bed"] > 0
    assert fixed[rec.in_bed].mean() >= 0.7
    om_true = scene.omega_rad_s * scene.bed_slip
    for s in res.solid.segments:
        assert abs(s["omega_rad_s"] - om_true) < 0.05 * om_true, s["omega_rad_s"]
    assert np.sqrt(np.mean(err[fixed, 2] ** 2)) < 0.5e-3
    tr = read_track(res.path, "tracer")
    rates = np.asarray(tr.meta.extra["segment_omega_rad_s"])
    assert len(rates) == len(res.solid.segments)
    assert np.all(np.abs(rates - om_true) < 0.05 * om_true)


@pytest.fixture(scope="module")
def top30(tmp_path_factory):
    return _tracked_top_view(tmp_path_factory.mktemp("ind30"), 30.0, 5)[:2]


def _ratio(err, sig):
    """RMS of actual error / reported sigma per coordinate, and the sample count."""
    return np.sqrt(np.mean((err / sig) ** 2, axis=0)), len(err)


def _pooled(recordings, group):
    """Errors and sigmas of ``group(res, found, low, fixed)`` pooled over recordings."""
    errs, sigs = [], []
    for rec, res in recordings:
        err, sig, found, low = _errors(res, rec)
        sel = group(res, found, low, res.columns["fixed_bed"] > 0)
        errs.append(err[sel])
        sigs.append(sig[sel])
    return np.concatenate(errs), np.concatenate(sigs)


def test_reported_sigmas_are_honest_on_independent_frames(top15, top30):
    """Issue 19 item 3 (actual / reported between 0.7 and 1.5), asserted within 0.6-1.7.

    The ratio's relative scatter from n independent samples is about ``1 / sqrt(2 n)``.
    Lateral (x, y) over the unflagged samples of both recordings (about 270, correlated
    from frame to frame: at least ~50 independent, scatter <= 10 %); the flowing layer's
    x, y, z over every found frame off the fixed bed (about 30: scatter ~13 %); the margins
    are >= 2.5 times that scatter around the measured values (x, y: 0.87, 1.07 over 270
    unflagged samples; layer x, y, z: about 0.81, 1.12, 1.02 over 32 frames).
    """
    rec15, res15, _ = top15
    recs = [(rec15, res15), top30]
    err, sig = _pooled(recs, lambda res, found, low, fixed: found & ~low)
    (rx, ry, _), n = _ratio(err, sig)
    assert n >= 200
    assert 0.6 < rx < 1.7 and 0.6 < ry < 1.7, (rx, ry, n)
    err, sig = _pooled(recs, lambda res, found, low, fixed: found & ~fixed)
    ratios, n = _ratio(err, sig)
    assert n >= 20, n
    assert np.all((0.6 < ratios) & (ratios < 1.7)), (ratios, n)


def _segment_depth_ratios(rec, res):
    """Per fixed-bed segment: RMS of actual / reported sigma_z (one sample each: the
    depth's error is the segment's fitted rotation's, nearly constant along it)."""
    err, sig, _, _ = _errors(res, rec)
    fixed = res.columns["fixed_bed"] > 0
    out = []
    for s in res.solid.segments:
        sel = np.zeros(len(fixed), bool)
        sel[s["first_frame"]:s["last_frame"] + 1] = True
        sel &= fixed
        if sel.any():
            out.append(math.sqrt(np.mean((err[sel, 2] / sig[sel, 2]) ** 2)))
    return out


def test_fixed_bed_depth_sigma_is_not_understated(top15, top30):
    """The fixed bed's sigma_z is not too small: per segment (5 segments in all; the
    depth error is one number per segment, so these are 5 samples, not ~270), the RMS
    ratio is below 1.7 (measured 0.66, 1.20, 0.67 at 15 and 0.46, 0.01 at 30 frames/s in
    these crops, RMS 0.71; for 5 samples of a right model the RMS lies within 0.48-1.49
    nine times in ten)."""
    r = _segment_depth_ratios(*top15[:2]) + _segment_depth_ratios(*top30)
    assert len(r) >= 4
    assert math.sqrt(np.mean(np.square(r))) < 1.7, r


def test_fixed_bed_depth_sigma_is_not_overstated(top15, top30):
    """Issue 19 item 3 for the fixed bed's depth: the segments' sandwich covariance and
    only the residuals' excess that does not scale with the frames' own errors
    (``tracking.motion.rattle_variance``; here about 0.05 of 0.2 px) give RMS 0.71 over
    the 5 segments (it was 0.38 when the whole excess counted as a 3-D deviation)."""
    r = _segment_depth_ratios(*top15[:2]) + _segment_depth_ratios(*top30)
    assert math.sqrt(np.mean(np.square(r))) > 0.6, r
