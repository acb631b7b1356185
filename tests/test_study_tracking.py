"""Tracking study: error against frame rate per localization method, on rendered frames."""

import numpy as np
import pytest

from tracking import paper_like_geometry
from tumblerlab.app.cli import main
from tracking.study import TrackingStudySettings, run_tracking_study


@pytest.fixture(scope="module")
def geometry():
    return paper_like_geometry((512, 512), pixel_size_m=6e-4)


def _table(geometry, **kw):
    base = dict(n_positions=2, n_realisations=6, n_sub=5)
    base.update(kw)
    return run_tracking_study(geometry, TrackingStudySettings(**base)).set_index(
        ["method", "photons_per_pixel_at_reference", "frame_rate_hz"])


def test_noise_and_method_ranking_without_motion(geometry):
    """Static tracer: the model fit beats both centroid methods laterally, and 16x the
    photons shrinks the model's lateral error (by about 4; at least 2 asserted)."""
    t = _table(geometry, frame_rates_hz=(100.0,), photons_per_pixel=(2e4, 1.25e3),
               speed_m_s=0.0)
    for level in (2e4, 1.25e3):
        model = t.loc[("model", level, 100.0), "rms_lateral_px"]
        for other in ("centroid", "trackpy"):
            assert model < t.loc[(other, level, 100.0), "rms_lateral_px"]
    assert (t.loc[("model", 1.25e3, 100.0), "rms_lateral_px"]
            > 2 * t.loc[("model", 2e4, 100.0), "rms_lateral_px"])
    assert np.all(t["n_failed"] == 0)


def test_motion_blur_ruins_depth_at_low_frame_rate(geometry):
    """0.1 m/s: at 25 frames/s the tracer moves 4 mm per frame and the fitted size (so the
    depth) is far off; at 400 frames/s the model's depth error is at least 10x smaller."""
    t = _table(geometry, frame_rates_hz=(25.0, 400.0), photons_per_pixel=(2e4,),
               speed_m_s=0.1)
    slow = t.loc[("model", 2e4, 25.0), "rms_depth_m"]
    fast = t.loc[("model", 2e4, 400.0), "rms_depth_m"]
    assert fast < slow / 10
    assert t.loc[("model", 2e4, 400.0), "blur_m"] == pytest.approx(0.1 / 400)


def test_cli_tracking_study(tmp_path, capsys):
    geom = tmp_path / "g.toml"
    geom.write_text(paper_like_geometry((256, 256), pixel_size_m=1.2e-3).to_toml())
    code = main(["study", "tracking", str(geom), "-o", str(tmp_path / "out"),
                 "--frame-rates", "100", "--photons", "20000"])
    assert code == 0
    assert (tmp_path / "out" / "tracking_table.csv").stat().st_size > 0
    assert (tmp_path / "out" / "tracking_error.png").stat().st_size > 0
    assert main(["study", "tracking", str(geom), "-o", str(tmp_path / "o2"),
                 "--frame-rates", "0"]) == 2
