"""The report's summary: its place, the minimum count, one draw shared with the console,
conditions in words, and the kind of interval."""

import re

import numpy as np
import pandas as pd
import pytest

from compare.kinematic import kinematic_metadata, kinematic_track
from compare.report import ReportOptions, build_report
from compare.summary import (condition_differences, difference_interval, mean_interval,
                             short_labels)
from compare.tracks import CASE_FIELDS, load_circulations

from test_compare_report import write_cases


def _strip(html):
    return re.sub(r"<[^>]+>", " ", html)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("summary")
    paths = write_cases(folder, n=6)                      # 12 complete circulations a case
    # a fifth case with only 2 complete circulations, and bigger beads (a scale-down)
    meta = kinematic_metadata(source="simulation", wall_kind="rough")
    meta.bed_particle_diameter_m = 8e-3
    meta.tracer_diameter_m = 12e-3
    few = folder / "few.h5"
    kinematic_track(2, meta=meta, drift_m=5e-3).write(few, "tracer0")
    data = load_circulations(paths + [few], segments_per_case=2, rng=0)
    res = build_report(data, folder / "rep", ReportOptions(n_resamples=500))
    return data, res, folder / "rep"


def test_summary_table_comes_first(report):
    _, res, rep = report
    html = (rep / "report.html").read_text()
    order = [html.index(f'id="{k}"') for k in ("summary", "definitions", "caveats", "details")]
    assert order == sorted(order)
    first_table = html.index("<table")
    assert order[0] < first_table < order[1]          # the summary's table before definitions
    head = _strip(html[order[0]:order[1]])
    for column in ("case", "n", "drift (mm)", "displacement (mm)", "period (s)"):
        assert column in head
    assert "smooth against rough" in head and "experiment against simulation" in head
    assert "is not a validation" in _strip(html[order[2]:order[3]])   # caveats at the top


def test_too_few_below_the_minimum(report):
    _, res, rep = report
    cases = res.summary.cases.set_index("short")
    few = [s for s, n in cases["n"].items() if n == 2]
    assert len(few) == 1
    row = cases.loc[few[0]]
    assert np.isnan(row["drift_m_low"]) and row["drift_m_method"] == "too few (n = 2 < 10)"
    md = (rep / "report.md").read_text()
    summary = md[md.index("## Summary"):md.index("## Definitions")]
    line = next(x for x in summary.splitlines() if x.startswith(f"| {few[0]} "))
    assert "too few (n = 2 < 10)" in line and "[" not in line
    comp = res.summary.comparisons
    with_few = comp[(comp["short_b"] == few[0]) | (comp["short_a"] == few[0])]
    assert len(with_few) and all(v.startswith("too few") for v in with_few["verdict"])
    assert with_few["low"].isna().all()
    # cases with 12 circulations over about 6 periods (2 tracers of one file) hold 2 whole
    # blocks of 2 periods: a block-bootstrap interval with 1 degree of freedom
    full = cases[cases["n"] >= 10]
    assert (full["drift_m_method"] == "block bootstrap").all()
    assert full["drift_m_low"].notna().all() and (full["drift_m_dof"] >= 1).all()
    assert (full["runs"] == 1).all() and (full["blocks"] >= 2).all()


def test_console_and_report_show_the_same_interval(report):
    _, res, rep = report
    lines = res.summary.console_lines()
    md = (rep / "report.md").read_text()
    for r in res.summary.cases.to_dict("records"):
        if r["n"] < 10:
            continue
        text = f"{1e3 * r['drift_m']:+.2f} [{1e3 * r['drift_m_low']:+.2f}, " \
               f"{1e3 * r['drift_m_high']:+.2f}]"
        assert any(r["short"] in x and text in x for x in lines)
        assert any(x.startswith(f"| {r['short']} ") and text in x for x in md.splitlines())


def test_conditions_in_words_not_field_names(report):
    data, res, rep = report
    html = _strip((rep / "report.html").read_text())
    md = (rep / "report.md").read_text()
    for name in CASE_FIELDS[2:] + ("bed_particle_density_kg_m3", "tracer_density_kg_m3"):
        assert name not in html and name not in md.split("## Details")[0]
    conds = set(res.summary.comparisons["conditions"])
    assert "bed bead diameter: 2.0 mm vs 8.0 mm; tracer diameter: 3.0 mm vs 12.0 mm" in conds


def test_short_labels_and_differences():
    a = kinematic_metadata(source="experiment", wall_kind="rough")
    b = kinematic_metadata(source="simulation", wall_kind="rough")
    c = kinematic_metadata(source="simulation", wall_kind="rough")
    c.wall_particle_diameter_m = 6e-3
    assert short_labels({"A": a, "B": b, "C": c}) == {"A": "exp-rough", "B": "sim-rough-2mm",
                                                     "C": "sim-rough-6mm"}
    tracer = kinematic_metadata(source="simulation", wall_kind="smooth")
    beds = kinematic_metadata(source="simulation", wall_kind="smooth")
    beds.tracer_diameter_m = beds.bed_particle_diameter_m * 1.04
    assert short_labels({"T": tracer, "B": beds}) == {"T": "sim-smooth-tracer3mm",
                                                     "B": "sim-smooth-beds"}
    assert short_labels({"T": tracer, "U": tracer}) == {"T": "sim-smooth-1", "U": "sim-smooth-2"}
    c.omega_rad_s = b.omega_rad_s * 2
    assert condition_differences(b, c) == ["wall bead diameter: 2.0 mm vs 6.0 mm",
                                           "rotation rate: 15 rpm vs 30 rpm"]
    # tagged bed particles of a polydisperse bed (0.95-1.05 d) are bed-sized, whatever
    # the first one's own diameter: no "tracer diameter" difference between two such cases
    beds2 = kinematic_metadata(source="experiment", wall_kind="smooth")
    beds2.tracer_diameter_m = beds2.bed_particle_diameter_m * 0.97
    assert condition_differences(beds, beds2) == []
    assert condition_differences(tracer, beds2) == [
        f"tracer diameter: {tracer.tracer_diameter_m * 1e3:.1f} mm vs "
        f"{beds2.bed_particle_diameter_m * 1e3:.1f} mm"]


def test_interval_covers_and_states_its_blocks():
    """Independent values (no start times): each its own block, t with n - 1 degrees of
    freedom, covering a normal mean about 95 % of the time; a difference and "too few".

    (Before the block statistic the summary used t below 30 values and BCa from 30 on.)"""
    rng = np.random.default_rng(3)
    for n in (12, 30):
        hits = 0
        for i in range(200):
            r = mean_interval(rng.normal(1.0, 2.0, n), n_resamples=500, seed=i)
            assert r["method"] == "block bootstrap" and r["blocks"] == n and r["dof"] == n - 1
            hits += r["low"] <= 1.0 <= r["high"]
        assert 0.88 <= hits / 200 <= 0.99
    d = difference_interval(rng.normal(1, 1, 40), rng.normal(0, 1, 40), seed=1)
    assert d["method"] == "block bootstrap" and d["low"] > 0 and d["p"] < 0.01
    assert d["dof"] == pytest.approx(78, abs=4)
    assert difference_interval([1.0, 2.0], rng.normal(0, 1, 40))["method"] == \
        "too few (n = 2 < 10)"
