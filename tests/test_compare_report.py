"""Reports and the circulations/compare commands on synthetic cases."""

import base64
import re

import numpy as np
import pandas as pd
import pytest

from compare.kinematic import kinematic_metadata, kinematic_track
from compare.report import ReportOptions, build_report, markdown_table
from compare.tracks import load_circulations
from tumblerlab.app.cli import main


def write_cases(folder, n=8):
    """Four cases: experiment/simulation x smooth/rough; rough drifts 2 mm more."""
    rng = np.random.default_rng(0)
    paths = []
    for source in ("experiment", "simulation"):
        for wall, drift in (("smooth", 0.3e-3), ("rough", 2.3e-3)):
            meta = kinematic_metadata(source=source, wall_kind=wall)
            path = folder / f"{source}-{wall}.h5"
            for j in range(2):
                k = kinematic_track(n, meta=meta, start_x_m=(-1) ** j * 0.012,
                                    drift_m=rng.normal(drift, 0.5e-3, n + 1),
                                    curvature_m=rng.uniform(2e-3, 6e-3, n + 1),
                                    start_rho_m=rng.uniform(0.046, 0.055, n + 2))
                k.write(path, f"tracer{j}", mode="w" if j == 0 else "a")
            paths.append(path)
    return paths


def test_report_files_tables_and_verdicts(tmp_path):
    paths = write_cases(tmp_path)
    data = load_circulations(paths, segments_per_case=4, rng=0)
    res = build_report(data, tmp_path / "rep", ReportOptions(n_resamples=300))
    names = {p.name for p in res.files}
    assert {"report.html", "report.md", "circulations.csv", "statistics.csv",
            "comparisons.csv", "agreement.csv", "fold_check.csv", "tracks.csv",
            "fig_trajectories.png", "fig_drift_vs_x.png", "fig_drift_vs_depth.png",
            "fig_periods.png", "fig_drift_vs_conditions.png",               # roughness varies
            "fig_classification.png", "fig_definitions.png", "summary.csv",
            "summary_comparisons.csv"} <= names
    html = (tmp_path / "rep" / "report.html").read_text()
    # self-contained: every figure embedded, nothing linked
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(imgs) == 7 and all(base64.b64decode(i)[:4] == b"\x89PNG" for i in imgs)
    assert 'src="fig_' not in html
    for label in data.metadata:                          # the legend names every case
        assert label in html
    for short in ("exp-smooth", "exp-rough", "sim-smooth", "sim-rough"):
        assert short in html
    agreement = pd.read_csv(tmp_path / "rep" / "agreement.csv")
    assert len(agreement) == 2 * 3                      # 2 walls x 3 quantities
    assert set(agreement["kind"]) == {"experiment - simulation"}
    comp = pd.read_csv(tmp_path / "rep" / "comparisons.csv")
    sr = comp[(comp["kind"] == "smooth - rough") & (comp["quantity"] == "drift_m")]
    assert len(sr) == 2
    assert np.allclose(sr["difference"], -2e-3, atol=0.5e-3)
    assert all(v.startswith("differs") for v in sr["verdict"])
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Folding about the equator" in md
    # summary first, then definitions, caveats, details
    heads = [md.index(h) for h in ("## Summary", "## Definitions", "## Caveats", "## Details")]
    assert heads == sorted(heads)
    st = pd.read_csv(tmp_path / "rep" / "statistics.csv")
    assert set(st["binning"]) == {"all", "abs_x", "depth"}


def test_markdown_table_formats():
    text = markdown_table(pd.DataFrame({"a": [1, 2], "b": [0.123456, np.nan]}))
    assert text.splitlines()[2] == "| 1 | 0.123 |" and "–" in text


