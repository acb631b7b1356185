"""The independent renderer's moving bed (``tests/xray_truth.py``): same sums, same frames.

A recording whose bed moves (:class:`xray_truth.MovingBed`, the demo's smooth-wall
samples) must reduce to the static render when every snapshot is the same bed, and its
fast per-bed optical depth must equal the reference sum of :func:`static_optical_depth`.
"""

import numpy as np
import pytest
import tifffile

import xray_truth as xt

CAM = xt.Camera(pixel_m=3.2e-3, shape=(48, 48), principal_px=(24.5, 23.5))
SCENE = xt.TruthScene(bead_d_m=8e-3, tracer_d_m=8e-3, core_d_m=5.3e-3)


def _bed():
    pts = xt.bead_bed(SCENE)
    return xt.Bed(np.ascontiguousarray(pts), np.full(len(pts), 4e-3))


def test_bed_optical_depth_is_the_reference_sum():
    bed = _bed()
    ref = xt.static_optical_depth(CAM, SCENE, 2, bed)
    np.testing.assert_allclose(xt.bed_optical_depth(CAM, SCENE, bed), ref, rtol=0, atol=1e-9)
    assert ref.max() > 0.1                    # the beads are in view, not only the shell


def test_exposure_weights_are_trapezoidal():
    bed = _bed()
    t = np.arange(7) / 60.0
    moving = xt.MovingBed(t, np.repeat(bed.centres_m[None], 7, axis=0), bed.radii_m)
    idx, w = moving.exposure_weights(2 / 60.0, 4 / 60.0)
    assert idx == [2, 3, 4] and w == pytest.approx([0.25, 0.5, 0.25])
    idx, w = moving.exposure_weights(2.2 / 60.0, 2.4 / 60.0)   # none inside: the nearest
    assert idx == [2] and w == pytest.approx([1.0])
    with pytest.raises(ValueError):
        xt.MovingBed(t[::-1], moving.centres_m, bed.radii_m)


def test_a_bed_that_does_not_move_renders_as_the_static_bed(tmp_path):
    bed = _bed()
    path = xt.sampled_path(np.array([0.0, 0.2]), np.array([[0.0, 0.0, -0.04],
                                                           [0.01, 0.02, -0.045]]))
    t = np.arange(13) / 60.0
    moving = xt.MovingBed(t, np.repeat(bed.centres_m[None], len(t), axis=0), bed.radii_m)
    kw = dict(camera=CAM, scene=SCENE, rate_hz=30.0, n_sub=10, path=path, rng=4, bit_depth=8)
    a = xt.render_recording(tmp_path / "a", bed=bed, **kw)
    b = xt.render_recording(tmp_path / "b", bed=moving, **kw)
    fa, fb = tifffile.imread(a.stack), tifffile.imread(b.stack)
    assert fa.shape == (6, 48, 48)
    # the same sums in another order: rounding may move a few counts by one
    assert np.abs(fa.astype(int) - fb.astype(int)).max() <= 1
    assert np.mean(fa != fb) < 0.01


def test_a_turning_bed_moves_the_background(tmp_path):
    bed = _bed()
    t = np.arange(13) / 60.0
    ang = 2.0 * t                                        # the bed turns about +x at 2 rad/s
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    p = bed.centres_m
    turned = np.stack([p[:, 0] + 0 * c, c * p[:, 1] - s * p[:, 2], s * p[:, 1] + c * p[:, 2]],
                      axis=-1)
    moving = xt.MovingBed(t, turned, bed.radii_m)
    first = xt.bed_optical_depth(CAM, SCENE, moving.bed(0))
    last = xt.bed_optical_depth(CAM, SCENE, moving.bed(12))
    assert np.abs(first - last).max() > 0.05            # the texture moved in 0.2 s
