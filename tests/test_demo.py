"""``tumbler demo`` on a quick setting: every stage, the report, the verdict logic.

The quick setting tracks the first 60 frames (2 s) of each sample recording and runs each
simulation for only 0.1 s of settling and 0.1 s of rotation with 5 % of the bed tagged
(each tagged bead costs its own HDF5 group to write and read), without QA figures, one job
at a time (the demo's two-process pool is checked on its own), so the cases hold too few
circulations for a verdict: what is checked is that every stage runs and reaches the
report, that the tracking error against the stored truth is what the samples allow, and
that the verdicts are set against what the samples were made to show. The whole demo's
numbers (circulations per recording, its verdicts) are in ``data_samples/README.md``.
"""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tumblerlab.trackfile import read_track
from tumblerlab.app.pipelines.demo import (EXPECTATIONS, DemoSettings, expected_lines,
                                           expected_verdicts, find_samples,
                                           read_expectations, run_demo, tracking_error)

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


def test_stage_pool_keeps_the_order_of_the_jobs():
    import pickle
    from types import SimpleNamespace

    from sim.scene import load_scene
    from tumblerlab.app.pipelines.demo import _map

    assert _map(abs, [-3, 1, -2], 2) == [3, 1, 2]           # two spawned processes
    assert _map(abs, [-3], 2) == [3]                        # one job: in this process
    assert DemoSettings(samples_dir=SAMPLES, jobs=3).workers() == 3
    # what a simulation job returns crosses the process boundary
    scene = load_scene(SAMPLES / "sim_smooth.toml")
    back = pickle.loads(pickle.dumps((scene, SimpleNamespace(results={"n_bed": 958},
                                                             time_s=3.0))))
    assert back[0] == scene and back[0].dt_s == pytest.approx(1e-3 / 30, rel=1e-12)


def test_job_queue_puts_the_longest_simulation_first_and_the_other_last():
    from tumblerlab.app.pipelines.demo import job_queue

    tracks = [{"kind": "track", "name": n} for n in ("rough", "smooth", "smooth2")]
    sims = [{"kind": "sim", "name": "smooth", "rotation_s": 14.0},
            {"kind": "sim", "name": "rough", "rotation_s": 10.5}]
    order = [(j["kind"], j["name"]) for j in job_queue(tracks, sims)]
    assert order == [("sim", "smooth"), ("track", "rough"), ("track", "smooth"),
                     ("sim", "rough"), ("track", "smooth2")]
    longer_rough = [dict(sims[0], rotation_s=9.0), sims[1]]
    assert job_queue(tracks, longer_rough)[0]["name"] == "rough"
    assert job_queue([], sims) == sims and job_queue(tracks, []) == tracks


def test_bundled_scenes_hold_three_time_blocks_per_wall():
    """Each scene rotates for three whole blocks of two median periods (dof 2): the
    median periods are those of the demo's 12 s runs (1.96 s smooth, 1.42 s rough), whose
    last complete circulation started 0.7-1.6 s before the end (data_samples/README.md)."""
    from compare.stats import BLOCK_PERIODS
    from tumblerlab.config import read_toml

    for wall, period_s in (("smooth", 1.96), ("rough", 1.42)):
        scene = read_toml(SAMPLES / f"sim_{wall}.toml", "scene file")[1]
        span_s = scene["time"]["duration_s"] - 1.6
        assert 3 <= span_s / (BLOCK_PERIODS * period_s) < 4, wall


class _Summary:
    def __init__(self, comparisons, cases=None):
        self.comparisons = comparisons
        self.cases = cases if cases is not None else pd.DataFrame(
            {"short": ["exp-smooth", "exp-rough", "sim-smooth", "sim-rough"],
             "source": ["experiment", "experiment", "simulation", "simulation"]})


def _expectations(rows):
    rows = [r if len(r) == 9 else (*r, math.nan, math.nan) for r in rows]
    return pd.DataFrame(rows, columns=["kind", "source", "quantity", "expected",
                                       "truth_difference", "decides_at", "why",
                                       "truth_ci_low", "truth_ci_high"])


