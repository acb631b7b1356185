"""The validation pipeline (tumblerlab.app.pipelines.validation): the paper's own numbers,
the scenes, the manifest (side by side, live writers, resume, skip finished) and the
plumbing of a run-and-analyse on tiny scenes. Only what does not depend on the chaotic
realisation of a run is asserted here; the statistics are tested on synthetic inputs in
tests/test_compare_paper_analyses.py."""

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest

from tumblerlab.app.pipelines import validation as vp
from tumblerlab.errors import TumblerError

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "bench" / "validation_scenes"
SMOKE = [("smooth", SCENES / "smoke_smooth.toml"), ("rough6", SCENES / "smoke_rough6.toml")]


def test_paper_consistency_from_its_own_formulas():
    c = vp.paper_consistency()
    m = 1308.0 * math.pi / 6 * 0.002 ** 3                  # one 2 mm bead [kg]
    gamma = math.log(0.87) / 1e-4
    assert c["gamma_n_1_s"] == pytest.approx(gamma)
    assert c["k_n_pair_2mm_n_m"] == pytest.approx(m / 2 * ((math.pi / 1e-4) ** 2 + gamma ** 2))
    assert c["k_n_wall_2mm_n_m"] == pytest.approx(2 * c["k_n_pair_2mm_n_m"])
    assert 2600 < c["k_n_pair_2mm_n_m"] < 2800               # not the quoted 7.32e4 N/m
    # the quoted k_n and 2 gamma m_eff belong to a pair of 6 mm beads
    assert c["pair_diameter_matching_quoted_k_n_m"] == pytest.approx(6e-3, rel=0.01)
    assert c["damping_2_gamma_meff_at_that_diameter_kg_s"] == pytest.approx(0.206, rel=0.01)


def test_every_scale_has_a_smooth_and_rough_scenes_and_the_pilot_keeps_the_paper():
    from sim.scene import load_scene

    scales = {}
    for path in SCENES.glob("*.toml"):
        scale, case = path.stem.split("_", 1)
        scales.setdefault(scale, {})[case] = load_scene(path)
    assert {"smoke", "pilot", "mid", "exp"} <= set(scales)
    # the 2 mm scenes are one set, bench/paper_runs/ (issue 21), which the script's 2 mm
    # scales name: every bed tracked, >= 10 s after a 3 s spin-up
    assert "full" not in scales
    script = (ROOT / "bench" / "validate_paper.py").read_text()
    paper = sorted((ROOT / "bench" / "paper_runs").glob("*.toml"))
    assert len(paper) == 6
    for path in paper:
        sc = load_scene(path)
        assert f'"{path.name}"' in script, path
        assert sc.bed.diameter_m == 0.002 and sc.output.bed_track_fraction == 1.0, path
        assert sc.time.duration_s >= 13.0, path
    for scale, cases in scales.items():
        assert cases["smooth"].wall.kind == "smooth", scale
        assert {sc.wall.kind for c, sc in cases.items() if c != "smooth"} == {"rough"}, scale
    for sc in scales["pilot"].values():   # the pilot keeps the paper's physical parameters
        assert sc.contact.collision_time_s == 1e-4 and sc.dt_s == pytest.approx(2e-6)
        assert (sc.contact.restitution, sc.contact.mu_particle, sc.contact.mu_wall) == \
            (0.87, 0.7, 0.7)
        assert sc.tumbler.radius_m == 0.07 and sc.tumbler.fill_fraction == 0.3
        assert sc.output.bed_track_fraction == 1.0


def test_settings_are_built_from_the_circulation_options():
    from compare import CirculationOptions

    s = vp.ValidationSettings(abs_x_range_m=(0.0, 0.02), wall_layers=3.0)
    assert isinstance(s.circulations, CirculationOptions)
    assert s.circulations.bed_tolerance_fraction == 0.5
    assert not s.circulations.use_recorded_velocity
    sel = s.near_wall(0.004, tracer_diameter_m=0.006)
    assert sel.abs_x_range_m == (0.0, 0.02) and sel.wall_distance_range_m == (0.0, 0.012)
    assert sel.tracer_extra_radius_m == pytest.approx(0.001)


