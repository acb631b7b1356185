"""tracking: rendered X-ray stacks with known truth through the whole pipeline.

Geometry of these tests (``paper_like_geometry`` at 512 x 512, 0.6 mm pixels):
source 0.5 m from the axis, detector 1.0 m from the source, a 14 cm tumbler
(R = 0.07 m, 3 mm wall) filled at 30 %, a 3 mm tracer with a 2 mm opaque
core (5.8 to 7.8 px wide), 6.5 rpm, 30 frames/s, 2e4 open-beam photons per
pixel, bed attenuation 15 /m (a smooth slab).
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from tumblerlab.errors import ConfigError, TumblerError
from tumblerlab.trackfile import FLAG_LOST, list_tracks, read_track

from tracking.correct import estimate_omega_from_positions
from tracking.forward import (RenderSettings, Renderer, circulation_path, cramer_rao_bound,
                              render_stack)
from tracking.geometry import SIDE_VIEW, Geometry, paper_like_geometry
from tracking.io import open_stack
from tracking.pipeline import TrackOptions, track
from tracking.refine import SphereFitter, refine_trackpy

RATE = 30.0


def geometry(**kw):
    base = dict(pixel_size_m=6e-4, frame_rate_hz=RATE)
    base.update(kw)
    return paper_like_geometry((512, 512), **base)


@pytest.fixture(scope="module")
def main_run(tmp_path_factory):
    """A 240-frame recording (two circulations, 0.1 mm rattle) tracked once for several tests."""
    d = tmp_path_factory.mktemp("trk")
    g = geometry()
    path = circulation_path(g, 240, RATE, radii_m=(0.045, 0.055), x_m=-0.03, jitter_m=1e-4,
                            rng=12)
    rs = render_stack(path, g, d / "stack.tif", rng=2)
    res = track(d / "stack.tif", g, d / "track.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False)
    return g, rs, res, d


# ------------------------------------------------------------------ geometry

def test_projection_round_trip_and_depth_from_size():
    g = geometry(axis_angle_rad=0.3, principal_point_px=(240.0, 270.0))
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.06, 0.06, size=(50, 3))
    uv, w = g.project(p)
    np.testing.assert_allclose(g.deproject(uv, w), p, atol=1e-12)
    d = g.apparent_diameter_px(w, uv)
    np.testing.assert_allclose(g.depth_from_apparent_diameter(d, uv), w, rtol=1e-12)
    # on the central ray: L = SDD * D / D_img (small-angle)
    d0 = float(g.apparent_diameter_px(0.5))
    assert d0 == pytest.approx(1.0 * 2e-3 / 0.5 / g.pixel_size_m, rel=1e-5)
    # top view: +x along +u, +y along -v at angle 0
    g0 = geometry()
    (u1, v1), _ = g0.project([0.01, 0, 0])
    (u2, v2), _ = g0.project([0, 0.01, 0])
    assert u1 > g0.centre_px[0] and v2 < g0.centre_px[1]


def test_side_view_basis():
    g = geometry(beam_direction=SIDE_VIEW)
    e_u, e_v, b = g.basis
    np.testing.assert_allclose(b, [-1, 0, 0])
    np.testing.assert_allclose(e_u, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(e_v, [0, 0, -1], atol=1e-12)   # rows run down with gravity
    uv, w = g.project([0.02, 0.0, 0.0])
    assert w == pytest.approx(0.5 - 0.02)


def test_toml_round_trip_and_rpm(tmp_path):
    g = geometry(axis_angle_rad=0.1)
    f = tmp_path / "g.toml"
    f.write_text(g.to_toml())
    g2 = Geometry.from_toml(f)
    assert g2.axis_angle_rad == g.axis_angle_rad and g2.case == g.case
    np.testing.assert_allclose(g2.project([0.01, 0.02, 0.03])[0], g.project([0.01, 0.02, 0.03])[0])
    text = g.to_toml().replace(f"omega_rad_s = {g.omega_rad_s!r}", "rotation_rate_rpm = 6.5")
    assert Geometry.from_toml_text(text).omega_rad_s == pytest.approx(6.5 * 2 * math.pi / 60)


@pytest.mark.parametrize("change, words", [
    (("source_to_axis_m = 0.5", "source_to_axis_m = 0.05"), "source is inside the tumbler"),
    (("source_to_detector_m = 1.0", "source_to_detector_m = 0.52"), "detector is nearer"),
    (("diameter_m = 0.003", "diameter_m = 0.2"), "not smaller than the tumbler"),
    (("pixel_size_m = 0.0006", "pixel_size_m = -1.0"), "'pixel_size_m' must be > 0"),
    (("[tracer]", "[tracer]\ncolour = 1"), "unknown key"),
    (("axis_angle_rad = 0.0", "axis_angle_rad = \"up\""),
     "[geometry] axis_angle_rad = 'up': expected a number"),
])
def test_impossible_geometry_is_a_clear_error(tmp_path, change, words):
    text = geometry().to_toml().replace(*change, 1)
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        Geometry.from_toml(f)
    assert words in str(exc.value) and str(f) in str(exc.value)


# ------------------------------------------------------------- localization

def _noisy_windows(renderer, p, n, rng, side=32):
    """``n`` Poisson realisations of the window around the tracer (transmission)."""
    g = renderer.geometry
    uv, w = g.project(p)
    lam = renderer.expected_photons(p)
    r0, c0 = int(round(uv[1])) - side // 2, int(round(uv[0])) - side // 2
    lw = lam[r0:r0 + side, c0:c0 + side]
    i0 = renderer.settings.photons_per_pixel * renderer.gain_map[r0:r0 + side, c0:c0 + side]
    data = rng.poisson(np.broadcast_to(lw, (n,) + lw.shape)) / i0
    return uv, w, data, np.broadcast_to(i0, data.shape).copy(), np.array([[r0, c0]] * n)


@pytest.mark.parametrize("p", [(-0.03, 0.02, -0.04), (0.035, -0.03, -0.045), (0.0, 0.0, -0.06)])
def test_lateral_rms_within_1p5_cramer_rao(p):
    g = geometry()
    renderer = Renderer(g, RenderSettings(flat_frames=0), rng=1)
    p = np.asarray(p)
    crb = cramer_rao_bound(renderer, p)
    rng = np.random.default_rng(5)
    n = 60
    uv, w, data, wbase, origins = _noisy_windows(renderer, p, n, rng)
    fit = SphereFitter(g).fit(data, wbase, origins, uv + rng.normal(0, 0.3, (n, 2)),
                              np.full(n, 3.3), np.median(data[:, 0], axis=1))
    assert np.all(fit.status == 0)
    rms = np.sqrt(np.mean((fit.uv_px - uv) ** 2, axis=0))
    assert np.all(rms <= 1.5 * crb[:2]), (rms, crb)
    # the reported errors are honest (within a factor 1.5 of the scatter)
    assert np.all(np.abs(np.log(fit.err[:, :2].mean(axis=0) / rms)) < np.log(1.5))
    depth = g.depth_from_apparent_diameter(2 * fit.radius_px, fit.uv_px)
    assert np.sqrt(np.mean((depth - w) ** 2)) <= max(1.5 * crb[2], 1e-3)


def test_background_gradient_biases_position_less_than_0p02_px():
    g = geometry()
    p = np.array([-0.02, 0.01, -0.03])
    uv, _ = g.project(p)
    fitter = SphereFitter(g)
    out = {}
    for grad in [(0.0, 0.0), (0.005, 0.0), (0.0, 0.005), (0.0035, -0.0035)]:
        r = Renderer(g, RenderSettings(noise=False, scene_gradient_per_px=grad,
                                       pixel_gain_scatter=0.0), rng=1)
        lam = r.expected_photons(p) / (r.settings.photons_per_pixel * r.gain_map)
        r0, c0 = int(round(uv[1])) - 16, int(round(uv[0])) - 16
        t = lam[r0:r0 + 32, c0:c0 + 32]
        fit = fitter.fit(t[None], np.ones((1, 32, 32)), np.array([[r0, c0]]), uv[None] + 0.3,
                         np.array([3.2]), np.array([t[16, 0]]))
        out[grad] = fit.uv_px[0]
    for grad, got in out.items():
        assert np.all(np.abs(got - out[(0.0, 0.0)]) < 0.02), (grad, got - out[(0.0, 0.0)])
        assert np.all(np.abs(got - uv) < 0.02)


def test_model_fit_beats_trackpy_refinement():
    g = geometry()
    renderer = Renderer(g, RenderSettings(flat_frames=0), rng=3)
    p = np.array([0.02, -0.015, -0.035])
    rng = np.random.default_rng(9)
    n = 30
    uv, w, data, wbase, origins = _noisy_windows(renderer, p, n, rng)
    start = uv + rng.normal(0, 0.3, (n, 2))
    fit = SphereFitter(g).fit(data, wbase, origins, start, np.full(n, 3.3),
                              np.median(data[:, 0], axis=1))
    d = float(g.apparent_diameter_px(w, uv))
    tp = np.array([refine_trackpy(-np.log(np.clip(data[k], 1e-4, None)), start[k], origins[k], d)
                   for k in range(n)])
    rms_fit = np.sqrt(np.mean((fit.uv_px - uv) ** 2))
    rms_tp = np.sqrt(np.mean((tp - uv) ** 2))
    assert rms_fit < rms_tp / 3, (rms_fit, rms_tp)


# ---------------------------------------------------------------- pipeline

def test_pipeline_targets(main_run):
    g, rs, res, d = main_run
    c = res.columns
    assert res.n_found == 240 and res.n_lost == 0
    pos = np.column_stack([c["x"], c["y"], c["z"]])
    err = pos - rs.positions_m
    fixed = c["fixed_bed"] > 0
    assert fixed.sum() > 120 and len(res.solid.segments) >= 2
    depth_err = c["depth_m"] - rs.depth_m
    w_size = g.depth_from_apparent_diameter(c["apparent_diameter_px"],
                                            np.column_stack([c["u_px"], c["v_px"]]))
    assert np.sqrt(np.mean((w_size - rs.depth_m) ** 2)) <= 2e-3
    assert np.sqrt(np.mean(depth_err[fixed] ** 2)) <= 0.5e-3
    assert np.sqrt(np.mean(err[:, 0] ** 2)) <= 0.3e-3
    # the uncertainty columns are of the size of the errors (not arbitrary), in and out of
    # the fixed bed
    for sel in (fixed, ~fixed):
        ratio = np.sqrt(np.mean(err[sel, 2] ** 2)) / np.sqrt(np.mean(c["sigma_z"][sel] ** 2))
        assert 0.5 < ratio < 2.0, ratio
    # calibration check from the fixed bed: the size-depth agrees with the fit
    assert abs(res.calibration["depth_bias_m"]) < 1.5e-3


def test_fixed_bed_is_straight_after_correction(main_run):
    g, rs, res, d = main_run
    c = res.columns
    uv = np.column_stack([c["u_px"], c["v_px"]])
    before = g.deproject(uv, np.full(len(uv), g.source_to_axis_m))
    seg = res.solid.segment
    curved = []
    for s in range(len(res.solid.segments)):
        sel = seg == s
        curved.append(np.ptp(before[sel, 0]))          # curved: the magnification changes
        assert np.std(c["x"][sel] - rs.positions_m[sel, 0]) < 0.05e-3   # straight up to the rattle
    assert max(curved) > 1.5e-3


def test_track_file_contents(main_run):
    g, rs, res, d = main_run
    assert list_tracks(d / "track.h5") == ["tracer", "tracer.size_depth"]
    tr = read_track(d / "track.h5", "tracer")
    assert tr.meta.source == "experiment" and tr.meta.fill_fraction == 0.3
    assert tr.meta.tracer_diameter_m == 3e-3
    assert tr.units["u_px"] == "px" and tr.units["sigma_z"] == "m"
    np.testing.assert_allclose(tr.data["t"], np.arange(240) / RATE)
    assert "[geometry]" in tr.meta.config_text
    raw = read_track(d / "track.h5", "tracer.size_depth")
    assert len(raw.data) == 240


def test_calibration_estimates(main_run):
    g, rs, res, d = main_run
    c = res.calibration
    assert c["polarity"] == 1
    assert abs(c["outline_centre_u_px"] - g.centre_px[0]) < 0.1
    assert abs(c["outline_centre_v_px"] - g.centre_px[1]) < 0.1
    sod, err = c["source_to_axis_from_outline_m"], c["source_to_axis_from_outline_err_m"]
    assert abs(sod - g.source_to_axis_m) < max(2 * err, 1e-3)
    assert abs(c["axis_angle_estimate_rad"] - g.axis_angle_rad) < 2e-3
    # the rotation rate, when not given, from the fixed bed
    cols = res.columns
    found = np.isfinite(cols["x"])
    om = estimate_omega_from_positions(cols["t"], np.column_stack([cols["x"], cols["y"],
                                                                    cols["z"]]), found)
    assert om == pytest.approx(g.omega_rad_s, rel=0.02)


def test_centre_axis_and_rate_left_out_of_the_file_are_estimated(tmp_path):
    g = geometry(axis_angle_rad=0.2, centre_px=(258.5, 253.0))
    path = circulation_path(g, 150, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, tmp_path / "s.tif", rng=4)
    text = g.to_toml()
    for line in ("centre_px = [258.5, 253.0]\n", "axis_angle_rad = 0.2\n",
                 f"omega_rad_s = {g.omega_rad_s!r}\n"):
        assert line in text
        text = text.replace(line, "")
    (tmp_path / "g.toml").write_text(text)
    g_file = Geometry.from_toml(tmp_path / "g.toml")
    assert g_file.omega_rad_s is None and set(g_file.unspecified) == {"centre_px", "axis_angle_rad"}
    res = track(tmp_path / "s.tif", g_file, tmp_path / "t.h5", flat=rs.flat_path,
                dark=rs.dark_path, progress=False)
    c = res.calibration
    assert c["omega_estimate_rad_s"] == pytest.approx(g.omega_rad_s, rel=0.01)
    assert abs(c["axis_angle_estimate_rad"] - 0.2) < 3 * c["axis_angle_err_rad"] + 2e-3
    np.testing.assert_allclose(res.geometry.centre_px, g.centre_px, atol=0.1)
    err = np.column_stack([res.columns[k] for k in "xyz"]) - rs.positions_m
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 0.5e-3
    assert read_track(tmp_path / "t.h5").meta.omega_rad_s == pytest.approx(g.omega_rad_s, rel=0.01)


def test_hidden_and_leaving_tracer_are_flagged_not_invented(tmp_path):
    g = geometry()
    path = circulation_path(g, 90, RATE, radii_m=(0.05,))
    path[30:36, 1:] = np.nan                 # hidden
    path[60:70, 1:] = [0.2, 0.0, 0.0]        # out of the view
    rs = render_stack(path, g, tmp_path / "s.tif", rng=6)
    res = track(tmp_path / "s.tif", g, tmp_path / "t.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False)
    tr = read_track(tmp_path / "t.h5")
    lost = (tr.data["flags"].to_numpy() & FLAG_LOST) != 0
    truth_lost = np.zeros(90, bool)
    truth_lost[30:36] = truth_lost[60:70] = True
    np.testing.assert_array_equal(lost, truth_lost)
    assert np.all(np.isnan(tr.data["x"].to_numpy()[lost]))
    ok = ~lost
    err = tr.data[["x", "y", "z"]].to_numpy()[ok] - rs.positions_m[ok]
    assert np.max(np.abs(err[:, :2])) < 1e-3        # re-acquired correctly after each gap
    assert res.n_lost == 16


def test_inverted_8bit_folder_of_pngs_without_flat(tmp_path):
    import cv2

    g = geometry()
    path = circulation_path(g, 40, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, None, settings=RenderSettings(bit_depth=8, photons_per_pixel=5e3),
                      rng=7)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(rs.frames):
        cv2.imwrite(str(folder / f"img_{i}.png"), 255 - f)      # an inverted video
    res = track(folder, g, tmp_path / "t.h5", progress=False)
    assert res.calibration["polarity"] == -1
    assert res.n_found == 40
    err = np.column_stack([res.columns[k] for k in "xyz"]) - rs.positions_m
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 1e-3


def test_corrupt_frame_is_a_flagged_gap(tmp_path):
    import cv2

    g = geometry()
    path = circulation_path(g, 20, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, None, rng=8)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(rs.frames):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), f)
    data = (folder / "f007.png").read_bytes()
    (folder / "f007.png").write_bytes(data[:len(data) // 3])      # truncated
    res = track(folder, g, tmp_path / "t.h5", flat=rs.flat, dark=rs.dark, progress=False)
    assert res.n_unreadable == 1 and res.n_lost == 1
    tr = read_track(tmp_path / "t.h5")
    assert tr.data["flags"].iloc[7] & FLAG_LOST and np.isnan(tr.data["x"].iloc[7])
    assert res.n_found == 19


def test_frame_of_another_shape_stops_and_keeps_earlier_frames(tmp_path):
    import tifffile

    g = geometry()
    path = circulation_path(g, 12, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, None, rng=9)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(rs.frames):
        tifffile.imwrite(folder / f"f{i:03d}.tif", f if i != 9 else f[:-1])
    opt = TrackOptions(batch_frames=4)
    with pytest.raises(TumblerError, match=r"frame 9 has shape \(511, 512\)"):
        track(folder, g, tmp_path / "t.h5", flat=rs.flat, dark=rs.dark, options=opt,
              progress=False)
    kept = read_track(tmp_path / "t.h5", "tracer.size_depth")
    assert len(kept.data) == 9 and np.all(np.isfinite(kept.data["x"]))


def test_truncated_tiff_stack_tracks_every_complete_page_with_a_warning(tmp_path):
    g = geometry()
    path = circulation_path(g, 10, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, tmp_path / "s.tif", rng=10)
    data = (tmp_path / "s.tif").read_bytes()
    (tmp_path / "t.tif").write_bytes(data[:int(len(data) * 0.75)])
    res = track(tmp_path / "t.tif", g, tmp_path / "t.h5", flat=rs.flat, dark=rs.dark,
                progress=False)
    assert any("t.tif: the TIFF is truncated" in w for w in res.warnings)
    tr = read_track(tmp_path / "t.h5")
    n = len(tr.data)
    assert n == 7        # the pages whose pixel data lie before the cut (see test_tracking_io)
    err = tr.data[["x", "y"]].to_numpy() - rs.positions_m[:n, :2]
    assert np.max(np.abs(err)) < 1e-3


def test_side_view(tmp_path):
    g = geometry(beam_direction=SIDE_VIEW)
    path = circulation_path(g, 120, RATE, radii_m=(0.05,), x_m=0.02)
    rs = render_stack(path, g, tmp_path / "s.tif", rng=11)
    res = track(tmp_path / "s.tif", g, tmp_path / "t.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False)
    assert res.n_found == 120
    err = np.column_stack([res.columns[k] for k in "xyz"]) - rs.positions_m
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    assert rms[1] < 0.1e-3 and rms[2] < 0.1e-3       # y, z in the image plane
    assert rms[0] < 2e-3                              # x is the depth here


def test_readers_hdf5_and_video(tmp_path):
    import cv2
    import h5py

    frames = (np.arange(5 * 32 * 48).reshape(5, 32, 48) % 4000).astype(np.uint16)
    with h5py.File(tmp_path / "r.h5", "w") as f:
        ds = f.create_dataset("x/frames", data=frames)
        ds.attrs["frame_rate_hz"] = 12.5
    with open_stack(f"{tmp_path / 'r.h5'}:/x/frames") as src:
        assert len(src) == 5 and src.shape == (32, 48) and src.frame_rate_hz == 12.5
        np.testing.assert_array_equal(src.read_window(3, 2, 10, 5, 9), frames[3, 2:10, 5:9])
    vw = cv2.VideoWriter(str(tmp_path / "v.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (48, 32))
    for k in range(6):
        vw.write(np.full((32, 48, 3), 40 * k, np.uint8))
    vw.release()
    with open_stack(tmp_path / "v.avi") as src:
        assert len(src) == 6 and src.shape == (32, 48) and src.frame_rate_hz == 25.0
        assert abs(int(src.read(4).mean()) - 160) <= 3
    with pytest.raises(TumblerError, match="unknown recording type"):
        open_stack(tmp_path / "r.xyz") if (tmp_path / "r.xyz").write_text("") is not None else None


def test_lazy_tiff_reader_is_memory_mapped(main_run):
    g, rs, res, d = main_run
    with open_stack(d / "stack.tif") as src:
        assert src._memmap is not None and src.frame_rate_hz == RATE
        np.testing.assert_array_equal(src.read_window(5, 10, 20, 30, 40),
                                      src.read(5)[10:20, 30:40])


def test_cli_track_and_bad_geometry(main_run, tmp_path):
    g, rs, res, d = main_run
    geom = tmp_path / "g.toml"
    geom.write_text(g.to_toml())
    out = subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", "track", str(d / "stack.tif"),
                          "--geometry", str(geom), "-o", str(tmp_path / "t.h5"), "--flat",
                          str(rs.flat_path), "--dark", str(rs.dark_path), "--qa",
                          str(tmp_path / "qa"), "--no-progress"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "tracer found in 240" in out.stdout
    assert (tmp_path / "qa" / "tracking_qa.png").stat().st_size > 10000
    bad = tmp_path / "bad.toml"
    bad.write_text(g.to_toml().replace("source_to_axis_m = 0.5", "source_to_axis_m = 0.01"))
    out = subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", "track", str(d / "stack.tif"),
                          "--geometry", str(bad), "-o", str(tmp_path / "t2.h5")],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "source is inside the tumbler" in out.stderr


def test_compressed_tiff_sample_is_read_page_by_page(tmp_path):
    g = geometry()
    path = circulation_path(g, 20, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, tmp_path / "s.tif", rng=13, compression="zlib")
    with open_stack(tmp_path / "s.tif") as src:
        assert src._memmap is None and len(src) == 20 and src.frame_rate_hz == RATE
    res = track(tmp_path / "s.tif", g, tmp_path / "t.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False)
    err = np.column_stack([res.columns[k] for k in "xy"]) - rs.positions_m[:, :2]
    assert res.n_found == 20 and np.max(np.abs(err)) < 1e-4


def test_profile_kernel_against_slow_reference():
    """The radial (Hankel) profile against a brute-force 2-D Gaussian blur on a fine grid."""
    from scipy.ndimage import gaussian_filter
    from scipy.special import i0e, i1e

    from tracking import _refine_kernels as rk

    xs = np.linspace(0, 40, 81)
    np.testing.assert_allclose([rk.i0e(x) for x in xs], i0e(xs), rtol=3e-7)
    np.testing.assert_allclose([rk.i1e(x) for x in xs], i1e(xs), rtol=3e-7, atol=1e-12)
    f = SphereFitter(geometry())
    r, sigma, tau, h = 3.2, 0.7, 4.0, 0.2
    n = 40
    th, tdh, tds = np.empty(n), np.empty(n), np.empty(n)
    rk.sphere_profile(r, sigma, tau, h, n, f.nodes, f.weights, th, tdh, tds)
    sub = 40
    grid = (np.arange(24 * sub) - 12 * sub + 0.5) / sub
    xx, yy = np.meshgrid(grid, grid)
    d2 = xx ** 2 + yy ** 2
    absorbed = np.where(d2 < r * r, 1 - np.exp(-tau * np.sqrt(np.clip(1 - d2 / r ** 2, 0, None))), 0)
    ref = gaussian_filter(absorbed, sigma * sub)[12 * sub, 12 * sub:]
    np.testing.assert_allclose(th, np.interp(np.arange(n) * h, grid[12 * sub:], ref), atol=1e-3)
    # derivatives against finite differences of the kernel itself
    th2, tdh2, tds2 = np.empty(n), np.empty(n), np.empty(n)
    rk.sphere_profile(r + 1e-4, sigma, tau, h, n, f.nodes, f.weights, th2, tdh2, tds2)
    np.testing.assert_allclose((th2 - th) / 1e-4, tdh, atol=1e-3)
    rk.sphere_profile(r, sigma + 1e-5, tau, h, n, f.nodes, f.weights, th2, tdh2, tds2)
    np.testing.assert_allclose((th2 - th) / 1e-5, tds, atol=1e-3)


def test_exposure_mean_by_line_tables_against_sharp_models_and_the_sampled_fit():
    """The smeared model by line tables (long smears) against the mean of 400 sharp
    models along the path, and its fit against the sampled reference's (same noise)."""
    f = SphereFitter(geometry())
    uv = np.array([300.3, 220.7])
    r = 0.5 * f.geometry.apparent_diameter_px(0.52)
    shape, origin = (60, 60), (190, 270)
    bg = np.array([0.6, 1e-3, -5e-4, 0.0, 0.0, 0.0])
    s_k = (np.arange(400) + 0.5) / 400 - 0.5
    rng = np.random.default_rng(3)
    for smear in [(6.0, 2.0), (12.0, -5.0), (30.0, 10.0)]:
        ref = np.mean([f.model(shape, origin, uv + s * np.array(smear), r, bg) for s in s_k],
                      axis=0) + 0.02
        table = f.model(shape, origin, uv, r, bg, 0.02, smear)
        sampled = f.model(shape, origin, uv, r, bg, 0.02, smear, sampled=True)
        # of a shadow 0.6 deep: the table within 3e-4 (0.05 %), closer than the sampled mean
        assert np.abs(table - ref).max() < 3e-4
        assert np.abs(table - ref).max() < np.abs(sampled - ref).max()
        n = 12
        data = rng.poisson(ref * 2e4, (n,) + shape) / 2e4
        args = (data, np.full_like(data, 2e4), np.tile(origin, (n, 1)),
                np.tile(uv + 0.3, (n, 1)), np.full(n, 1.05 * r), np.full(n, 0.6),
                np.tile(smear, (n, 1)))
        a, b = f.fit(*args), f.fit(*args, sampled=True)
        assert np.all(a.status == 0) and np.all(b.status == 0)
        # the same iterations (the gradient is the table model's own) and the same answer
        assert abs(a.iterations.mean() - b.iterations.mean()) <= 1.0
        np.testing.assert_allclose(a.uv_px, b.uv_px, atol=2e-3)
        np.testing.assert_allclose(a.radius_px, b.radius_px, atol=2e-3)
        np.testing.assert_allclose(a.err[:, :3], b.err[:, :3], rtol=0.05)
        # and both at the truth within their errors
        assert np.all(np.abs(a.uv_px - uv) < 5 * a.err[:, :2])


