"""The validation study's analyses in compare, on synthetic inputs of known truth:
StartSelection, near-wall statistics, separation power, tracer depths and experiment,
free surface and angle of repose, layer topography, mean-trajectory differences, and
their rendering."""

import math

import numpy as np
import pandas as pd
import pytest

from compare import (MIN_POOL, ReportOptions, StartSelection, angle_of_repose, block_means,
                     is_tracer_track, layer_thickness_summary, layer_topography,
                     mean_trajectory_differences, near_wall_differences,
                     near_wall_statistics, separation_counts, serial_correlation,
                     single_tracer_power, statistics_by_start_x, surface_profile,
                     tracer_depths, tracer_experiment, wall_distance_m)
from tumblerlab.errors import TumblerError

#: The experiment's selection: |x| in 2.5-3.5 cm, 1.5 bed diameters (4 mm) from the wall,
#: a 6 mm tracer's band 1 mm wider.
EXPERIMENT = StartSelection.near_wall(1.5, 0.004, abs_x_range_m=(0.025, 0.035),
                                      tracer_diameter_m=0.006)


# ---------------------------------------------------------------- StartSelection

def test_start_selection_keeps_starts_inside_every_range_given():
    circ = pd.DataFrame({"track": ["b1", "b2", "b3", "b4", "tracer0", "tracer1"],
                         "start_abs_x_m": [0.025, 0.035, 0.036, 0.03, 0.03, 0.03],
                         "start_wall_distance_m": [0.006, 0.001, 0.001, 0.0061, 0.007,
                                                   0.0071],
                         "start_depth_m": [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]})
    # ranges are inclusive; the tracers' band reaches 6 mm + 1 mm
    assert list(EXPERIMENT.select(circ)["track"]) == ["b1", "b2", "tracer0"]
    assert EXPERIMENT.wall_distance_range_m == (0.0, 0.006)
    assert EXPERIMENT.tracer_extra_radius_m == pytest.approx(0.001)
    assert StartSelection().mask(circ).all()
    deep = StartSelection(depth_range_m=(0.025, 0.045))
    assert list(deep.select(circ)["track"]) == ["b3", "b4"]
    assert "1.5 cm" not in deep.describe() and "4.5 cm" in deep.describe()
    assert StartSelection().describe() == "all complete circulations"


@pytest.mark.parametrize("kwargs, message", [
    ({"abs_x_range_m": (0.035, 0.025)}, "low <= high"),
    ({"depth_range_m": "deep"}, "two numbers"),
    ({"wall_distance_range_m": (0.0, float("nan"))}, "low <= high"),
    ({"tracer_extra_radius_m": -1e-3}, ">= 0"),
])
def test_start_selection_refuses_bad_ranges_in_one_line(kwargs, message):
    with pytest.raises(TumblerError, match=message) as err:
        StartSelection(**kwargs)
    assert "\n" not in str(err.value)


def test_start_selection_names_a_missing_column_and_a_bad_band():
    with pytest.raises(TumblerError, match="start_depth_m"):
        StartSelection(depth_range_m=(0, 1)).mask(pd.DataFrame({"track": ["a"]}))
    with pytest.raises(TumblerError, match="must be > 0"):
        StartSelection.near_wall(0.0, 0.004)


def test_wall_distance_and_tracer_names():
    assert wall_distance_m(0.03, 0.0, -0.04, 0.07) == pytest.approx(0.02)
    assert is_tracer_track("tracer0") and is_tracer_track("tracer")
    assert not is_tracer_track("bed_0000001")


def test_the_report_selects_through_the_same_start_selection():
    o = ReportOptions(abs_x_range_m=(0.025, 0.035), wall_distance_range_m=(0.0, 0.006))
    assert o.start_selection == StartSelection(abs_x_range_m=(0.025, 0.035),
                                               wall_distance_range_m=(0.0, 0.006))
    assert o.reference_selection.wall_distance_range_m == (0.0, 0.004)
    with pytest.raises(TumblerError, match="low <= high"):
        ReportOptions(depth_range_m=(0.02, 0.01)).start_selection


# ---------------------------------------------------------------- near-wall statistics