def test_expected_verdicts_set_each_verdict_against_the_expectation():
    table = _expectations([
        ("experiment - simulation", "both", "drift_m", "agree", 0.0, "", "same scene"),
        ("smooth - rough", "simulation", "period_s", "differ", 0.6, "", "truth runs"),
        ("smooth - rough", "simulation", "drift_m", "cannot decide", -5e-4, "40 s", "runs"),
        ("smooth - rough", "experiment", "drift_m", "cannot decide", -5e-4, "900 circ", "r"),
        ("smooth - rough", "experiment", "period_s", "differ", 0.6, "", "truth"),
        # the truth resolves it (interval above 0), the demo's n has too little power
        ("smooth - rough", "simulation", "displacement_m", "cannot decide", 3e-3, "15 s",
         "runs", 2e-3, 4e-3)])
    rows = [("experiment - simulation", "exp-smooth", "sim-smooth", "drift_m", "agree", 1e-4),
            ("experiment - simulation", "exp-rough", "sim-rough", "drift_m",
             "sim-rough larger by 1.2 mm", -1.2e-3),
            ("smooth - rough", "sim-smooth", "sim-rough", "period_s",
             "sim-smooth larger by 0.3 s", 0.3),
            ("smooth - rough", "sim-smooth", "sim-rough", "drift_m", "no difference", -4e-4),
            ("smooth - rough", "exp-smooth", "exp-rough", "drift_m",
             "exp-smooth larger by 4 mm", 4e-3),
            ("smooth - rough", "exp-smooth", "exp-rough", "period_s", "exp-rough larger by "
             "0.2 s", -0.2),
            ("smooth - rough", "exp-smooth", "exp-rough", "displacement_m",
             "too few (n = 4 < 10)", math.nan),
            ("smooth - rough", "sim-smooth", "sim-rough", "displacement_m",
             "sim-smooth larger by 3 mm", 3e-3)]
    comp = pd.DataFrame(rows, columns=["kind", "short_a", "short_b", "quantity", "verdict",
                                       "difference"])
    got = expected_verdicts(_Summary(comp), table)
    assert list(got["outcome"]) == ["agree", "differ", "differ", "agree", "differ", "differ",
                                    "too few", "differ"]
    assert list(got["expected"]) == ["agree", "agree", "differ", "cannot decide",
                                     "cannot decide", "differ", "", "cannot decide"]
    # "cannot decide" is met by no difference, and by a difference of the truth's sign
    # only where the truth's interval excludes zero; "differ" only with the truth's sign
    assert list(got["as_expected"]) == ["yes", "no", "yes", "yes", "no", "no", "no verdict",
                                        "yes"]
    assert got["expected_words"][3] == "cannot decide at this n (decides at 40 s)"
    assert got["why"][2] == "truth runs"
    lines = expected_lines(got)
    assert any("drift" in x and "expected agree -> got agree: yes" in x for x in lines)
    assert any("expected cannot decide at this n (decides at 900 circ) -> got exp-smooth "
               "larger by 4 mm: no" in x for x in lines)
    assert lines[-1].strip() == ("as expected: 4 of 8; against it: 3; no verdict (too few): 1")
    assert EXPECTATIONS == {"agree": "agree", "differ": "differ", "cannot decide": "agree"}
    assert len(expected_verdicts(_Summary(pd.DataFrame()), table)) == 0


