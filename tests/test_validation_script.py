"""Plumbing of bench/validate_paper.py on its tiny smoke scenes (seconds, not physics)."""

import json
import math
import shutil

import pandas as pd
import pytest


def test_paper_consistency_from_its_own_formulas(vp):
    c = vp.paper_consistency()
    m = 1308.0 * math.pi / 6 * 0.002 ** 3                  # one 2 mm bead [kg]
    gamma = math.log(0.87) / 1e-4
    assert c["gamma_n_1_s"] == pytest.approx(gamma)
    assert c["k_n_pair_2mm_n_m"] == pytest.approx(m / 2 * ((math.pi / 1e-4) ** 2 + gamma ** 2))
    assert 2600 < c["k_n_pair_2mm_n_m"] < 2800               # not the quoted 7.32e4 N/m
    # the quoted k_n and 2 gamma m_eff belong to a pair of 6 mm beads
    assert c["pair_diameter_matching_quoted_k_n_m"] == pytest.approx(6e-3, rel=0.01)
    assert c["damping_2_gamma_meff_at_that_diameter_kg_s"] == pytest.approx(0.206, rel=0.01)


def test_every_scale_has_valid_scenes(vp):
    from sim.scene import load_scene

    for scale, cases in vp.SCALES.items():
        walls = []
        for name, scene_file in cases:
            sc = load_scene(vp.SCENES / scene_file)
            walls.append(sc.wall.kind)
        assert walls[0] == "smooth" and set(walls[1:]) == {"rough"}, scale
    pilot = [load_scene(vp.SCENES / f) for _, f in vp.SCALES["pilot"]]
    for sc in pilot:   # the pilot keeps the paper's physical parameters
        assert sc.contact.collision_time_s == 1e-4 and sc.dt_s == pytest.approx(2e-6)
        assert (sc.contact.restitution, sc.contact.mu_particle, sc.contact.mu_wall) == \
            (0.87, 0.7, 0.7)
        assert sc.tumbler.radius_m == 0.07 and sc.tumbler.fill_fraction == 0.3
        assert sc.output.bed_track_fraction == 1.0