def test_cases_run_side_by_side_keep_each_others_manifest_entries(tmp_path):
    """Two processes, one case each, into one folder: each save changes its own entry."""
    first = {"scale": "mid", "cases": {"smooth": {"sessions": [{"status": "finished"}]}}}
    vp.save_manifest(tmp_path, first, "smooth")
    # the other process loaded the manifest before "smooth" was saved
    second = {"scale": "mid", "cases": {"rough2": {"sessions": [{"status": "interrupted"}]}}}
    vp.save_manifest(tmp_path, second, "rough2")
    disk = json.loads((tmp_path / "manifest.json").read_text())
    assert set(disk["cases"]) == {"smooth", "rough2"} and disk["scale"] == "mid"
    assert not list(tmp_path.glob("*.tmp"))


def test_analysis_refuses_a_case_still_being_written(tmp_path):
    """An analysis never reads a track file that a live run is writing; a stale record
    (a run killed outright) does not block it."""
    host = socket.gethostname()
    (tmp_path / "rough2.h5").write_bytes(b"")
    live = {"sessions": [{"status": "finished"}],
            "running": {"pid": os.getpid(), "host": host}}
    vp.save_manifest(tmp_path, {"scale": "mid", "cases": {"rough2": live}})
    with pytest.raises(TumblerError, match=r"rough2\.h5 still being written by process"):
        vp.finished_runs(tmp_path, ["smooth", "rough2"])
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    assert not vp.writer_alive({"running": {"pid": int(gone.stdout), "host": host}})
    assert not vp.writer_alive({"running": {"pid": os.getpid(), "host": host + "-other"}})
    assert not vp.writer_alive({})
    stale = dict(live, running={"pid": int(gone.stdout), "host": host})
    vp.save_manifest(tmp_path, {"scale": "mid", "cases": {"rough2": stale}})
    assert vp.finished_runs(tmp_path, ["smooth", "rough2"]) == {"rough2": tmp_path / "rough2.h5"}
    with pytest.raises(TumblerError, match="needs the smooth case"):
        vp.analyse(tmp_path, {"rough2": tmp_path / "rough2.h5"}, figures=False)


def test_an_interrupted_case_resumes_and_a_finished_one_is_skipped(tmp_path, monkeypatch):
    """run_cases' bookkeeping with a stand-in for the engine: an interruption is recorded
    and raised, the next call resumes from the checkpoint, the one after runs nothing."""
    import sim.tumbler
    from sim.checkpoint import checkpoint_path

    calls = []

    def fake_run_scene(scene, h5, *, threads, resume, progress):
        calls.append((Path(h5).name, resume, scene.time.duration_s))
        status = "interrupted" if len(calls) == 1 else "finished"
        Path(h5).write_bytes(b"")
        (checkpoint_path(h5).touch() if status == "interrupted"
         else checkpoint_path(h5).unlink(missing_ok=True))
        return SimpleNamespace(status=status)

    monkeypatch.setattr(sim.tumbler, "run_scene", fake_run_scene)
    with pytest.raises(vp.CaseInterrupted, match="smooth: interrupted"):
        vp.run_cases(SMOKE, tmp_path, scale="smoke", duration_s=0.5, progress=False)
    man = vp.load_manifest(tmp_path)
    assert [s["status"] for s in man["cases"]["smooth"]["sessions"]] == ["interrupted"]
    assert "running" not in man["cases"]["smooth"] and "rough6" not in man["cases"]
    vp.run_cases(SMOKE, tmp_path, scale="smoke", duration_s=0.5, progress=False,
                 scene_root=ROOT)
    assert calls == [("smooth.h5", False, 0.5), ("smooth.h5", True, 0.5),
                     ("rough6.h5", False, 0.5)]
    man = vp.load_manifest(tmp_path)
    assert [s["status"] for s in man["cases"]["smooth"]["sessions"]] == \
        ["interrupted", "finished"]
    assert man["cases"]["rough6"]["scene"] == "bench/validation_scenes/smoke_rough6.toml"
    vp.run_cases(SMOKE, tmp_path, scale="smoke", duration_s=0.5, progress=False)
    assert len(calls) == 3                                   # both finished: nothing runs
    vp.run_cases(SMOKE, tmp_path, scale="smoke", duration_s=0.8, progress=False,
                 only=["rough6"])
    assert calls[-1] == ("rough6.h5", False, 0.8)            # longer than recorded: runs
    assert set(vp.finished_runs(tmp_path, ["smooth", "rough6"])) == {"smooth", "rough6"}


