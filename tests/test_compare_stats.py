"""Bootstrap intervals, two-sample tests, binning, folding and case pairing."""

import numpy as np
import pandas as pd
import pytest

from compare import stats
from compare.kinematic import kinematic_metadata


def test_bootstrap_mean_coverage_close_to_95_percent():
    rng = np.random.default_rng(2026)
    true_mean, n, n_sets = 1.5e-3, 60, 1000
    data = rng.normal(true_mean, 2e-3, size=(n_sets, n))
    low, high = stats.bootstrap_ci(data, "mean", n_resamples=1000, rng=rng)
    coverage = np.mean((low <= true_mean) & (true_mean <= high))
    assert 0.93 <= coverage <= 0.97, coverage


def test_bootstrap_median_coverage_skewed():
    rng = np.random.default_rng(7)
    n, n_sets = 80, 400
    data = rng.exponential(1.0, size=(n_sets, n))
    low, high = stats.bootstrap_ci(data, "median", n_resamples=500, rng=rng)
    coverage = np.mean((low <= np.log(2)) & (np.log(2) <= high))
    assert 0.92 <= coverage <= 0.98, coverage


def test_bootstrap_reproducible_and_batched_equals_single():
    v = np.random.default_rng(1).normal(size=50)
    a = stats.bootstrap_ci(v, rng=5)
    b = stats.bootstrap_ci(v, rng=5)
    assert a == b
    lo, hi = stats.bootstrap_ci(np.stack([v, v + 1.0]), rng=5)
    assert lo[0] == pytest.approx(a[0]) and hi[1] == pytest.approx(a[1] + 1.0)
    assert np.isnan(stats.bootstrap_ci([1.0])[0])


def test_describe_sample_values():
    v = np.arange(1.0, 101.0)
    d = stats.describe_sample(v, rng=0)
    assert d["count"] == 100 and d["mean"] == 50.5 and d["median"] == 50.5
    assert d["std"] == pytest.approx(np.std(v, ddof=1))
    # the interval of the mean is about +-1.96 sigma / sqrt(n)
    half = 1.96 * d["std"] / 10
    assert d["mean_ci_low"] == pytest.approx(50.5 - half, abs=0.25 * half)
    assert d["mean_ci_high"] == pytest.approx(50.5 + half, abs=0.25 * half)


def test_two_sample_detects_a_shift_and_not_noise():
    rng = np.random.default_rng(3)
    a = rng.normal(2e-3, 1e-3, 200)
    b = rng.normal(0.0, 1e-3, 150)
    r = stats.two_sample(a, b, rng=0)
    assert r["ci_low"] < r["difference"] < r["ci_high"]
    assert r["ci_low"] > 1.5e-3 and r["ci_high"] < 2.5e-3
    assert r["welch_p"] < 1e-10 and r["mannwhitney_p"] < 1e-10
    # equal distributions: over many seeded draws the test rejects about 5 % of the time
    rejections = sum(stats.two_sample(rng.normal(0, 1, 40), rng.normal(0, 1, 40),
                                      n_resamples=200, rng=i)["welch_p"] < 0.05
                     for i in range(200))
    assert 2 <= rejections <= 20


def circ_frame(rng, case, n, drift, x_sign=None):
    x = rng.uniform(0.0, 0.06, n) * (x_sign if x_sign else rng.choice([-1, 1], n))
    return pd.DataFrame({"case": case, "status": "complete", "start_x_m": x,
                         "start_abs_x_m": np.abs(x), "start_depth_m": rng.uniform(0, 0.03, n),
                         "start_wall_distance_m": rng.uniform(0, 0.01, n),
                         "drift_m": rng.normal(drift, 1e-3, n),
                         "displacement_m": rng.normal(5e-3, 1e-3, n),
                         "period_s": rng.normal(2.1, 0.1, n)})


def test_case_statistics_bins_and_fold_check():
    rng = np.random.default_rng(4)
    circ = pd.concat([circ_frame(rng, "A", 300, 1e-3), circ_frame(rng, "B", 200, 3e-3)])
    table = stats.case_statistics(circ, x_bin_m=0.01, depth_bin_m=0.01, n_resamples=300, rng=0)
    overall = table[(table["binning"] == "all") & (table["quantity"] == "drift_m")]
    assert overall.set_index("case")["count"].to_dict() == {"A": 300, "B": 200}
    xb = table[(table["binning"] == "abs_x") & (table["case"] == "A")
               & (table["quantity"] == "period_s")]
    assert len(xb) == 6 and xb["count"].sum() == 300
    assert np.allclose(np.diff(xb["bin_low_m"]), 0.01)
    folds = stats.fold_check(circ, n_resamples=300, rng=0)
    assert set(folds["case"]) == {"A", "B"} and len(folds) == 6
    assert (folds["n_a"] + folds["n_b"]).tolist()[:3] == [300, 300, 300]