def test_frame_of_another_dtype_is_refused(tmp_path):
    import tifffile

    folder = tmp_path / "frames"
    folder.mkdir()
    tifffile.imwrite(folder / "a0.tif", np.zeros((20, 20), np.uint16))
    tifffile.imwrite(folder / "a1.tif", np.zeros((20, 20), np.uint8))
    with open_stack(folder) as src:
        src.read(0)
        with pytest.raises(TumblerError, match="frame 1 has dtype uint8, expected uint16"):
            src.read(1)


def test_partial_view_without_outline_still_tracks(tmp_path):
    g = paper_like_geometry((256, 256), pixel_size_m=6e-4, frame_rate_hz=RATE)
    path = circulation_path(g, 30, RATE, radii_m=(0.03,), x_m=0.01)
    rs = render_stack(path, g, tmp_path / "s.tif", rng=14)
    res = track(tmp_path / "s.tif", g, tmp_path / "t.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False)
    assert "outline_radius_px" not in res.calibration     # too little of it is in view
    assert res.n_found == 30
    err = np.column_stack([res.columns[k] for k in "xyz"]) - rs.positions_m
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 0.3e-3
    with pytest.raises(TumblerError, match="no closed container outline"):
        track(tmp_path / "s.tif", g, tmp_path / "t2.h5", flat=rs.flat_path, dark=rs.dark_path,
              options=TrackOptions(estimate_centre=True), progress=False)


def test_scatter_the_core_does_not_block(tmp_path):
    g = geometry()
    path = circulation_path(g, 60, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, tmp_path / "s.tif", rng=15,
                      settings=RenderSettings(scatter_fraction=0.3))
    res = track(tmp_path / "s.tif", g, tmp_path / "t.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False, options=TrackOptions(solid_body=False))
    assert res.n_found == 60
    c = res.columns
    depth_err = c["depth_m"] - rs.depth_m
    assert np.sqrt(np.mean(depth_err ** 2)) <= 2e-3
    assert abs(np.mean(depth_err)) < 1e-3


def test_interrupted_run_keeps_finished_frames(main_run, tmp_path):
    from tracking.io import FrameSource, TiffStack

    g, rs, res, d = main_run

    class Interrupted(TiffStack):
        """The recording, with Ctrl-C pressed when frame 150 is reached."""

        def read(self, i):
            if i >= 150:
                raise KeyboardInterrupt
            return super().read(i)

        def read_window(self, i, *box):
            if i >= 150:
                raise KeyboardInterrupt
            return super().read_window(i, *box)

    src = Interrupted(d / "stack.tif")
    assert isinstance(src, FrameSource)
    with pytest.raises(KeyboardInterrupt):
        track(src, g, tmp_path / "t.h5", flat=rs.flat_path, dark=rs.dark_path, progress=False)
    kept = read_track(tmp_path / "t.h5", "tracer.size_depth")
    assert len(kept.data) == 150 and np.all(np.isfinite(kept.data["x"]))
