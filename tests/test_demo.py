"""``tumbler demo`` on a reduced setting: numbers checked against the stored truth.

The reduced setting tracks both full sample recordings but runs each simulation for only
0.1 s of settling and 0.1 s of rotation (so the simulated cases hold no complete
circulation: what is checked there is that they run and reach the report).
"""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tumblerlab.trackfile import read_track
from tumblerlab.app.pipelines.demo import DemoSettings, find_samples, run_demo, tracking_error

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def test_tracking_error_is_exact_on_identical_paths():
    t = np.arange(10) / 8.0
    df = pd.DataFrame({"t": t, "x": t, "y": 2 * t, "z": -t})
    err = tracking_error(df, df)
    assert err["found"] == 10 and err["rms_x_m"] == 0.0 and err["rms_z_m"] == 0.0
    shifted = df.assign(x=df["x"] + 1e-3)
    assert tracking_error(shifted, df)["bias_x_m"] == pytest.approx(1e-3)


def test_missing_samples_are_named(tmp_path):
    from tumblerlab.errors import TumblerError

    with pytest.raises(TumblerError, match="sample files not found"):
        find_samples(tmp_path)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    settings = DemoSettings(samples_dir=find_samples(SAMPLES), sim_duration_s=0.1,
                            settle_max_s=0.1, threads=1, progress=False)
    return run_demo(out, settings, log=lambda *_: None)


def test_demo_tracking_matches_truth(demo):
    tr = demo.tracking.set_index("wall")
    for wall in ("smooth", "rough"):
        row = tr.loc[wall]
        assert row["found"] >= 0.9 * row["frames"]
        # the samples are small (0.6 mm pixels at the axis, a 3.3 px core): lateral and
        # axial errors well under a pixel, depth from size a few mm
        assert row["rms_x_mm"] < 0.6 and row["rms_y_mm"] < 0.6
        assert row["rms_z_mm"] < 8.0
        assert row["circulations_matched"] >= 4
        assert row["drift_rmse_mm"] < 1.5


def test_demo_headline_against_truth(demo):
    head = demo.headline
    exp = head[head["source"] == "experiment"].set_index("wall_kind")
    assert sorted(exp.index) == ["rough", "smooth"]
    for wall in ("smooth", "rough"):
        truth = pd.read_csv(SAMPLES / f"truth_{wall}_circulations.csv")
        row = exp.loc[wall]
        assert row["n"] >= 4
        assert row["drift_mm"] == pytest.approx(1e3 * truth["drift_m"].mean(), abs=1.5)
        if row["n"] < 10:             # the samples hold 5 circulations: no interval
            assert row["interval"] == f"too few (n = {row['n']} < 10)"
            assert math.isnan(row["drift_lo_mm"])
        else:
            assert row["drift_lo_mm"] <= row["drift_mm"] <= row["drift_hi_mm"]
    smooth, rough = exp.loc["smooth"], exp.loc["rough"]
    # what the samples were drawn to show: more drift with the rough wall
    assert rough["drift_mm"] > smooth["drift_mm"] + 1.0


def test_demo_writes_report_and_simulations(demo):
    assert demo.report_html.is_file()
    text = demo.report_html.read_text()
    assert "Scale-down of the demo simulations" in text
    assert "Tracking error against the stored truth" in text
    # the scenes' t_c = 1e-3 s: 10 times the paper's
    assert "collision time 10 times the paper" in text and "20 times" not in text
    # the demo's caveat comes before the details
    assert text.index("This is not a validation") < text.index('id="details"')
    # the console shows the report's summary: the same rows, the same numbers
    lines = demo.summary_lines()
    md = (demo.report_html.parent / "report.md").read_text()
    for r in demo.summary.cases.to_dict("records"):
        shown = next(x for x in lines if x.strip().startswith(r["short"] + " "))
        row = next(x for x in md.splitlines() if x.startswith(f"| {r['short']} "))
        drift = shown.split("drift ", 1)[1].split(";")[0]
        assert drift in row
    assert any("tumbler compare" in x and "--no-recorded-velocity" in x for x in lines)
    for wall in ("smooth", "rough"):
        sim = read_track(demo.out_dir / "tracks" / f"simulation_{wall}.h5", "tracer0")
        assert sim.meta.source == "simulation" and sim.meta.wall_kind == wall
        assert len(sim.data) >= 2 and math.isfinite(sim.data["x"].iloc[-1])
    assert (demo.out_dir / "demo_summary.json").is_file()