def test_cli_circulations_and_compare(tmp_path, capsys):
    paths = write_cases(tmp_path, n=5)
    csv = tmp_path / "circ.csv"
    assert main(["circulations", str(paths[0]), "-o", str(csv), "--samples",
                 str(tmp_path / "samples.csv")]) == 0
    samples = pd.read_csv(tmp_path / "samples.csv")
    assert set(samples["track"]) == {"tracer0", "tracer1"}
    assert 0.6 < samples["fixed_bed"].mean() < 0.9                 # most time in the bed
    assert set(samples["circulation"]) >= {-1, 0, 5}
    circ = pd.read_csv(csv)
    assert (circ["status"] == "complete").sum() == 10 and (circ["status"] == "partial").sum() == 2
    assert {"track", "case", "source", "wall_kind", "drift_m", "displacement_m",
            "start_depth_m", "start_wall_distance_m", "path_length_m"} <= set(circ.columns)
    out = tmp_path / "rep"
    assert main(["compare", *map(str, paths), "-o", str(out), "--resamples", "200",
                 "--abs-x-range-m", "0.0", "0.05"]) == 0
    assert (out / "report.html").exists()
    # a user's mistake is one line, exit status 2
    assert main(["compare", str(tmp_path / "nope.h5"), "-o", str(out)]) == 2
    assert main(["compare", str(paths[0]), "-o", str(out), "--x-bin-m", "0"]) == 2
    err = capsys.readouterr().err
    assert "nope.h5" in err and "Traceback" not in err


def test_reference_starts_table(tmp_path):
    # default kinematic starts: x = -3.0, -3.2, -3.4, -3.6 ... cm, 2 mm from the wall
    kinematic_track(6).write(tmp_path / "k.h5", "tracer0")
    data = load_circulations([tmp_path / "k.h5"])
    build_report(data, tmp_path / "rep", ReportOptions(n_resamples=200, segments_per_case=0))
    ref = pd.read_csv(tmp_path / "rep" / "reference.csv")
    assert set(ref["count"]) == {3}
    drift = ref[ref["quantity"] == "drift_m"]
    assert drift["mean"].iat[0] == pytest.approx(2e-3, abs=1e-9)
    assert "Reference starts" in (tmp_path / "rep" / "report.md").read_text()
    # one case: no condition varies, so no figure against conditions
    assert not (tmp_path / "rep" / "fig_drift_vs_conditions.png").exists()


@pytest.mark.parametrize("kind", ["partial", "none"])
def test_compare_without_a_complete_circulation_says_so(tmp_path, capsys, kind):
    """Tracks with only a partial circulation, or none (a tracer that never moves), in two
    cases that differ (smooth, rough): a report that says so under its warnings, a warning
    line per case, exit status 3, no traceback (was KeyError: 'binning')."""
    from tumblerlab.trackfile import write_track

    paths = []
    for wall in ("smooth", "rough"):
        meta = kinematic_metadata(source="experiment", wall_kind=wall)
        path = tmp_path / f"{wall}.h5"
        if kind == "partial":
            kinematic_track(0, meta=meta).write(path, "tracer")
        else:
            t = np.arange(200) * 0.02
            write_track(path, "tracer", dict(t=t, x=0 * t + 0.01, y=0 * t, z=0 * t - 0.05),
                        meta)
        paths.append(path)
    out = tmp_path / "rep"
    code = main(["compare", *map(str, paths), "-o", str(out), "--resamples", "200",
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 3 and "Traceback" not in err
    warned = [line for line in err.splitlines() if "no complete circulation" in line]
    assert len(warned) == 2 and all(line.startswith("warning: ") for line in warned)
    if kind == "partial":
        assert all("(only 1 partial)" in line for line in warned)
    md = (out / "report.md").read_text()
    assert md.count("no complete circulation was found") == 2
    assert "no complete circulation was found" in (out / "report.html").read_text()
    csv = tmp_path / "circ.csv"
    assert main(["circulations", *map(str, paths), "-o", str(csv), "--no-progress"]) == 3
    assert "no complete circulation" in capsys.readouterr().err
    # one case with circulations beside one without: circulations serves (0), compare not (3)
    kinematic_track(3, meta=kinematic_metadata(source="simulation")).write(
        tmp_path / "sim.h5", "tracer")
    assert main(["circulations", str(paths[0]), str(tmp_path / "sim.h5"), "-o", str(csv),
                 "--no-progress"]) == 0
    capsys.readouterr()