def test_pairs_and_verdicts():
    metas = {
        "exp smooth": kinematic_metadata(source="experiment", wall_kind="smooth"),
        "exp rough": kinematic_metadata(source="experiment", wall_kind="rough"),
        "sim smooth": kinematic_metadata(wall_kind="smooth"),
        "sim rough": kinematic_metadata(wall_kind="rough"),
        "sim rough 20%": kinematic_metadata(wall_kind="rough", fill_fraction=0.2),
    }
    pairs = stats.pair_cases(metas)
    kinds = {(p["kind"], p["a"], p["b"]) for p in pairs}
    assert ("smooth - rough", "sim smooth", "sim rough") in kinds
    assert ("smooth - rough", "exp smooth", "exp rough") in kinds
    assert ("experiment - simulation", "exp rough", "sim rough") in kinds
    assert ("experiment - simulation", "exp rough", "sim rough 20%") not in kinds
    assert ("experiment - simulation", "exp smooth", "sim rough") not in kinds

    rng = np.random.default_rng(5)
    circ = pd.concat([circ_frame(rng, "exp rough", 80, 3e-3),
                      circ_frame(rng, "sim rough", 400, 3e-3),
                      circ_frame(rng, "exp smooth", 80, 0.0),
                      circ_frame(rng, "sim smooth", 400, 2e-3)])
    res = stats.compare_pairs(circ, [p for p in pairs if p["kind"] != "smooth - rough"],
                              n_resamples=1000, rng=1)
    drift = res[res["quantity"] == "drift_m"].set_index("a")
    assert drift.loc["exp smooth", "verdict"].startswith("differs")
    assert "smaller" in drift.loc["exp smooth", "verdict"]
    assert drift.loc["exp smooth", "difference"] == pytest.approx(-2e-3, abs=0.4e-3)
    # equal true means (seeded draw): the interval holds 0
    assert drift.loc["exp rough", "verdict"].startswith("agrees")
    few = stats.verdict({"quantity": "drift_m", "a": "x", "b": "y", "n_a": 1, "n_b": 5,
                         "ci_low": np.nan})
    assert few.startswith("too few")


def test_case_statistics_without_circulations_has_the_columns():
    """No circulation (a track that never completes one): an empty table that still has
    every column, so selecting ``binning == "all"`` gives no row instead of a KeyError."""
    full = stats.case_statistics(pd.DataFrame({
        "case": ["A"] * 3, "start_abs_x_m": [0.01, 0.02, 0.03],
        "start_depth_m": [0.01, 0.02, 0.03], "drift_m": [1e-3, 2e-3, 3e-3],
        "displacement_m": [1e-3, 2e-3, 3e-3], "period_s": [4.0, 4.1, 4.2],
        **{q: [1.0, 2.0, 3.0] for q in stats.QUANTITIES
           if q not in ("drift_m", "displacement_m", "period_s")}}), n_resamples=200, rng=0)
    empty = stats.case_statistics(pd.DataFrame(), n_resamples=200)
    assert list(empty.columns) == list(full.columns) and len(empty) == 0
    assert len(empty[empty["binning"] == "all"]) == 0


def test_circulation_tables_use_the_block_statistic_with_runs():
    """With start times and files, every interval of case_statistics and compare_pairs is
    the block statistic: blocks of 2 median periods per run, runs counted by file."""
    rng = np.random.default_rng(9)
    frames = []
    for case, drift in (("A", 1e-3), ("B", 3e-3)):
        for run in ("r1.h5", "r2.h5", "r3.h5"):
            f = circ_frame(rng, case, 200, drift + rng.normal(0, 0.2e-3))
            f["start_time_s"] = np.sort(rng.uniform(0, 60, 200))   # periods about 2.1 s
            f["file"] = f"{case}/{run}"
            frames.append(f)
    circ = pd.concat(frames, ignore_index=True)
    table = stats.case_statistics(circ, binned=False, n_resamples=300, rng=0)
    row = table[(table["case"] == "A") & (table["quantity"] == "drift_m")].iloc[0]
    assert row["runs"] == 3 and row["block_s"] == pytest.approx(
        2 * np.median(circ.loc[circ["case"] == "A", "period_s"]))
    assert row["blocks"] == 3 * 14 and row["interval"] in ("block bootstrap", "between runs")
    assert row["dof"] in (3 * 14 - 3, 2)
    pair = [{"kind": "smooth - rough", "a": "A", "b": "B", "note": ""}]
    res = stats.compare_pairs(circ, pair, n_resamples=300, rng=1)
    drift = res[res["quantity"] == "drift_m"].iloc[0]
    assert drift["ci_low"] < drift["difference"] < drift["ci_high"] < 0
    assert "block t p" in drift["verdict"] and drift["runs_a"] == 3