def _cases_with_known_means(seed=0, n=400):
    """Two cases: near-wall starts (wall distance 2 mm, |x| 3 cm) drift by +1 mm (smooth)
    and +3 mm (rough), s.d. 1 mm; the other starts (10 mm from the wall, or |x| = 1 cm)
    drift by -5 mm; periods 3 s and 2.5 s."""
    rng = np.random.default_rng(seed)
    rows = []
    for case, near_mean, period in (("smooth", 1e-3, 3.0), ("rough", 3e-3, 2.5)):
        for i in range(n):
            near = i % 2 == 0
            rows.append({"case": case, "track": f"bed_{i % 40:07d}",
                         "start_abs_x_m": 0.03 if near or i % 4 == 1 else 0.01,
                         "start_wall_distance_m": 0.002 if near else 0.010,
                         "start_depth_m": 0.03, "start_time_s": float(i),
                         "drift_m": rng.normal(near_mean if near else -5e-3, 1e-3),
                         "displacement_m": rng.normal(1e-2, 1e-3),
                         "period_s": rng.normal(period, 0.1)})
    return pd.DataFrame(rows)


def test_near_wall_statistics_and_differences_recover_known_means():
    circ = _cases_with_known_means()
    sel = {c: StartSelection.near_wall(1.5, 0.004, abs_x_range_m=(0.025, 0.035))
           for c in ("smooth", "rough")}
    rng = np.random.default_rng(1)
    st = near_wall_statistics(circ, ["smooth", "rough"], sel, rng=rng, n_resamples=300)
    near = st[st["starts"] == "near wall, abs(x) ~ 0.03 m"].set_index(["case", "quantity"])
    assert near.loc[("smooth", "drift_m"), "count"] == 200
    assert near.loc[("smooth", "drift_m"), "mean"] == pytest.approx(1e-3, abs=3e-4)
    assert near.loc[("rough", "drift_m"), "mean"] == pytest.approx(3e-3, abs=3e-4)
    assert near.loc[("rough", "drift_m"), "distinct_tracks"] == 20
    every = st[st["starts"] == "all (steady flow)"].set_index("case")
    assert every.loc["smooth", "count"] == 400
    assert every.loc["rough", "mean"] == pytest.approx(2.5, abs=0.03)
    d = near_wall_differences(circ, ["smooth", "rough"], sel, rng=rng, n_resamples=300)
    drift = d[(d["starts"] == "near wall, abs(x) ~ 0.03 m") & (d["quantity"] == "drift_m")]
    row = drift.iloc[0]
    assert (row["a"], row["b"]) == ("smooth", "rough")
    assert row["ci_low"] < -2e-3 < row["ci_high"] and row["ci_high"] < 0
    period = d[d["starts"] == "all (steady flow)"].iloc[0]
    assert period["difference"] == pytest.approx(0.5, abs=0.03)


def test_near_wall_starts_binned_by_abs_x():
    circ = _cases_with_known_means()
    sel = {c: StartSelection.near_wall(1.5, 0.004) for c in ("smooth", "rough")}
    bx = statistics_by_start_x(circ, ["smooth", "rough"], sel, rng=np.random.default_rng(2),
                               n_resamples=200)
    drift = bx[(bx["case"] == "smooth") & (bx["quantity"] == "drift_m")]
    # every near-wall start is at |x| = 3 cm: one bin, 3-4 cm
    assert len(drift) == 1 and drift.iloc[0]["count"] == 200
    assert drift.iloc[0]["bin_low_m"] == pytest.approx(0.03)
    assert drift.iloc[0]["mean"] == pytest.approx(1e-3, abs=3e-4)
    empty = statistics_by_start_x(circ.iloc[:0], ["smooth"], sel, rng=np.random.default_rng(2))
    assert empty.empty and "mean_ci_low" in empty.columns


# ---------------------------------------------------------------- single tracers