def _tiny_scenes(folder):
    """The smoke scenes with a tenth of the beds tracked and a shorter settling (the
    analysis reads every track several times: fewer tracks keep the test in seconds)."""
    cases = []
    for name, path in SMOKE:
        text = path.read_text()
        for old, new in (("bed_track_fraction = 1.0", "bed_track_fraction = 0.1"),
                         ("max_duration_s = 0.4", "max_duration_s = 0.2")):
            assert old in text
            text = text.replace(old, new)
        (folder / path.name).write_text(text)
        cases.append((name, folder / path.name))
    return cases


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """Both smoke scenes run for 0.2 s of rotation and analysed from t = 0."""
    out = tmp_path_factory.mktemp("smoke")
    vp.run_cases(_tiny_scenes(out), out, scale="smoke", duration_s=0.2, progress=False)
    runs = vp.finished_runs(out, ["smooth", "rough6"])
    settings = vp.ValidationSettings(spin_up_s=0.0, abs_x_range_m=(0.0, 0.02), wall_layers=3.0,
                                     n_resamples=200)
    tables = vp.analyse(out, runs, settings, progress=False)
    return out, runs, settings, tables


def test_smoke_run_writes_every_table_and_figure(smoke):
    out, runs, _, tables = smoke
    for table in ("runs", "near_wall", "differences", "by_start_x", "by_start_depth",
                  "fold_check", "surface_profile", "angle_of_repose", "bed_slip",
                  "single_tracer", "paper_consistency", "mean_trajectories",
                  "mean_trajectory_differences", "layer_topography", "layer_thickness"):
        assert (out / "tables" / f"{table}.csv").exists(), table
    for fig in ("drift_displacement_vs_x", "surface_profile", "mean_trajectories",
                "layer_topography"):
        assert (out / "figures" / f"{fig}.png").exists(), fig
    summary = (out / "summary.md").read_text()
    assert "Smooth minus rough" in summary and "k_n_pair_2mm_n_m" in summary
    assert "block-bootstrap" in summary
    # the per-circulation table a later session restates intervals from, compressed
    circ = pd.read_csv(out / "tables" / "circulations.csv.gz")
    assert list(circ.columns) == list(vp.CIRCULATION_TABLE_COLUMNS)
    assert set(circ["case"]) <= {"smooth", "rough6"}      # 0.2 s: few or no circulations
    assert circ["start_time_s"].notna().all() and set(circ["run"]) <= {"smooth.h5",
                                                                       "rough6.h5"}
    r = tables["runs"].set_index("case")
    assert list(r.index) == ["smooth", "rough6"]
    # a tenth of the beds tracked, and the tracer
    assert (r["n_bed"] > 100).all() and (r["tracks"] == (r["n_bed"] * 0.1).round() + 1).all()
    assert r["duration_s"].to_numpy() == pytest.approx([0.2, 0.2], abs=0.03)
    assert (r["wall_s"] > 0).all() and r.loc["rough6", "n_wall_particles"] > 0
    assert set(tables["angle_of_repose"]["case"]) == {"smooth", "rough6"}
    assert list(tables["bed_slip"]["case"].unique()) == ["smooth", "rough6"]
    nw = tables["near_wall"]
    assert len(nw) == 2 * 4 and set(nw["starts"]) == {"near wall, abs(x) ~ 0.03 m",
                                                      "all (steady flow)"}
    man = vp.load_manifest(out)
    for entry in man["cases"].values():
        assert [s["status"] for s in entry["sessions"]] == ["finished"]
        assert entry["wall_s_total"] > 0 and "running" not in entry


