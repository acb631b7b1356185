"""tumbler study: binary-collision probe convergence and a reduced study (seconds)."""

import math

import numpy as np
import pytest

from sim.scene import parse_scene
from tumblerlab.app.cli import main
from tumblerlab.errors import TumblerError
from tumblerlab.app.pipelines.timestep_study import StudySettings, plan_study, run_study, study_scene_text
from sim.collision_probe import (predicted_overlap_ratio,
                                                 probe_binary_collision)

TINY_SCENE = """
seed = 3
title = "tiny study"
[tumbler]
radius_m = 0.012
fill_fraction = 0.3
rpm = 30.0
[wall]
kind = "rough"
particle_diameter_m = 0.003
[bed]
diameter_m = 0.003
[contact]
collision_time_s = 0.001
[time]
duration_s = 0.3
[settle]
max_duration_s = 0.1
[output]
diagnostics_interval_s = 0.01
[steady]
window_s = 0.1
[[tracer]]
diameter_m = 0.003
"""


def test_probe_at_default_step_matches_the_law():
    """dt = t_c/50: restitution within 0.05 %, contact time within 0.05 % (measured 3e-4, 1.6e-4)."""
    p = probe_binary_collision(1e-4, 0.87, 1e-4 / 50)
    assert abs(p.restitution_rel_error) < 5e-4
    assert abs(p.contact_time_rel_error) < 5e-4
    assert abs(p.energy_rel_error) < 1e-5


def test_probe_converges_at_second_order():
    """Halving dt divides the restitution and contact-time errors by 4 (3.5 to 4.5)."""
    coarse = probe_binary_collision(1e-4, 0.87, 1e-4 / 20)
    fine = probe_binary_collision(1e-4, 0.87, 1e-4 / 40)
    for name in ("restitution_rel_error", "contact_time_rel_error"):
        ratio = getattr(coarse, name) / getattr(fine, name)
        assert 3.5 < ratio < 4.5, (name, ratio)
    assert abs(fine.energy_rel_error) < abs(coarse.energy_rel_error)


def test_probe_peak_overlap_matches_closed_form():
    """The probe's peak overlap is the 2 % it aims at (closed form), within 1 %, for a
    stiff and a very soft contact alike (so the probe never trips the 10 % guard)."""
    for t_c in (1e-4, 0.1):
        p = probe_binary_collision(t_c, 0.87, t_c / 100, radius_m=1e-3)
        assert p.max_overlap_ratio == pytest.approx(0.02, rel=0.01)
    assert predicted_overlap_ratio(1e-4, 1.0, 1.0, 1.0) == pytest.approx(1e-4 / math.pi)


def test_plan_has_dt_ladder_and_stiffness_runs():
    scene = parse_scene(study_scene_text(), "<study>")
    cases = plan_study(scene, StudySettings())
    t_c = scene.contact.collision_time_s
    assert [round(c.t_c_s / c.dt_s) for c in cases if c.kind == "dt"] == [10, 20, 50, 100, 200]
    assert sorted(c.t_c_s / t_c for c in cases if c.kind == "t_c") == [0.5, 1.25]
    assert len(scene.tracers) == 16


def test_settings_refuse_a_step_beyond_the_limit():
    with pytest.raises(TumblerError, match="t_c/10"):
        StudySettings(dt_divisors=(5, 50)).validate()


def test_reduced_study_writes_table_plot_and_reuses_runs(tmp_path):
    scene = parse_scene(TINY_SCENE, "<tiny>")
    settings = StudySettings(dt_divisors=(10, 20), tc_factors=(0.5,), discard_s=0.1,
                             threads=1, progress=False)
    lines = []
    table = run_study(scene, tmp_path, settings, log=lines.append)
    for name in ("study_table.csv", "study.md", "study_error.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert list(table["case"]) == ["dt_tc10", "dt_tc20", "tc_x0.5"]
    rows = table.set_index("case")
    # the binary-collision errors shrink with dt
    assert rows.loc["dt_tc20", "restitution_error"] < rows.loc["dt_tc10", "restitution_error"]
    assert rows.loc["dt_tc20", "contact_time_s_error"] < rows.loc["dt_tc10",
                                                                  "contact_time_s_error"]
    # the finest run is the reference of the tumbler observables
    assert rows.loc["dt_tc20", "surface_angle_rad_error"] == 0.0
    unc = rows.loc["dt_tc20", "surface_angle_rad_reference_uncertainty"]
    assert 0 < unc < 0.1 and math.isfinite(unc)
    assert np.all(rows["wall_s"] > 0)
    assert np.all(rows["max_overlap_ratio"] < 0.1)
    # a second call reuses the finished runs
    again = run_study(scene, tmp_path, settings, log=lines.append)
    assert sum("reusing" in line for line in lines) == 3
    assert list(again["wall_s"]) == list(table["wall_s"])


def test_cli_example_and_missing_output(capsys):
    assert main(["study", "sim", "--example"]) == 0
    scene = parse_scene(capsys.readouterr().out, "<printed>")
    assert scene.wall.kind == "rough"
    assert main(["study", "sim"]) == 2
    assert "-o DIR" in capsys.readouterr().err
    assert main(["study"]) == 2
    err = capsys.readouterr().err.strip()
    assert "tumbler study sim" in err and "tumbler study tracking" in err and "\n" not in err


def test_run_error_estimate_reports_second_order_and_rate():
    from sim.collision_probe import run_error_estimate

    est = run_error_estimate(1e-4, 0.87, 2e-6, radius_m=1e-3, density_kg_m3=1308.0,
                             max_overlap_ratio=0.02, wall_s=4.0, steps=1000)
    assert est["dt_over_t_c"] == pytest.approx(0.02)
    assert 1.8 < est["observed_order"] < 2.2
    assert abs(est["probe"]["restitution_rel_error"]) < 5e-4
    assert est["steps_per_s"] == 250.0 and est["max_overlap_ratio"] == 0.02
    # at t_c/8 there is no 2 dt probe (2 dt > t_c/5 is beyond the engine's limit)
    assert "probe_2dt" not in run_error_estimate(1e-4, 0.87, 1.25e-5, radius_m=1e-3,
                                                 density_kg_m3=1308.0, max_overlap_ratio=0.0,
                                                 wall_s=1.0, steps=1)


def test_tumbler_sim_prints_its_error_estimate(tmp_path, capsys):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY_SCENE.replace("fill_fraction = 0.3", "fill_fraction = 0.1"))
    assert main(["sim", str(scene), "-o", str(tmp_path / "run.h5"), "--no-progress",
                 "--threads", "1"]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("error estimate")]
    assert line and "dt = t_c/50" in line[0] and "largest overlap" in line[0]
