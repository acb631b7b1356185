"""The flowing-layer passage's speed profile (``TrackOptions.layer_alpha_max``), on a
recording rendered by ``tests/xray_truth.py`` (not by ``tracking.forward``).

The tracer's path is the renderer's kinematic one (fixed-bed arcs joined by straight runs
down the free surface, dipping 4 mm below it) with its runs re-timed to a constant
acceleration: the fraction of each run covered at its time fraction ``tau`` is
``tau + alpha tau (tau - 1)`` (``alpha = 0.25``: the tracer enters the layer at 0.75 and
leaves it at 1.25 times its mean speed). The truth is the renderer's mid-exposure
position.
"""

from __future__ import annotations

import numpy as np
import pytest

import xray_truth as xt
from tumblerlab.trackfile import FLAG_LOW_CONFIDENCE

from tracking.pipeline import TrackOptions, track

CROP = dict(shape=(448, 256), principal_px=(128.0 + 88.0, 224.0 - 3.0))
RATE_HZ = 15.0
N_FRAMES = 60
ALPHA = 0.25


def _accelerating(position, t_end_s, alpha, dt_s=1e-4):
    """``position`` with every flowing-layer run (where it is not in the bed) re-timed:
    the run's point at time fraction ``tau`` is the one it had at
    ``tau + alpha tau (tau - 1)``."""
    t = np.arange(0.0, t_end_s + dt_s, dt_s)
    bed = position.in_bed(t)
    edges = np.flatnonzero(np.diff(bed.astype(np.int8))) + 1
    bounds = np.r_[0, edges, len(t)]
    runs = [(t[a], t[min(b, len(t) - 1)]) for a, b in zip(bounds[:-1], bounds[1:])
            if not bed[a] and a > 0 and b < len(t)]

    def warped(tt):
        tt = np.atleast_1d(np.asarray(tt, float)).copy()
        for s0, s1 in runs:
            sel = (tt > s0) & (tt < s1)
            tau = (tt[sel] - s0) / (s1 - s0)
            tt[sel] = s0 + (s1 - s0) * (tau + alpha * tau * (tau - 1.0))
        return position(tt)

    warped.in_bed = position.in_bed
    warped.t_range = (0.0, float(t_end_s))
    return warped, runs


@pytest.fixture(scope="module")
def accelerating15(tmp_path_factory):
    d = tmp_path_factory.mktemp("acc15")
    scene = xt.TruthScene()
    base, _ = xt.kinematic_path(scene, N_FRAMES / RATE_HZ + 1.0, rng=11, start_fraction=0.5)
    path, runs = _accelerating(base, N_FRAMES / RATE_HZ + 0.5, ALPHA)
    rec = xt.render_recording(d, camera=xt.Camera(**CROP), scene=scene, rate_hz=RATE_HZ,
                              n_frames=N_FRAMES, path=path, t0_s=0.0, rng=5)
    (d / "geom.toml").write_text(xt.geometry_toml(rec))
    return rec, runs, d


def _layer_errors(rec, d, name, options):
    res = track(rec.stack, d / "geom.toml", d / f"{name}.h5", flat=rec.flat, dark=rec.dark,
                options=options, progress=False)
    c = res.columns
    err = np.column_stack([c[k] - rec.mid_positions_m[:, i] for i, k in enumerate("xyz")])
    sig = np.column_stack([c["sigma_" + k] for k in "xyz"])
    found = np.isfinite(c["x"])
    low = (np.asarray(c["flags"]) & FLAG_LOW_CONFIDENCE) > 0
    layer = found & ~rec.in_bed
    return res, err, sig, found, low, layer


def test_accelerating_passage_is_placed_along_its_run(accelerating15):
    """A passage accelerating down the layer (six frames, 0.38 s): the constant-speed
    run puts its frames off along the run (y, in this top view), the run with a fitted
    acceleration much less. Measured on this recording: layer-frame y RMS 0.79 mm with
    the speed profile (alpha 0.252 found), 1.58 mm at constant speed with the same refined
    exit and entry, 1.71 mm with the grid of exit x entry x dip alone (the code before the
    speed profile, 9caa26f); x within 0.35 mm either way."""
    rec, runs, d = accelerating15
    assert len(runs) >= 1 and (~rec.in_bed).sum() >= 5
    res, err, sig, found, low, layer = _layer_errors(rec, d, "alpha", TrackOptions())
    _, err0, _, found0, _, layer0 = _layer_errors(rec, d, "const",
                                                  TrackOptions(layer_alpha_max=0.0))
    assert res.calibration["layer_passages_detected"] >= 1
    assert found.mean() >= 0.97 and np.array_equal(found, found0)
    assert layer.sum() >= 5
    rms = lambda e, sel: float(np.sqrt(np.mean(e[sel] ** 2)))      # noqa: E731
    y_acc, y_const = rms(err[:, 1], layer), rms(err0[:, 1], layer0)
    assert y_acc < 1.1e-3, (y_acc, y_const)
    assert y_acc < 0.7 * y_const, (y_acc, y_const)
    # nothing unflagged far off, and the layer's reported lateral errors not understated
    ok = found & ~low
    assert np.max(np.linalg.norm(err[ok], axis=1)) < 5e-3
    ratio = np.sqrt(np.mean((err[layer, :2] / sig[layer, :2]) ** 2, axis=0))
    assert np.all(ratio < 1.7), ratio