def test_runs_made_elsewhere_are_analysed_under_their_names_over_one_window(smoke, tmp_path):
    out, runs, settings, tables = smoke
    with pytest.raises(TumblerError, match="same file"):   # one file under two names
        vp.analyse(tmp_path, {"smooth": runs["smooth"], "again": runs["smooth"]}, settings)
    from dataclasses import replace

    cut = vp.analyse(tmp_path, {"smooth": runs["smooth"], "rough": runs["rough6"]},
                     replace(settings, window_end_s=0.1), figures=False, progress=False)
    r = cut["runs"]
    assert list(r["case"]) == ["smooth", "rough"] and (r["window_end_s"] == 0.1).all()
    assert (r["complete_circulations_steady"].to_numpy()
            <= tables["runs"]["complete_circulations_steady"].to_numpy()).all()
    assert not (tmp_path / "figures").exists()


def test_the_angles_alone_are_the_analysis_numbers(smoke):
    _, runs, settings, tables = smoke
    angles, diffs = vp.angle_table(runs, settings.spin_up_s, n_resamples=200)
    got, want = angles.set_index("run"), tables["angle_of_repose"].set_index("case")
    for col in ("angle_com_deg", "angle_fit_deg", "blocks", "snapshots"):
        assert got.loc["rough6", col] == pytest.approx(want.loc["rough6", col], nan_ok=True)
    com = diffs.set_index("measure").loc["com"]
    assert (com["a"], com["b"]) == ("rough6", "smooth")
    assert com["difference"] == pytest.approx(
        want.loc["rough6", "angle_com_deg"] - want.loc["smooth", "angle_com_deg"], abs=1e-9)


def test_the_script_says_what_is_wrong_in_one_line(tmp_path):
    script = ROOT / "bench" / "validate_paper.py"
    for args, message in ((["--runs", str(tmp_path / "a.h5")], "NAME=RUN.h5"),
                          (["--runs", f"smooth={tmp_path / 'none.h5'}"], "no such file"),
                          (["--angles-only"], "--angles-only needs --runs")):
        got = subprocess.run([sys.executable, str(script), "-o", str(tmp_path), *args],
                             capture_output=True, text=True)
        assert got.returncode == 2 and message in got.stderr, (args, got.stderr)
    got = subprocess.run([sys.executable, str(script), "--smoke", "-o", str(tmp_path),
                          "--analyse", "--no-progress"], capture_output=True, text=True)
    assert got.returncode == 2 and "needs the smooth case" in got.stderr
    assert got.stderr.count("\n") == 1


def test_decidable_by_n_is_the_normal_theory_of_independent_circulations():
    """Large N: half-width 1.96 s / sqrt(N / f) and detectable difference (1.96 + 0.84)
    se (the normal-theory 80 % power); small N: wider (Student's t), none below 2."""
    t = vp.decidable_by_n(6e-3, 5e-3, 1.0, 1.75, n_values=(1, 5, 100_000))
    big = t.iloc[2]
    assert big["half_width_a_m"] == pytest.approx(1.96 * 6e-3 / math.sqrt(1e5), rel=1e-3)
    assert big["half_width_b_m"] == pytest.approx(1.96 * 5e-3 / math.sqrt(1e5 / 1.75),
                                                  rel=1e-3)
    se = math.sqrt(36e-6 / 1e5 + 25e-6 * 1.75 / 1e5)
    assert big["min_detectable_difference_m"] == pytest.approx(2.8016 * se, rel=2e-3)
    assert t.iloc[1]["half_width_a_m"] > 2.776 * 6e-3 / math.sqrt(5) * 0.999   # t(4)
    assert math.isnan(t.iloc[0]["min_detectable_difference_m"])


def test_whole_blocks_of_a_window():
    assert vp.whole_blocks(1.5, 10.0, 2.5) == 1          # 6 s of starts, blocks of 5 s
    assert vp.whole_blocks(1.5, 60.0, 2.0) == 14
    assert vp.whole_blocks(1.0, 6.0, 3.1) == 0