def test_bundled_expectations_cover_every_comparison_and_say_why(tmp_path):
    from tumblerlab.errors import TumblerError

    table = read_expectations(SAMPLES)
    keys = set(zip(table["kind"], table["source"], table["quantity"]))
    quantities = ("drift_m", "displacement_m", "period_s")
    assert keys == ({("experiment - simulation", "both", q) for q in quantities}
                    | {("smooth - rough", s, q) for s in ("experiment", "simulation")
                       for q in quantities})
    assert (table.loc[table["kind"] == "experiment - simulation", "expected"] == "agree").all()
    sr = table[table["kind"] == "smooth - rough"]
    assert sr["why"].str.len().min() > 20 and sr["truth_difference"].notna().all()
    undecided = sr[sr["expected"] == "cannot decide"]
    assert (undecided["decides_at"].str.len() > 0).all()
    table.loc[0, "expected"] = "maybe"
    table.to_csv(tmp_path / "expected_verdicts.csv", index=False)
    with pytest.raises(TumblerError, match="field 'expected' is 'maybe'"):
        read_expectations(tmp_path)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    settings = DemoSettings(samples_dir=find_samples(SAMPLES), sim_duration_s=0.1,
                            settle_max_s=0.1, threads=1, progress=False, max_frames=60, jobs=1,
                            bed_track_fraction=0.05, qa=False)
    return run_demo(out, settings, log=lambda *_: None)


def test_samples_hold_several_smooth_recordings():
    from tumblerlab.app.pipelines.demo import recordings

    recs = recordings(SAMPLES)
    assert recs == {"rough": "rough", "smooth": "smooth", "smooth2": "smooth",
                    "smooth3": "smooth"}
    # the smooth wall's recordings hold at least 20 true complete circulations together
    complete = sum(int((pd.read_csv(SAMPLES / f"truth_{n}_circulations.csv")["status"]
                        == "complete").sum()) for n, w in recs.items() if w == "smooth")
    assert complete >= 20


def test_demo_tracking_matches_truth(demo):
    tr = demo.tracking.set_index("recording")
    assert set(tr.index) == {"smooth", "smooth2", "smooth3", "rough"}
    for name, row in tr.iterrows():
        assert row["frames"] == 60 and row["found"] >= 0.9 * row["frames"], name
        # 1.6 mm pixels at the axis, a 3.3 px core: lateral errors about a pixel
        assert row["rms_x_mm"] < 3.0 and row["rms_y_mm"] < 3.0, name
        assert math.isfinite(row["rms_z_mm"])


def test_demo_writes_report_and_simulations(demo):
    assert demo.report_html.is_file()
    text = demo.report_html.read_text()
    for title in ("Scale-down of the demo simulations", "Tracking error against the stored truth",
                  "Verdicts against the truth"):
        assert title in text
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
    # every verdict of the summary is shown with what it should say (one draw)
    exp = demo.expected
    assert len(exp) == len(demo.summary.comparisons) > 0
    assert list(exp["verdict"]) == list(demo.summary.comparisons["verdict"])
    assert set(exp["kind"]) == {"experiment - simulation", "smooth - rough"}
    assert (exp["expected"] != "").all()                 # the table covers every comparison
    assert any("expected agree -> got" in x for x in lines)
    assert any(x.strip().startswith("as expected:") for x in lines)
    saved = json.loads((demo.out_dir / "demo_summary.json").read_text())
    assert len(saved["expected_verdicts"]) == len(exp)
    assert set(saved["timings_s"]) == {"tracking and simulation", "compare"}
    jobs = demo.jobs_s
    assert list(jobs["job"]) == ["sim smooth", "track rough", "track smooth", "track smooth2",
                                 "sim rough", "track smooth3"]     # job_queue's order, ties
    assert (jobs["wall_s"] > 0).all() and (jobs["cpu_s"] > 0).all()
    assert set(jobs["process"]) == {1}                          # jobs=1: in this process
    assert any(x.startswith("jobs, in the order they started: sim smooth") for x in lines)
    from tumblerlab.trackfile import list_tracks

    for wall in ("smooth", "rough"):
        beds = [n for n in list_tracks(demo.out_dir / "tracks" / f"simulation_{wall}.h5")
                if n.startswith("bed_")]
        assert 0.03 * 958 < len(beds) < 0.08 * 958           # bed_track_fraction = 0.05
        sim = read_track(demo.out_dir / "tracks" / f"simulation_{wall}.h5", "tracer0")
        assert sim.meta.source == "simulation" and sim.meta.wall_kind == wall
        assert len(sim.data) >= 2 and math.isfinite(sim.data["x"].iloc[-1])