def test_smoke_runs_analyses_and_skips_finished_cases(vp, tmp_path):
    out = tmp_path / "smoke"
    assert vp.main(["--smoke", "-o", str(out), "--duration", "1.0", "--no-progress"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["cases"]) == {"smooth", "rough6"}
    for entry in manifest["cases"].values():
        assert [s["status"] for s in entry["sessions"]] == ["finished"]
        assert entry["wall_s_total"] > 0 and "running" not in entry
    for table in ("runs", "near_wall", "differences", "by_start_x", "by_start_depth",
                  "surface_profile",
                  "angle_of_repose", "bed_slip", "single_tracer", "paper_consistency",
                  "mean_trajectories", "mean_trajectory_differences", "layer_topography",
                  "layer_thickness"):
        assert (out / "tables" / f"{table}.csv").exists(), table
    mt = pd.read_csv(out / "tables" / "mean_trajectories.csv")
    assert set(mt["case"]) == {"smooth", "rough6"} and (mt["cells_measured"] > 0).all()
    assert (out / "figures" / "mean_trajectories.png").exists()
    assert (out / "figures" / "layer_topography.png").exists()
    runs = pd.read_csv(out / "tables" / "runs.csv")
    assert list(runs["case"]) == ["smooth", "rough6"]
    assert (runs["n_bed"] > 100).all() and (runs["tracks"] == runs["n_bed"] + 1).all()
    angles = pd.read_csv(out / "tables" / "angle_of_repose.csv")
    assert angles["angle_com_deg"].between(10, 60).all()      # the bed rises on +y
    summary = (out / "summary.md").read_text()
    assert "Smooth minus rough" in summary and "k_n_pair_2mm_n_m" in summary
    assert (out / "figures" / "surface_profile.png").stat().st_size < 200_000
    # a second call finds both cases finished: no new session, only the analysis again
    assert vp.main(["--smoke", "-o", str(out), "--duration", "1.0", "--no-progress",
                    "--no-figures"]) == 0
    again = json.loads((out / "manifest.json").read_text())
    assert all(len(e["sessions"]) == 1 for e in again["cases"].values())
    # runs made elsewhere are analysed by name, with the same numbers
    other = tmp_path / "elsewhere"
    assert vp.main(["--smoke", "-o", str(other), "--no-progress", "--no-figures", "--runs",
                    f"smooth={out / 'smooth.h5'}", f"rough={out / 'rough6.h5'}"]) == 0
    theirs = pd.read_csv(other / "tables" / "runs.csv")
    assert list(theirs["case"]) == ["smooth", "rough"]
    assert list(theirs["complete_circulations_steady"]) == \
        list(runs["complete_circulations_steady"])
    # a common window: circulations must end by --window-end-s; more cases than the
    # figures' first four colours (e.g. a friction or seed series) are drawn too
    short = tmp_path / "short"
    series = [f"smooth={out / 'smooth.h5'}", f"rough={out / 'rough6.h5'}"]
    for name, f in (("smooth_b", "smooth.h5"), ("rough_b", "rough6.h5"),
                    ("rough_c", "rough6.h5")):
        shutil.copy(out / f, tmp_path / f"{name}.h5")
        series.append(f"{name}={tmp_path / f'{name}.h5'}")
    with pytest.raises(SystemExit, match="same file"):   # one file under two names
        vp.main(["--smoke", "-o", str(short), "--no-progress", "--no-figures", "--runs",
                 series[0], f"again={out / 'smooth.h5'}"])
    assert vp.main(["--smoke", "-o", str(short), "--no-progress", "--window-end-s", "0.8",
                    "--runs", *series]) == 0
    cut = pd.read_csv(short / "tables" / "runs.csv")
    assert (cut["window_end_s"] == 0.8).all() and (runs["window_end_s"] == 1.0).all()
    assert list(cut["case"]) == ["smooth", "rough", "smooth_b", "rough_b", "rough_c"]
    assert (short / "figures" / "mean_trajectories.png").exists()
    # the angles alone (e.g. one wall at two time steps): the analysis's numbers
    only = tmp_path / "angles"
    assert vp.main(["--smoke", "-o", str(only), "--angles-only", "--runs",
                    f"smooth={out / 'smooth.h5'}", f"rough6={out / 'rough6.h5'}"]) == 0
    got = pd.read_csv(only / "tables" / "angles.csv").set_index("run")
    want = angles.set_index("case")
    for col in ("angle_com_deg", "angle_fit_deg"):
        assert got.loc["rough6", col] == pytest.approx(want.loc["rough6", col], abs=1e-3)
    diff = pd.read_csv(only / "tables" / "angle_differences.csv").set_index("measure")
    assert diff.loc["com", "difference"] == pytest.approx(
        want.loc["rough6", "angle_com_deg"] - want.loc["smooth", "angle_com_deg"], abs=2e-3)
    assert "Each run minus the first" in (only / "angles.md").read_text()
    with pytest.raises(SystemExit):
        vp.main(["--smoke", "-o", str(only), "--angles-only"])
    got, full = cut.set_index("case")["complete_circulations_steady"], \
        runs.set_index("case")["complete_circulations_steady"].rename({"rough6": "rough"})
    assert got["smooth_b"] == got["smooth"] and got["rough_b"] == got["rough_c"] == got["rough"]
    assert (got[full.index] <= full).all() and got[full.index].sum() < full.sum()
    with pytest.raises(SystemExit):
        vp.main(["-o", str(other), "--runs", str(out / "smooth.h5")])   # no NAME=


def _synthetic_tracer_circulations(seed=3, n_tracers=24, per_tracer=40, rho=0.5):
    """Circulations of 24 tracers per wall with known drift means, s.d. and serial rho."""
    import numpy as np

    rng = np.random.default_rng(seed)
    rows = []
    for wall, mean in (("smooth", -0.002), ("rough4", 0.002)):
        for k in range(n_tracers):
            e = rng.normal(0, 0.005)
            for i in range(per_tracer):   # AR(1) drifts: rho with the previous circulation
                e = rho * e + math.sqrt(1 - rho ** 2) * rng.normal(0, 0.005)
                rows.append({"wall": wall, "track": f"tracer{k:02d}", "drift_m": mean + e,
                             "displacement_m": abs(e), "period_s": 4.0,
                             "start_time_s": 4.0 * i,
                             "start_abs_x_m": 0.03 if i % 2 == 0 else 0.01,
                             "start_wall_distance_m": 0.0065 if i % 4 == 0 else 0.02})
        for i in range(50):            # beds: another population, not used for tracers
            rows.append({"wall": wall, "track": f"bed_{i:07d}", "drift_m": 1.0,
                         "displacement_m": 1.0, "period_s": 1.0, "start_time_s": 0.0,
                         "start_abs_x_m": 0.03, "start_wall_distance_m": 0.004})
    return pd.DataFrame(rows)


def test_serial_correlation_recovers_an_ar1_rho(vp):
    circ = _synthetic_tracer_circulations(rho=0.5)
    sc = vp.serial_correlation(circ[vp._is_tracer(circ) & (circ["wall"] == "smooth")])
    assert sc["pairs"] == 24 * 39
    assert sc["rho"] == pytest.approx(0.5, abs=0.08)
    assert sc["inflation"] == pytest.approx((1 + sc["rho"]) / (1 - sc["rho"]))
    other = _synthetic_tracer_circulations(rho=0.0)
    independent = vp.serial_correlation(other[vp._is_tracer(other) & (other["wall"] == "smooth")])
    assert abs(independent["rho"]) < 0.1


def test_tracer_experiment_separates_tracers_and_counts_tracking_time(vp, tmp_path):
    import numpy as np

    circ = _synthetic_tracer_circulations(rho=0.5)
    t = vp.tracer_experiment(circ, ["smooth", "rough4"], vp.Selection(), np.random.default_rng(1),
                             n_resamples=200, d_bed_m=0.004, d_tracer_m=0.006)
    s = t["tracer_samples"]
    drift = s[(s["particles"] == "tracers") & (s["quantity"] == "drift_m")].set_index("case")
    assert drift.loc["smooth", "count"] == 24 * 20          # only starts at |x| ~ 3 cm
    assert drift.loc["smooth", "mean"] == pytest.approx(-0.002, abs=0.001)
    assert drift.loc["rough4", "share_of_starts_in_range"] == pytest.approx(0.5)
    beds = s[(s["particles"] == "beds") & (s["quantity"] == "drift_m")]
    assert (beds["mean"] == 1.0).all()                     # beds kept apart from tracers
    d = t["tracer_differences"]
    row = d[(d["particles"] == "tracers") & (d["quantity"] == "drift_m")].iloc[0]
    assert row["ci_low"] < -0.004 + 0.0015 and row["ci_high"] > -0.004 - 0.0015
    p = t["tracer_power"]
    # normal theory: 7.85 (s_a^2 + s_b^2) / diff^2 with s = 5 mm and diff = 4 mm
    n80 = p["n_for_80pct_normal"].iloc[0]
    assert n80 == pytest.approx(7.85 * 2 * 0.005 ** 2 / 0.004 ** 2, rel=0.35)
    assert p["power"].is_monotonic_increasing
    assert p["n_for_80pct_correlated"].iloc[0] > n80
    # hours: n80 / share in range * period (4 s), for the slower of the walls
    assert p["tracking_hours_for_80pct"].iloc[0] == pytest.approx(n80 / 0.5 * 4.0 / 3600,
                                                                  rel=0.01)
    # by kind of start: near-wall starts are every fourth circulation (at 6.5 mm: within
    # 1.5 bed diameters plus the 6 mm tracer's extra 1 mm of radius)
    sep = t["tracer_separation"].set_index(["particles", "starts", "quantity"])
    near = sep.loc[("tracers", "abs(x) ~ 0.03 m, near wall", "drift_m")]
    assert (near["n_a"], near["n_b"]) == (24 * 10, 24 * 10)
    assert near["share_of_circulations"] == pytest.approx(0.25)
    assert near["ci_low"] < -0.004 < near["ci_high"]
    assert near["n_for_80pct"] == pytest.approx(7.85 * 2 * 0.005 ** 2 / 0.004 ** 2, rel=0.35)
    assert near["serial_inflation"] > 1.5                # rho = 0.5: about 3
    assert near["tracking_hours_for_80pct_correlated"] == pytest.approx(
        near["n_for_80pct_correlated"] / 0.25 * 4.0 / 3600, rel=1e-9)
    beds = sep.loc[("beds", "abs(x) ~ 0.03 m, any depth", "displacement_m")]
    assert beds["n_a"] == 50 and beds["difference"] == 0.0   # same beds: never separated
    assert not np.isfinite(beds["n_for_80pct"])
    # where they circulate: the synthetic tracers start at 6.5 mm from the wall every
    # fourth circulation (inside the band of 1.5 d + 1 mm), else at 20 mm; beds at 4 mm
    depth = t["tracer_depths"].set_index(["case", "particles"])
    tr = depth.loc[("smooth", "tracers")]
    assert tr["circulations"] == 24 * 40 and tr["near_wall_share"] == pytest.approx(0.25)
    assert tr["wall_distance_median_d"] == pytest.approx(5.0)        # 20 mm / 4 mm
    assert tr["median_first_half_d"] == tr["median_second_half_d"] == pytest.approx(5.0)
    assert tr["abs_x_share_in_range"] == pytest.approx(0.5)         # |x| 3 cm or 1 cm
    assert depth.loc[("rough4", "beds"), "near_wall_share"] == 1.0
    assert depth.loc[("rough4", "beds"), "wall_distance_median_d"] == pytest.approx(1.0)
    vp.separation_figure(t["tracer_separation"], tmp_path / "separation.png")
    assert (tmp_path / "separation.png").stat().st_size > 10_000


def test_tracer_depths_show_a_tracer_drifting_to_the_wall(vp):
    """Segregation still developing: starts at 5 d from the wall early, 1 d late."""
    import numpy as np
    import pandas as pd

    t = np.arange(40) * 4.0
    circ = pd.DataFrame({"wall": "smooth", "track": "tracer00", "start_time_s": t,
                         "start_wall_distance_m": np.where(t < 80.0, 0.02, 0.004),
                         "start_abs_x_m": 0.03, "drift_m": 0.0, "displacement_m": 0.0,
                         "period_s": 4.0})
    got = vp.tracer_depths(circ, ["smooth"], vp.Selection(), 0.004, 0.006).iloc[0]
    assert (got["median_first_half_d"], got["median_second_half_d"]) == (5.0, 1.0)
    assert got["near_wall_share"] == 0.5 and got["particles"] == "tracers"
    assert got["abs_x_median_m"] == 0.03 and got["abs_x_share_in_range"] == 1.0


def test_too_few_tracer_circulations_give_no_power_and_no_counts(vp):
    """Eight circulations a wall in range are too few to resample: no power, no counts."""
    import numpy as np

    circ = _synthetic_tracer_circulations(n_tracers=2, per_tracer=8, rho=0.0)
    t = vp.tracer_experiment(circ, ["smooth", "rough4"], vp.Selection(),
                             np.random.default_rng(1), n_resamples=200, d_bed_m=0.004,
                             d_tracer_m=0.006)
    drift = t["tracer_samples"].query("particles == 'tracers' and quantity == 'drift_m'")
    assert (drift["count"] == 8).all() and 8 < vp.MIN_POOL
    assert t["tracer_power"].empty
    tracers = t["tracer_separation"].query("particles == 'tracers'")
    assert len(tracers) == 4 and tracers["n_for_80pct"].isna().all()
    assert np.isfinite(tracers["difference"]).all()       # the samples are still described


def test_cases_run_side_by_side_keep_each_others_manifest_entries(vp, tmp_path):
    """Two processes, one case each, into one folder: each save changes its own entry."""
    first = {"scale": "mid", "cases": {"smooth": {"sessions": [{"status": "finished"}]}}}
    vp._save_manifest(tmp_path, first, "smooth")
    # the other process loaded the manifest before "smooth" was saved
    second = {"scale": "mid", "cases": {"rough2": {"sessions": [{"status": "interrupted"}]}}}
    vp._save_manifest(tmp_path, second, "rough2")
    disk = json.loads((tmp_path / "manifest.json").read_text())
    assert set(disk["cases"]) == {"smooth", "rough2"} and disk["scale"] == "mid"
    assert not list(tmp_path.glob("*.tmp"))


def test_analysis_refuses_a_case_still_being_written(vp, tmp_path):
    """An analysis never reads a track file that a live run is writing; a stale record
    (a run killed outright) does not block it."""
    import os
    import socket
    import subprocess
    import sys

    host = socket.gethostname()
    live = {"sessions": [{"status": "finished"}],
            "running": {"pid": os.getpid(), "host": host}}
    vp._save_manifest(tmp_path, {"scale": "mid", "cases": {"rough2": live}})
    with pytest.raises(SystemExit, match=r"rough2\.h5 still being written by process"):
        vp.analyse(tmp_path, "mid", figures=False, progress=False)
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    assert not vp._writer_alive({"running": {"pid": int(gone.stdout), "host": host}})
    assert not vp._writer_alive({"running": {"pid": os.getpid(), "host": host + "-other"}})
    assert not vp._writer_alive({})
    stale = dict(live, running={"pid": int(gone.stdout), "host": host})
    vp._save_manifest(tmp_path, {"scale": "mid", "cases": {"rough2": stale}})
    with pytest.raises(SystemExit, match="needs the smooth case"):
        vp.analyse(tmp_path, "mid", figures=False, progress=False)


def test_layer_topography_finds_the_surface_and_the_vy_reversal(vp):
    """A synthetic bed: solid fraction 0.6 below z = -2 cm, v_y > 0 below -4 cm, < 0 above."""
    import numpy as np

    from compare.meanfield import empty_field
    from sim.scene import parse_scene

    scene = parse_scene('[bed]\ndiameter_m = 0.004\n', "s.toml")
    R = scene.tumbler.radius_m
    f = empty_field(R, 0.004, min_count=1)
    c = f.cell_centres_m()
    times = 100
    per_cell = round(0.6 * times * 0.004 ** 3 / (math.pi / 6 * 0.004 ** 3))
    X, Y, Z = np.meshgrid(c, c, c, indexing="ij")
    inside = (X ** 2 + Y ** 2 + Z ** 2 < R ** 2) & (Z < -0.02)
    f.count[inside] = per_cell
    f.velocity_sum[..., 1] = np.where(Z < -0.04, 1.0, -1.0) * f.count
    rows = pd.DataFrame(vp.layer_topography(f, times, scene))
    mid = rows[(rows["y_plane_m"].abs() < 0.003) & (rows["x_m"].abs() < 0.02)]
    # step profiles: the crossing lies between the last cell below and the first above
    assert np.allclose(mid["surface_z_m"], -0.02, atol=0.004)
    assert np.allclose(mid["boundary_z_m"], -0.04, atol=0.004)
    assert np.allclose(mid["thickness_m"], 0.02, atol=0.006)
    summary = vp.layer_thickness_summary(rows.assign(case="smooth"), R)
    assert set(summary["y_plane_m"].round(3)) == set(rows["y_plane_m"].round(3))
    assert np.allclose(summary["thickness_equator_m"], 0.02, atol=0.006)
