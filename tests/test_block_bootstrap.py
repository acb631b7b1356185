"""The block-bootstrap interval of compare.stats against analytic cases (issue 21, item 3).

An AR(1) series x_t = phi x_{t-1} + e_t has the known integrated autocorrelation
(1 + phi) / (1 - phi): with phi = 0.6 the variance of its mean is 4 times that of
independent values, so the independent (naive) percentile bootstrap covers the true mean
far less often than 95 % (normal theory: P(|Z| < 1.96 / 2) = 0.67), and the block
bootstrap with blocks long against the correlation time (40 steps against 4: 10 blocks)
covers it within the stated tolerance. A case of several runs with a run-level offset (initial
beds that differ) needs the between-run term.
"""

import numpy as np
import pytest
from scipy.signal import lfilter

from compare import stats

PHI = 0.6
N_STEPS = 400
DRAWS = 250
BLOCK_STEPS = 40.0
#: Tolerance on the block bootstrap's coverage: 2.5 standard errors of a coverage over 250
#: draws (1.4 %). Blocks of L steps miss about 2 phi / ((1 - phi)^2 L tau) of the variance
#: (the covariance across block edges; tau = 4): 5 % at L = 40, 9 % at L = 20. Measured
#: over 1,500 draws (seed 99): coverage 0.948 at L = 40 and 0.933 at L = 20.
TOLERANCE = 0.035


def ar1(rng, n, phi=PHI, burn=200):
    """A stationary AR(1) series of unit innovations, mean 0."""
    return lfilter([1.0], [1.0, -phi], rng.normal(size=n + burn))[burn:]


def test_block_bootstrap_covers_an_ar1_mean_where_the_naive_one_does_not():
    rng = np.random.default_rng(21)
    hits_block = hits_naive = 0
    for _ in range(DRAWS):
        x = ar1(rng, N_STEPS)
        r = stats.block_intervals(x[None], times=np.arange(N_STEPS), block_s=BLOCK_STEPS,
                                  n_resamples=300, rng=rng)[0]
        hits_block += r["mean_ci_low"] <= 0.0 <= r["mean_ci_high"]
        lo, hi = stats.bootstrap_ci(x, n_resamples=300, rng=rng)
        hits_naive += lo <= 0.0 <= hi
    assert r["blocks"] == 10 and r["dof"] == 9 and r["runs"] == 1
    assert r["interval"] == "block bootstrap"
    assert abs(hits_block / DRAWS - 0.95) <= TOLERANCE, hits_block / DRAWS
    assert hits_naive / DRAWS < 0.80, hits_naive / DRAWS      # analytic 0.67


def test_block_standard_error_matches_the_ar1_variance_of_the_mean():
    """sd(mean) = sqrt(tau / (1 - phi^2) / n) for the AR(1) of unit innovations."""
    rng = np.random.default_rng(5)
    se = [stats.block_intervals(ar1(rng, 2000)[None], times=np.arange(2000), block_s=40.0,
                                n_resamples=300, rng=rng)[0]["se"] for _ in range(40)]
    tau = (1 + PHI) / (1 - PHI)
    truth = np.sqrt(tau / (1 - PHI ** 2) / 2000)
    assert np.median(se) == pytest.approx(truth, rel=0.1)


def test_pooled_tracers_share_blocks_by_start_time():
    """Several tracers whose circulations share a common fluctuation per time (the
    realisation of the flow): pooled, they are no more independent than the time series."""
    rng = np.random.default_rng(8)
    hits = naive = 0
    draws, n_t, tracers = 120, 120, 6
    for _ in range(draws):
        common = ar1(rng, n_t, phi=0.5)
        times = np.repeat(np.arange(n_t, dtype=float), tracers) + rng.uniform(0, 0.5,
                                                                              n_t * tracers)
        values = np.repeat(common, tracers) + rng.normal(0, 1.0, n_t * tracers)
        r = stats.block_intervals(values[None], times=times, block_s=8.0, n_resamples=300,
                                  rng=rng)[0]
        hits += r["mean_ci_low"] <= 0 <= r["mean_ci_high"]
        lo, hi = stats.bootstrap_ci(values, n_resamples=300, rng=rng)
        naive += lo <= 0 <= hi
    assert abs(hits / draws - 0.95) <= 0.05, hits / draws
    assert naive / draws < 0.75, naive / draws


def test_runs_with_their_own_offsets_use_the_between_run_scatter():
    """Six runs (initial beds) each offset by N(0, 1) and internally independent: the
    within-run blocks see none of the offset; the interval over runs (5 degrees of
    freedom) covers."""
    rng = np.random.default_rng(11)
    hits, kinds = 0, set()
    draws, runs, n = 200, 6, 60
    for _ in range(draws):
        offsets = rng.normal(0, 1.0, runs)
        values = np.concatenate([o + rng.normal(0, 1.0, n) for o in offsets])
        times = np.tile(np.arange(n, dtype=float), runs)
        run_ids = np.repeat(np.arange(runs), n)
        r = stats.block_intervals(values[None], times=times, runs=run_ids, block_s=5.0,
                                  n_resamples=200, rng=rng)[0]
        kinds.add(r["interval"])
        hits += r["mean_ci_low"] <= 0 <= r["mean_ci_high"]
    assert "between runs" in kinds and r["runs"] == runs
    assert 0.90 <= hits / draws <= 0.995, hits / draws


def test_too_few_blocks_and_differences():
    rng = np.random.default_rng(2)
    r = stats.block_intervals(rng.normal(size=(2, 30)), times=np.linspace(0, 3, 30),
                              block_s=2.5, rng=0)
    assert all(np.isnan(x["mean_ci_low"]) and x["interval"].startswith("too few blocks")
               for x in r)
    a = stats.block_intervals(ar1(rng, 400)[None] + 1.0, times=np.arange(400), block_s=20,
                              rng=1)[0]
    b = stats.block_intervals(ar1(rng, 400)[None], times=np.arange(400), block_s=20,
                              rng=2)[0]
    d = stats.block_difference(a, b)
    assert d["se"] == pytest.approx(np.hypot(a["se"], b["se"]))
    assert 19 <= d["dof"] <= 38 and d["ci_low"] < d["difference"] < d["ci_high"]
    # reproducible from the seed
    again = stats.block_intervals(ar1(np.random.default_rng(2), 400)[None],
                                  times=np.arange(400), block_s=20, rng=1)[0]
    assert again["se"] == stats.block_intervals(ar1(np.random.default_rng(2), 400)[None],
                                                times=np.arange(400), block_s=20,
                                                rng=1)[0]["se"]