def _synthetic_tracer_circulations(seed=3, n_tracers=24, per_tracer=40, rho=0.5):
    """Circulations of 24 tracers per wall with known drift means, s.d. and serial rho."""
    rng = np.random.default_rng(seed)
    rows = []
    for wall, mean in (("smooth", -0.002), ("rough4", 0.002)):
        for k in range(n_tracers):
            e = rng.normal(0, 0.005)
            for i in range(per_tracer):   # AR(1) drifts: rho with the previous circulation
                e = rho * e + math.sqrt(1 - rho ** 2) * rng.normal(0, 0.005)
                rows.append({"case": wall, "track": f"tracer{k:02d}", "drift_m": mean + e,
                             "displacement_m": abs(e), "period_s": 4.0,
                             "start_time_s": 4.0 * i,
                             "start_abs_x_m": 0.03 if i % 2 == 0 else 0.01,
                             "start_wall_distance_m": 0.0065 if i % 4 == 0 else 0.02})
        for i in range(50):            # beds: another population, not used for tracers
            rows.append({"case": wall, "track": f"bed_{i:07d}", "drift_m": 1.0,
                         "displacement_m": 1.0, "period_s": 1.0, "start_time_s": 0.0,
                         "start_abs_x_m": 0.03, "start_wall_distance_m": 0.004})
    return pd.DataFrame(rows)


def test_serial_correlation_recovers_an_ar1_rho():
    circ = _synthetic_tracer_circulations(rho=0.5)
    smooth = circ[circ["track"].str.startswith("tracer") & (circ["case"] == "smooth")]
    sc = serial_correlation(smooth)
    assert sc["pairs"] == 24 * 39
    assert sc["rho"] == pytest.approx(0.5, abs=0.08)
    assert sc["inflation"] == pytest.approx((1 + sc["rho"]) / (1 - sc["rho"]))
    other = _synthetic_tracer_circulations(rho=0.0)
    independent = serial_correlation(other[other["track"].str.startswith("tracer")
                                           & (other["case"] == "smooth")])
    assert abs(independent["rho"]) < 0.1


def test_single_tracer_power_grows_with_the_count_and_matches_normal_theory():
    rng = np.random.default_rng(4)
    n = 2000     # drift means 0 and 2 mm, s.d. 5 mm: 7.85 * 2 * 25 / 4 = 98 for 80 %
    circ = pd.DataFrame({"case": ["smooth"] * n + ["rough"] * n,
                         "track": [f"bed_{i}" for i in range(2 * n)],
                         "start_abs_x_m": 0.03,
                         "drift_m": np.r_[rng.normal(0, 5e-3, n), rng.normal(2e-3, 5e-3, n)]})
    p = single_tracer_power(circ, ["smooth", "rough"], StartSelection(abs_x_range_m=(0.025,
                                                                                    0.035)),
                            np.random.default_rng(5), counts=(10, 100, 1000), draws=500)
    assert list(p["n_circulations"]) == [10, 100, 1000]
    assert p["power"].iloc[0] < 0.3 and 0.6 < p["power"].iloc[1] < 0.95 and \
        p["power"].iloc[2] > 0.99
    assert p["n_for_80pct_normal"].iloc[0] == pytest.approx(98, rel=0.35)
    r = p.iloc[0]       # the count from the pools' own statistics
    assert r["n_for_80pct_normal"] == pytest.approx(
        7.85 * (r["drift_std_a_m"] ** 2 + r["drift_std_b_m"] ** 2)
        / r["drift_difference_m"] ** 2, rel=1e-9)
    assert (r["pool_a"], r["pool_b"]) == (n, n)
    assert (p["share_of_starts_in_range"] == 1.0).all()


def test_tracer_experiment_separates_tracers_and_counts_tracking_time(tmp_path):
    from compare import separation_figure

    circ = _synthetic_tracer_circulations(rho=0.5)
    t = tracer_experiment(circ, ["smooth", "rough4"], EXPERIMENT, np.random.default_rng(1),
                          n_resamples=200, bed_diameter_m=0.004)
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
    depth = t["tracer_depths"].set_index(["case", "particles"])
    tr = depth.loc[("smooth", "tracers")]
    assert tr["circulations"] == 24 * 40 and tr["near_wall_share"] == pytest.approx(0.25)
    assert tr["wall_distance_median_d"] == pytest.approx(5.0)        # 20 mm / 4 mm
    assert tr["abs_x_share_in_range"] == pytest.approx(0.5)         # |x| 3 cm or 1 cm
    assert depth.loc[("rough4", "beds"), "near_wall_share"] == 1.0
    assert depth.loc[("rough4", "beds"), "wall_distance_median_d"] == pytest.approx(1.0)
    separation_figure(t["tracer_separation"], tmp_path / "separation.png")
    assert (tmp_path / "separation.png").stat().st_size > 10_000


