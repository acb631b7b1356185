"""The flowing layer's reported lateral errors (issue 19 item 3), on a recording rendered by
``tests/xray_truth.py`` (not by ``tracking.forward``).

A passage of the renderer's kinematic path (a straight run down the free surface at
constant speed, dipping 4 mm below it), 30 frames/s, frame-long exposures, in the test
crop. The truth is the renderer's mid-exposure position. Before the errors were split
along and across the predicted smear, the layer frames' x (across the run in this top
view) was over-stated: the fitted frames took in their distance to the passage's model
in both image coordinates (and scaled by the fixed bed's residual scale), the frames
from the passage alone a floor of a tenth of a diameter across the run.
"""

from __future__ import annotations

import numpy as np
import pytest

import xray_truth as xt

from tracking.pipeline import track

CROP = dict(shape=(448, 256), principal_px=(128.0 + 88.0, 224.0 - 3.0))
RATE_HZ = 30.0
N_FRAMES = 120


@pytest.fixture(scope="module")
def passage30(tmp_path_factory):
    d = tmp_path_factory.mktemp("layer30")
    scene = xt.TruthScene()
    path, _ = xt.kinematic_path(scene, N_FRAMES / RATE_HZ + 1.0, rng=11, start_fraction=0.5)
    rec = xt.render_recording(d, camera=xt.Camera(**CROP), scene=scene, rate_hz=RATE_HZ,
                              n_frames=N_FRAMES, path=path, t0_s=0.0, rng=5)
    (d / "geom.toml").write_text(xt.geometry_toml(rec))
    res = track(rec.stack, d / "geom.toml", d / "track.h5", flat=rec.flat, dark=rec.dark,
                progress=False)
    return rec, res


def test_layer_lateral_errors_are_honest(passage30):
    """Actual error / reported sigma (RMS over the frames off the fixed bed) within
    0.7-1.5 in x and 0.55-1.5 in y. Measured on this recording: 14 frames (12 truly in
    the layer), x 0.81 and y 0.72 (0.52 and 0.48 with the code before, 60143d2's
    tracking); the model's across misfit 0.28 px from the fitted layer frames."""
    rec, res = passage30
    c = res.columns
    found = np.isfinite(c["x"])
    assert found.all()
    layer = found & (c["fixed_bed"] == 0)
    assert layer.sum() >= 10
    err = np.column_stack([c[k] - rec.mid_positions_m[:, i] for i, k in enumerate("xy")])
    sig = np.column_stack([c["sigma_" + k] for k in "xy"])
    ratio = np.sqrt(np.mean((err[layer] / sig[layer]) ** 2, axis=0))
    assert 0.7 <= ratio[0] <= 1.5, ratio
    assert 0.55 <= ratio[1] <= 1.5, ratio
    # the across misfit came from the data (fitted layer frames), not the floor
    assert res.calibration["layer_misfit_frames"] >= 3
    assert 0.0 <= res.calibration["layer_misfit_across_px"] < 3.0     # half a diameter