def test_without_the_tracers_extra_radius_the_near_wall_band_misses_them():
    circ = _synthetic_tracer_circulations(rho=0.0)
    bare = StartSelection.near_wall(1.5, 0.004, abs_x_range_m=(0.025, 0.035))
    sep = separation_counts(circ, ["smooth", "rough4"], bare, np.random.default_rng(1),
                            n_resamples=100)
    tracers = sep[(sep["particles"] == "tracers") & sep["starts"].str.endswith("near wall")]
    assert tracers.empty            # 6.5 mm from the wall is outside 6 mm: no pairs


def test_tracer_depths_show_a_tracer_drifting_to_the_wall():
    """Segregation still developing: starts at 5 d from the wall early, 1 d late."""
    t = np.arange(40) * 4.0
    circ = pd.DataFrame({"case": "smooth", "track": "tracer00", "start_time_s": t,
                         "start_wall_distance_m": np.where(t < 80.0, 0.02, 0.004),
                         "start_abs_x_m": 0.03, "drift_m": 0.0, "displacement_m": 0.0,
                         "period_s": 4.0})
    got = tracer_depths(circ, ["smooth"], EXPERIMENT, 0.004).iloc[0]
    assert (got["median_first_half_d"], got["median_second_half_d"]) == (5.0, 1.0)
    assert got["near_wall_share"] == 0.5 and got["particles"] == "tracers"
    assert got["abs_x_median_m"] == 0.03 and got["abs_x_share_in_range"] == 1.0


def test_too_few_tracer_circulations_give_no_power_and_no_counts():
    """Eight circulations a wall in range are too few to resample: no power, no counts."""
    circ = _synthetic_tracer_circulations(n_tracers=2, per_tracer=8, rho=0.0)
    t = tracer_experiment(circ, ["smooth", "rough4"], EXPERIMENT, np.random.default_rng(1),
                          n_resamples=200, bed_diameter_m=0.004)
    drift = t["tracer_samples"].query("particles == 'tracers' and quantity == 'drift_m'")
    assert (drift["count"] == 8).all() and 8 < MIN_POOL
    assert t["tracer_power"].empty
    tracers = t["tracer_separation"].query("particles == 'tracers'")
    assert len(tracers) == 4 and tracers["n_for_80pct"].isna().all()
    assert np.isfinite(tracers["difference"]).all()       # the samples are still described


# ---------------------------------------------------------------- surface and layer

def _tilted_bed_frames(angle_deg, n_frames=6, d=0.004, R=0.07, seed=0):
    """Beds on a square grid (spacing d) below the plane z = -0.01 + y tan(angle), inside
    the sphere, jittered by 0.2 d per snapshot."""
    rng = np.random.default_rng(seed)
    g = np.arange(-R, R, d) + d / 2
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    slope = math.tan(math.radians(angle_deg))
    keep = (X ** 2 + Y ** 2 + Z ** 2 < (R - d / 2) ** 2) & (Z < -0.01 + Y * slope)
    p = np.column_stack([X[keep], Y[keep], Z[keep]])
    return [(p + rng.normal(0, 0.2 * d, p.shape) * [1, 1, 0], np.full(len(p), d / 2))
            for _ in range(n_frames)]


def test_surface_profile_follows_a_tilted_bed_and_fits_its_angle():
    frames = _tilted_bed_frames(30.0)
    prof, fit = surface_profile(frames, 0.004, 0.07)
    assert list(prof.columns) == ["y_m", "z_top_mean_m", "z_top_se_m", "snapshots"]
    mid = prof[prof["y_m"].abs() < 0.03]
    # the top of the highest bead lies within a bead of the plane
    expected = -0.01 + mid["y_m"] * math.tan(math.radians(30.0))
    assert np.allclose(mid["z_top_mean_m"], expected, atol=0.004)
    assert len(fit) == 6
    assert np.degrees(fit).mean() == pytest.approx(30.0, abs=1.5)
    _, steeper = surface_profile(_tilted_bed_frames(36.0), 0.004, 0.07)
    assert np.degrees(steeper).mean() - np.degrees(fit).mean() == pytest.approx(6.0, abs=2.0)
    empty, none = surface_profile([], 0.004, 0.07)
    assert empty["z_top_mean_m"].isna().all() and len(none) == 0


def test_angle_of_repose_from_block_means_and_fits():
    t = np.arange(0, 5, 0.05)
    com = np.radians(32.0 + np.where(np.floor(t / 0.5) % 2 == 0, 0.5, -0.5))
    blocks = block_means(t, com, 0.5)
    assert len(blocks) == 10 and np.degrees(blocks).mean() == pytest.approx(32.0)
    ang = angle_of_repose(blocks, np.radians([30.0, 31.0, 32.0]), np.random.default_rng(0),
                          snapshots=3, n_resamples=500)
    assert ang["angle_com_deg"] == pytest.approx(32.0)
    assert ang["angle_fit_deg"] == pytest.approx(31.0)
    assert ang["angle_com_ci_low_deg"] < 32.0 < ang["angle_com_ci_high_deg"]
    assert 30.0 - 1e-9 <= ang["angle_fit_ci_low_deg"] < 31.0 < ang["angle_fit_ci_high_deg"] \
        <= 32.0 + 1e-9
    assert (ang["snapshots"], ang["blocks"]) == (3, 10)
    one = angle_of_repose(blocks[:1], [], np.random.default_rng(0), snapshots=0)
    assert math.isnan(one["angle_com_ci_low_deg"]) and math.isnan(one["angle_fit_deg"])


def test_layer_topography_finds_the_surface_and_the_vy_reversal():
    """A synthetic bed: solid fraction 0.6 below z = -2 cm, v_y > 0 below -4 cm, < 0 above."""
    from compare.meanfield import empty_field

    R = 0.07
    f = empty_field(R, 0.004, min_count=1)
    c = f.cell_centres_m()
    times = 100
    per_cell = round(0.6 * times * 0.004 ** 3 / (math.pi / 6 * 0.004 ** 3))
    X, Y, Z = np.meshgrid(c, c, c, indexing="ij")
    inside = (X ** 2 + Y ** 2 + Z ** 2 < R ** 2) & (Z < -0.02)
    f.count[inside] = per_cell
    f.velocity_sum[..., 1] = np.where(Z < -0.04, 1.0, -1.0) * f.count
    rows = layer_topography(f, times, 0.004)
    mid = rows[(rows["y_plane_m"].abs() < 0.003) & (rows["x_m"].abs() < 0.02)]
    # step profiles: the crossing lies between the last cell below and the first above
    assert np.allclose(mid["surface_z_m"], -0.02, atol=0.004)
    assert np.allclose(mid["boundary_z_m"], -0.04, atol=0.004)
    assert np.allclose(mid["thickness_m"], 0.02, atol=0.006)
    summary = layer_thickness_summary(rows.assign(case="smooth"), R)
    assert set(summary["y_plane_m"].round(3)) == set(rows["y_plane_m"].round(3))
    assert np.allclose(summary["thickness_equator_m"], 0.02, atol=0.006)


def test_mean_trajectory_differences_start_by_start():
    key = {"series": ["x", "x"], "start_abs_x_m": [0.01, 0.03],
           "start_wall_distance_m": [0.004, 0.004]}
    table = pd.concat([
        pd.DataFrame({"case": "smooth", **key, "drift_m": [0.0, 1e-3], "drift_se_m": 3e-4,
                      "displacement_m": [4e-3, 9e-3], "displacement_se_m": 4e-4}),
        pd.DataFrame({"case": "rough", **key, "drift_m": [1e-3, 3e-3], "drift_se_m": 4e-4,
                      "displacement_m": [2e-3, 3e-3], "displacement_se_m": 3e-4})])
    d = mean_trajectory_differences(table, ["smooth", "rough"])
    assert list(d["drift_difference_m"]) == pytest.approx([-1e-3, -2e-3])
    assert list(d["drift_difference_se_m"]) == pytest.approx([5e-4, 5e-4])
    assert list(d["displacement_ratio"]) == pytest.approx([2.0, 3.0])
    assert mean_trajectory_differences(table.iloc[:0], ["smooth"]).empty
