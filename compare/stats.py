"""Statistics of per-circulation quantities: bootstrap intervals, two-sample tests, bins.

Conventions
-----------
- **Folding about the equator.** Drift and displacement are poleward-positive and starts
  are binned by ``|x|``, so circulations starting at ``x`` and ``-x`` are pooled: the
  statistics assume the flow is mirror-symmetric about the equator (``x = 0``). The
  assumption is checked per case by :func:`fold_check` (the two halves compared with the
  same tests as the cases).
- **Intervals of means: one statistic** (:func:`block_intervals`). Circulations that start
  close in time share one realisation of the flow (the tracers of one DEM run, a tracer's
  successive circulations), so they are not independent. Each run's circulations are
  resampled by a *circular block bootstrap in time*: windows of ``block_s`` (default
  :data:`BLOCK_PERIODS` median periods, long against the circulation time) at uniform
  random offsets on the circle of the run's start times, as many as cover it; the
  standard error of the pooled mean is the resamples' standard deviation (scaled to the
  run's length). With one run the interval is ``mean +- t(K - 1) se`` over ``K`` whole
  blocks; with several runs (initial beds, recordings: the ``file`` column) the larger of
  the within-run standard error (``dof = sum K - runs``) and the between-run one (the
  spread of the run means, ``dof = runs - 1``) is used, so a run-to-run scatter that the
  blocks do not see widens the interval. Fewer than :data:`MIN_BLOCKS` whole blocks and one
  run: no interval. Without start times every value is its own block (independent values).
  A difference of two cases adds the standard errors in quadrature, with Welch-Satterthwaite
  degrees of freedom, and its p value is that t test's. Quantities of the same circulations
  share resamples; a given seed reproduces every interval. Intervals of medians are
  distribution-free order-statistic intervals (:func:`median_ci`, which assume independent
  values); :func:`bootstrap_ci` is the plain (independent) percentile bootstrap, kept for
  samples that are not circulations and as the naive reference of the tests.
- **Two-sample tests.** Besides the block t test above, Welch's t test and the
  Mann-Whitney U test (two-sided, :mod:`scipy.stats`) are reported as ``welch_p`` and
  ``mannwhitney_p``; both treat circulations as independent, so they overstate the
  evidence and no verdict uses them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError

from .tracks import CASE_FIELDS

__all__ = ["QUANTITIES", "BLOCK_PERIODS", "MIN_BLOCKS", "block_length_s", "circulation_blocks",
           "block_intervals", "block_difference", "bootstrap_ci", "median_ci", "describe_sample", "describe_columns",
           "two_sample", "two_sample_columns", "bin_edges",
           "case_statistics", "fold_check", "pair_cases", "compare_pairs", "verdict",
           "select_starts"]

#: Per-circulation quantities summarised: column -> (display name, display unit, scale).
QUANTITIES = {
    "drift_m": ("drift", "mm", 1e3),
    "displacement_m": ("displacement", "mm", 1e3),
    "period_s": ("period", "s", 1.0),
}

_MAX_ELEMENTS = 4_000_000          # bootstrap work arrays are chunked to this many elements


def _rng(rng):
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _bootstrap_stats(values, statistic, n_resamples, rng):
    """Bootstrap replicates of ``statistic`` along the last axis: shape (..., B).

    Every data set (leading axes) is resampled with the same indices, drawn in chunks
    of at most ``_MAX_ELEMENTS`` per data set.
    """
    v = np.asarray(values, float)
    n = v.shape[-1]
    rows = v.reshape(-1, n)
    out = np.empty((rows.shape[0], n_resamples))
    per = max(1, _MAX_ELEMENTS // max(n, 1))
    if statistic == "median":
        per = max(1, per // max(rows.shape[0], 1))
    elif statistic != "mean":
        raise ValueError(f"statistic must be 'mean' or 'median'; got {statistic!r}")
    dtype = np.int32 if n < 2 ** 31 else np.int64
    done = 0
    while done < n_resamples:
        b = min(per, n_resamples - done)
        idx = rng.integers(0, n, size=(b, n), dtype=dtype)
        if statistic == "mean":
            for i, row in enumerate(rows):
                out[i, done:done + b] = np.take(row, idx).sum(axis=-1) / n
        else:
            out[:, done:done + b] = np.median(rows[:, idx], axis=-1)
        done += b
    return out.reshape(v.shape[:-1] + (n_resamples,))


def bootstrap_ci(values, statistic: str = "mean", *, n_resamples: int = 2000,
                 confidence: float = 0.95, rng=None):
    """Percentile bootstrap confidence interval of the mean or median.

    Parameters
    ----------
    values : array_like of shape (..., n)
        Samples along the last axis; leading axes are independent data sets.
    statistic : {"mean", "median"}
    n_resamples : int
        Bootstrap resamples.
    confidence : float
        Confidence level in (0, 1).
    rng : numpy.random.Generator or int, optional

    Returns
    -------
    low, high : ndarray of shape (...) (floats for 1-D input)
        NaN where ``n < 2``.
    """
    v = np.asarray(values, float)
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1); got {confidence}")
    if v.shape[-1] < 2:
        nan = np.full(v.shape[:-1], np.nan)
        return (float(nan), float(nan)) if v.ndim == 1 else (nan, nan)
    reps = _bootstrap_stats(v, statistic, n_resamples, _rng(rng))
    alpha = 1 - confidence
    low, high = np.quantile(reps, [alpha / 2, 1 - alpha / 2], axis=-1)
    if v.ndim == 1:
        return float(low), float(high)
    return low, high


#: Default block length of :func:`block_intervals`, in median circulation periods: two
#: circulations more than one period apart in start time do not overlap in time.
BLOCK_PERIODS = 2.0

#: Fewest whole time blocks of a single run for an interval (``dof = K - 1 >= 1``).
MIN_BLOCKS = 2


def block_length_s(period_s, block_periods: float = BLOCK_PERIODS) -> float:
    """Default block length [s]: ``block_periods`` times the median finite period [s]."""
    p = np.asarray(period_s, float)
    p = p[np.isfinite(p)]
    return float(block_periods * np.median(p)) if p.size else np.nan


def circulation_blocks(frame: pd.DataFrame, block_s=None) -> dict:
    """Start times, runs and block length of a circulation table, for :func:`block_intervals`.

    Start times from ``start_time_s``, runs from ``file`` (one DEM run or one recording per
    file); without ``start_time_s`` the circulations count as independent (no times).
    ``block_s`` defaults to :func:`block_length_s` of the table's periods.
    """
    if "start_time_s" not in frame:
        return {"times": None, "runs": None, "block_s": None}
    runs = frame["file"].astype(str).to_numpy() if "file" in frame else None
    if block_s is None:
        block_s = block_length_s(frame["period_s"]) if "period_s" in frame else np.nan
    return {"times": frame["start_time_s"].to_numpy(float), "runs": runs, "block_s": block_s}


def _run_block_se(v, t, block_s, n_resamples, rng):
    """Circular block bootstrap of one run: (se per row (k,), whole blocks K).

    ``v`` (k, n) values, ``t`` (n,) start times [s]. The circle's length is the span of
    the starts times n / (n - 1) (a regular series of n values spans n); each resample
    draws ``ceil(T / L)`` windows of length ``L`` at uniform offsets and takes the pooled
    mean of the circulations starting in them; the resamples' spread is scaled by
    ``sqrt(m L / T)`` to the run's length.
    """
    k, n = v.shape
    order = np.argsort(t, kind="stable")
    t = t[order] - t[order[0]]
    v = v[:, order]
    span = t[-1] * n / (n - 1) if n > 1 else 0.0
    if not (np.isfinite(block_s) and block_s > 0) or span <= 0:
        return np.full(k, np.nan), 0
    blocks = int(np.floor(span / block_s + 1e-9))
    if blocks < 1:
        return np.full(k, np.nan), 0
    m = int(np.ceil(span / block_s - 1e-9))
    t2 = np.concatenate([t, t + span])
    cs = np.concatenate([np.zeros((k, 1)), np.cumsum(np.concatenate([v, v], axis=1), axis=1)],
                        axis=1)
    per = max(1, _MAX_ELEMENTS // max(m * (k + 2), 1))
    means = np.empty((k, n_resamples))
    done = 0
    while done < n_resamples:
        b = min(per, n_resamples - done)
        u = rng.uniform(0.0, span, size=(b, m))
        lo = np.searchsorted(t2, u, side="left")
        hi = np.searchsorted(t2, u + block_s, side="left")
        count = (hi - lo).sum(axis=1)
        sums = (cs[:, hi] - cs[:, lo]).sum(axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            means[:, done:done + b] = sums / np.where(count > 0, count, np.nan)
        done += b
    se = np.nanstd(means, axis=1, ddof=1) * np.sqrt(m * block_s / span)
    return se, blocks


def _t_interval(mean, se, dof, confidence):
    from scipy import stats

    if not (np.isfinite(se) and np.isfinite(dof) and dof >= 1):
        return np.nan, np.nan
    half = stats.t.ppf(0.5 + confidence / 2, dof) * se
    return mean - half, mean + half


def block_intervals(matrix, *, times=None, runs=None, block_s=None, n_resamples=2000,
                    confidence=0.95, rng=None) -> list[dict]:
    """Means of the rows of ``matrix`` (k, n) with block-bootstrap intervals (see module).

    Parameters
    ----------
    matrix : array_like of shape (k, n)
        Quantities (rows) of the same n circulations (columns); columns with a non-finite
        value are dropped.
    times : array_like of shape (n,), optional
        Start times [s]. None: every value is its own block (independent values).
    runs : array_like of shape (n,), optional
        Run of each circulation (independent realisations: initial beds, recordings).
    block_s : float, optional
        Block length [s]; required with ``times`` (:func:`block_length_s`).

    Returns
    -------
    list of dict
        Per row: ``count, mean, se, mean_ci_low, mean_ci_high, blocks`` (whole blocks over
        all runs), ``runs``, ``dof``, ``block_s`` and ``interval`` (``"block bootstrap"``,
        ``"between runs"``, or why there is none).
    """
    m = np.atleast_2d(np.asarray(matrix, float))
    n = m.shape[1]
    if times is None:
        t, block = np.arange(n, dtype=float), 1.0
    else:
        t = np.asarray(times, float)
        block = np.nan if block_s is None else float(block_s)
    r = np.zeros(n, dtype=int) if runs is None else \
        np.unique(np.asarray(runs).astype(str), return_inverse=True)[1].ravel()
    keep = np.all(np.isfinite(m), axis=0) & np.isfinite(t)
    m, t, r = m[:, keep], t[keep], r[keep]
    k, n = m.shape
    base = {"count": n, "block_s": block if times is not None else np.nan}
    if n < 2:
        return [{**base, "mean": float(np.mean(row)) if n else np.nan, "se": np.nan,
                 "mean_ci_low": np.nan, "mean_ci_high": np.nan, "blocks": 0,
                 "runs": int(len(np.unique(r))), "dof": np.nan,
                 "interval": f"too few (n = {n})"} for row in m]
    rng = _rng(rng)
    ids = np.unique(r)
    weights, run_means, run_se, blocks = [], [], [], 0
    for i in ids:
        sel = r == i
        if times is None:       # every value its own block: the plain bootstrap, faster
            reps = _bootstrap_stats(m[:, sel], "mean", n_resamples, rng)
            se, kb = np.std(reps, axis=-1, ddof=1), int(sel.sum())
        else:
            se, kb = _run_block_se(m[:, sel], t[sel], block, n_resamples, rng)
        weights.append(sel.sum() / n)
        run_means.append(m[:, sel].mean(axis=1))
        run_se.append(se)
        blocks += kb
    w = np.asarray(weights)[:, None]
    run_means, run_se = np.asarray(run_means), np.asarray(run_se)   # (R, k)
    mean = m.mean(axis=1)
    n_runs = len(ids)
    se_within = np.sqrt(np.sum(w ** 2 * run_se ** 2, axis=0))      # NaN if a run has no block
    dof_within = blocks - n_runs
    if n_runs >= 2:
        se_between = np.sqrt(np.sum(w ** 2 * (run_means - mean) ** 2, axis=0)
                             * n_runs / (n_runs - 1))
    else:
        se_between = np.full(k, np.nan)
    out = []
    for j in range(k):
        options = []
        if np.isfinite(se_within[j]) and dof_within >= 1:
            options.append((se_within[j], dof_within, "block bootstrap"))
        if np.isfinite(se_between[j]):
            options.append((se_between[j], n_runs - 1, "between runs"))
        row = {**base, "mean": float(mean[j]), "blocks": int(blocks), "runs": n_runs}
        if not options:
            row.update(se=np.nan, mean_ci_low=np.nan, mean_ci_high=np.nan, dof=np.nan,
                       interval=f"too few blocks ({blocks} of {block:.3g} s; one run)")
        else:
            se, dof, how = max(options, key=lambda o: o[0])
            lo, hi = _t_interval(mean[j], se, dof, confidence)
            row.update(se=float(se), mean_ci_low=float(lo), mean_ci_high=float(hi),
                       dof=float(dof), interval=how)
        out.append(row)
    return out


def block_difference(ra: dict, rb: dict, confidence: float = 0.95) -> dict:
    """``mean_a - mean_b`` of two :func:`block_intervals` rows of independent cases.

    Standard errors in quadrature, Welch-Satterthwaite degrees of freedom, two-sided p of
    that t test. Returns ``difference, se, ci_low, ci_high, dof, p``.
    """
    from scipy import stats

    d = ra["mean"] - rb["mean"]
    sa, sb = ra.get("se", np.nan), rb.get("se", np.nan)
    out = {"difference": float(d), "se": np.nan, "ci_low": np.nan, "ci_high": np.nan,
           "dof": np.nan, "p": np.nan}
    if not (np.isfinite(sa) and np.isfinite(sb)):
        return out
    se2 = sa ** 2 + sb ** 2
    if se2 == 0:
        same = d == 0
        return {**out, "se": 0.0, "ci_low": float(d), "ci_high": float(d),
                "dof": float(ra["dof"] + rb["dof"]), "p": 1.0 if same else 0.0}
    dof = se2 ** 2 / (sa ** 4 / ra["dof"] + sb ** 4 / rb["dof"])
    se = float(np.sqrt(se2))
    lo, hi = _t_interval(d, se, dof, confidence)
    return {**out, "se": se, "ci_low": float(lo), "ci_high": float(hi), "dof": float(dof),
            "p": float(2 * stats.t.sf(abs(d) / se, dof))}


def median_ci(values, confidence=0.95):
    """Distribution-free interval of the median from order statistics.

    ``[x_(l), x_(n - l + 1)]`` with ``l`` the ``(1 - confidence) / 2`` quantile of
    Binomial(n, 1/2): coverage at least ``confidence`` for any continuous distribution.
    NaN when ``n`` is too small for the level (fewer than 6 values at 95 %).
    """
    from scipy.stats import binom

    v = np.sort(np.asarray(values, float))
    n = v.size
    if n < 2:
        return np.nan, np.nan
    low_rank = int(binom.ppf((1 - confidence) / 2, n, 0.5))
    if low_rank < 1:
        return np.nan, np.nan
    return float(v[low_rank - 1]), float(v[n - low_rank])


def describe_columns(matrix, *, blocks=None, n_resamples=2000, confidence=0.95,
                     rng=None) -> list[dict]:
    """:func:`describe_sample` of each row of ``matrix`` (k, n), sharing the resamples.

    All rows describe the same ``n`` circulations (e.g. drift, displacement, period), so
    one set of resamples serves them all; non-finite columns are dropped first.
    ``blocks``: :func:`circulation_blocks` of those circulations (None: independent values).
    """
    m = np.atleast_2d(np.asarray(matrix, float))
    blocks = blocks or {}
    res = block_intervals(m, times=blocks.get("times"), runs=blocks.get("runs"),
                          block_s=blocks.get("block_s"), n_resamples=n_resamples,
                          confidence=confidence, rng=rng)
    t = blocks.get("times")
    keep = np.all(np.isfinite(m), axis=0) & (np.isfinite(np.asarray(t, float))
                                             if t is not None else True)
    m = m[:, keep]
    n = m.shape[1]
    out = []
    for v, r in zip(m, res):
        d = {"count": n,
             "mean": float(np.mean(v)) if n else np.nan,
             "median": float(np.median(v)) if n else np.nan,
             "std": float(np.std(v, ddof=1)) if n > 1 else np.nan,
             "mean_ci_low": r["mean_ci_low"], "mean_ci_high": r["mean_ci_high"]}
        d["median_ci_low"], d["median_ci_high"] = median_ci(v, confidence)
        d.update(se=r["se"], blocks=r["blocks"], runs=r["runs"], dof=r["dof"],
                 block_s=r["block_s"], interval=r["interval"])
        out.append(d)
    return out


def describe_sample(values, *, blocks=None, n_resamples=2000, confidence=0.95,
                    rng=None) -> dict:
    """Count, mean, median, standard deviation and confidence intervals of one sample.

    Parameters
    ----------
    values : array_like or pandas.Series
        One quantity of n circulations (or any sample).
    blocks : dict, optional
        :func:`circulation_blocks` of the same circulations; None: independent values.

    Returns
    -------
    dict
        ``count, mean, median, std`` (ddof = 1); ``mean_ci_low, mean_ci_high`` (the
        block-bootstrap t interval, :func:`block_intervals`) with ``se, blocks, runs,
        dof, block_s, interval``; ``median_ci_low, median_ci_high`` (order statistics,
        :func:`median_ci`). NaN where undefined; non-finite values are dropped.
    """
    v = np.asarray(values, float)
    return describe_columns(v[None, :], blocks=blocks, n_resamples=n_resamples,
                            confidence=confidence, rng=rng)[0]


def two_sample_columns(a, b, *, a_blocks=None, b_blocks=None, n_resamples=2000,
                       confidence=0.95, rng=None) -> list[dict]:
    """:func:`two_sample` for each row of ``a`` (k, n_a) against ``b`` (k, n_b).

    Rows are quantities of the same circulations, so the resamples are shared;
    columns with a non-finite value are dropped first. ``a_blocks``, ``b_blocks``:
    :func:`circulation_blocks` of each sample's circulations (None: independent values).
    """
    from scipy import stats

    rng = _rng(rng)
    a = np.atleast_2d(np.asarray(a, float))
    b = np.atleast_2d(np.asarray(b, float))
    ra = describe_columns(a, blocks=a_blocks, n_resamples=n_resamples,
                          confidence=confidence, rng=rng)
    rb = describe_columns(b, blocks=b_blocks, n_resamples=n_resamples,
                          confidence=confidence, rng=rng)
    a = a[:, np.all(np.isfinite(a), axis=0)]
    b = b[:, np.all(np.isfinite(b), axis=0)]
    out = []
    for i in range(a.shape[0]):
        va, vb = a[i], b[i]
        na, nb = ra[i]["count"], rb[i]["count"]
        r = {"n_a": na, "n_b": nb, "mean_a": ra[i]["mean"], "mean_b": rb[i]["mean"]}
        diff = block_difference(ra[i], rb[i], confidence)
        r.update(difference=diff["difference"], ci_low=diff["ci_low"],
                 ci_high=diff["ci_high"], se=diff["se"], dof=diff["dof"], p=diff["p"],
                 blocks_a=ra[i]["blocks"], blocks_b=rb[i]["blocks"],
                 runs_a=ra[i]["runs"], runs_b=rb[i]["runs"],
                 interval=f"{ra[i]['interval']} / {rb[i]['interval']}")
        if not (na >= 2 and nb >= 2 and va.size == na and vb.size == nb):
            r.update(welch_t=np.nan, welch_p=np.nan, mannwhitney_u=np.nan,
                     mannwhitney_p=np.nan)
            out.append(r)
            continue
        scale = max(abs(r["mean_a"]), abs(r["mean_b"]), np.finfo(float).tiny)
        if max(np.std(va), np.std(vb)) <= 1e-9 * scale:   # constant samples: no t statistic
            same = abs(r["difference"]) <= 1e-9 * scale
            t_stat, t_p = (0.0, 1.0) if same else (np.copysign(np.inf, r["difference"]), 0.0)
        else:
            t_stat, t_p = stats.ttest_ind(va, vb, equal_var=False)
        u_stat, u_p = stats.mannwhitneyu(va, vb, alternative="two-sided")
        r.update(welch_t=float(t_stat), welch_p=float(t_p), mannwhitney_u=float(u_stat),
                 mannwhitney_p=float(u_p))
        out.append(r)
    return out


def two_sample(a, b, *, a_blocks=None, b_blocks=None, n_resamples=2000, confidence=0.95,
               rng=None) -> dict:
    """Difference ``mean(a) - mean(b)`` with its block-bootstrap interval and tests.

    Returns
    -------
    dict
        ``n_a, n_b, mean_a, mean_b, difference, ci_low, ci_high, se, dof, p`` (the block
        t test, :func:`block_difference`), ``blocks_a, blocks_b, runs_a, runs_b,
        interval`` and the independence tests ``welch_t, welch_p, mannwhitney_u,
        mannwhitney_p`` (NaN where a sample has fewer than 2 values).
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return two_sample_columns(a[None, :], b[None, :], a_blocks=a_blocks, b_blocks=b_blocks,
                              n_resamples=n_resamples, confidence=confidence, rng=rng)[0]


def bin_edges(values, width, *, start=0.0):
    """Edges ``start, start + width, ...`` covering the finite ``values``."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if width <= 0:
        raise TumblerError(f"bin width must be > 0; got {width}")
    top = max(float(np.max(v)) if v.size else start + width, start + width)
    n = int(np.ceil((top - start) / width + 1e-9))
    return start + width * np.arange(n + 1)


def select_starts(circ: pd.DataFrame, *, abs_x_range_m=None, depth_range_m=None,
                  wall_distance_range_m=None) -> pd.DataFrame:
    """Complete circulations whose start lies in the given ranges [m] (inclusive)."""
    sel = circ[circ["status"] == "complete"]
    for col, rng in (("start_abs_x_m", abs_x_range_m), ("start_depth_m", depth_range_m),
                     ("start_wall_distance_m", wall_distance_range_m)):
        if rng is not None:
            lo, hi = rng
            sel = sel[(sel[col] >= lo) & (sel[col] <= hi)]
    return sel


def case_statistics(circ: pd.DataFrame, *, x_bin_m=0.01, depth_bin_m=0.005, min_count=2,
                    binned=True, n_resamples=2000, confidence=0.95,
                    rng=None) -> pd.DataFrame:
    """Per-case statistics of drift, displacement and period, overall and binned.

    Parameters
    ----------
    circ : pandas.DataFrame
        Complete circulations (columns ``case``, ``start_abs_x_m``, ``start_depth_m`` and
        the quantities of :data:`QUANTITIES`).
    x_bin_m, depth_bin_m : float
        Bin widths [m] of the start ``|x|`` and of the start depth.
    min_count : int
        Bins with fewer circulations are left out.
    binned : bool
        False: only the overall statistics.

    Returns
    -------
    pandas.DataFrame
        Long table: ``case, binning ("all", "abs_x", "depth"), bin_low_m, bin_high_m,
        quantity`` and the fields of :func:`describe_sample`.
    """
    rng = _rng(rng)
    rows = []
    if circ.empty:   # no circulation: the table's columns all the same, no row
        fields = describe_columns(np.empty((1, 0)), n_resamples=n_resamples)[0]
        return pd.DataFrame(columns=["case", "binning", "bin_low_m", "bin_high_m", "quantity",
                                     *fields])
    edges = {"abs_x": bin_edges(circ["start_abs_x_m"], x_bin_m),
             "depth": bin_edges(circ["start_depth_m"], depth_bin_m,
                                start=min(0.0, float(np.nanmin(circ["start_depth_m"]))))}
    column = {"abs_x": "start_abs_x_m", "depth": "start_depth_m"}
    for case, group in circ.groupby("case", sort=False):
        block_s = circulation_blocks(group)["block_s"]
        subsets = [("all", np.nan, np.nan, group)]
        for binning, e in (edges.items() if binned else ()):
            which = np.digitize(group[column[binning]].to_numpy(), e) - 1
            for i in range(len(e) - 1):
                part = group[which == i]
                if len(part) >= min_count:
                    subsets.append((binning, e[i], e[i + 1], part))
        for binning, lo, hi, part in subsets:
            described = describe_columns(part[list(QUANTITIES)].to_numpy(float).T,
                                         blocks=circulation_blocks(part, block_s),
                                         n_resamples=n_resamples, confidence=confidence,
                                         rng=rng)
            for q, d in zip(QUANTITIES, described):
                rows.append({"case": case, "binning": binning, "bin_low_m": lo,
                             "bin_high_m": hi, "quantity": q, **d})
    return pd.DataFrame(rows)


def fold_check(circ: pd.DataFrame, *, n_resamples=2000, confidence=0.95, rng=None):
    """Per case and quantity: starts at ``x < 0`` against ``x > 0`` (the folding check).

    Returns
    -------
    pandas.DataFrame
        ``case, quantity`` and the fields of :func:`two_sample` (a = ``x < 0``,
        b = ``x > 0``).
    """
    rng = _rng(rng)
    rows = []
    for case, group in circ.groupby("case", sort=False):
        cols = list(QUANTITIES)
        block_s = circulation_blocks(group)["block_s"]
        neg, pos = group[group["start_x_m"] < 0], group[group["start_x_m"] > 0]
        res = two_sample_columns(neg[cols].to_numpy(float).T, pos[cols].to_numpy(float).T,
                                 a_blocks=circulation_blocks(neg, block_s),
                                 b_blocks=circulation_blocks(pos, block_s),
                                 n_resamples=n_resamples, confidence=confidence, rng=rng)
        for q, r in zip(cols, res):
            rows.append({"case": case, "quantity": q, **r})
    return pd.DataFrame(rows)


def _same(a, b, rel=0.02):
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return abs(a - b) <= rel * max(abs(a), abs(b)) + 1e-12


def pair_cases(metadata: dict) -> list[dict]:
    """Pairs of cases to compare: smooth-minus-rough and experiment-minus-simulation.

    Smooth-minus-rough pairs have equal case fields (within 2 %) except the wall; an
    experiment is paired with every simulation of the same wall, roughness, radius, fill
    and rotation rate (within 2 %; particle sizes may differ, as the paper's 3 mm tracer),
    or, failing that, with every simulation of the same wall kind, and the differing
    conditions are noted.

    Parameters
    ----------
    metadata : dict
        Case label -> :class:`tumblerlab.trackfile.TrackMetadata`.

    Returns
    -------
    list of dict
        ``kind`` ("smooth - rough" or "experiment - simulation"), ``a``, ``b`` (labels;
        the difference is a minus b) and ``note`` (conditions that differ, or "").
    """
    pairs = []
    labels = list(metadata)
    for a in labels:
        ma = metadata[a]
        for b in labels:
            mb = metadata[b]
            if a == b:
                continue
            if ma.wall_kind == "smooth" and mb.wall_kind == "rough":
                others = [f for f in CASE_FIELDS if f not in ("wall_kind",
                                                              "wall_particle_diameter_m")]
                if all(_same(getattr(ma, f), getattr(mb, f)) for f in others):
                    pairs.append({"kind": "smooth - rough", "a": a, "b": b, "note": ""})
        if ma.source != "experiment":
            continue
        sims = [b for b in labels if metadata[b].source == "simulation"
                and metadata[b].wall_kind == ma.wall_kind]
        strict = ("wall_particle_diameter_m", "tumbler_radius_m", "fill_fraction", "omega_rad_s")
        close = [b for b in sims if all(_same(getattr(ma, f), getattr(metadata[b], f))
                                        for f in strict)]
        for b in close or sims:
            differ = [f for f in CASE_FIELDS if f != "source"
                      and not _same(getattr(ma, f), getattr(metadata[b], f))]
            pairs.append({"kind": "experiment - simulation", "a": a, "b": b,
                          "note": ("conditions differ: " + ", ".join(differ)) if differ else ""})
    return pairs


def compare_pairs(circ: pd.DataFrame, pairs: list[dict], *, n_resamples=2000,
                  confidence=0.95, rng=None) -> pd.DataFrame:
    """Differences of every quantity for every pair, with intervals, tests and verdicts.

    Returns
    -------
    pandas.DataFrame
        ``kind, a, b, note, quantity``, the fields of :func:`two_sample`, ``verdict``.
    """
    rng = _rng(rng)
    rows = []
    groups = {case: g for case, g in circ.groupby("case", sort=False)}
    empty = circ.iloc[:0]
    for pair in pairs:
        ga, gb = groups.get(pair["a"], empty), groups.get(pair["b"], empty)
        cols = list(QUANTITIES)
        res = two_sample_columns(ga[cols].to_numpy(float).T, gb[cols].to_numpy(float).T,
                                 a_blocks=circulation_blocks(ga),
                                 b_blocks=circulation_blocks(gb),
                                 n_resamples=n_resamples, confidence=confidence, rng=rng)
        for q, r in zip(cols, res):
            row = {**pair, "quantity": q, **r}
            row["verdict"] = verdict(row, confidence)
            rows.append(row)
    return pd.DataFrame(rows)


def verdict(row: dict, confidence: float = 0.95) -> str:
    """Plain-language verdict on one difference ``a - b`` (see :func:`compare_pairs`)."""
    name, unit, scale = QUANTITIES[row["quantity"]]
    a, b = row["a"], row["b"]
    if not (row["n_a"] >= 2 and row["n_b"] >= 2) or not np.isfinite(row["ci_low"]):
        return f"too few circulations to compare ({row['n_a']} and {row['n_b']})"
    d, lo, hi = (row[k] * scale for k in ("difference", "ci_low", "ci_high"))
    pct = f"{confidence:.0%}"
    ci = f"{pct} CI {lo:+.3g} to {hi:+.3g} {unit}"
    if lo <= 0 <= hi:
        weak = "; few circulations, weak evidence" if min(row["n_a"], row["n_b"]) < 10 else ""
        return f"agrees within the {pct} CI: {name} difference {d:+.3g} {unit} ({ci}{weak})"
    more = "larger" if d > 0 else "smaller"
    p = row.get("p", np.nan)
    return (f"differs: {name} in '{a}' is {more} than in '{b}' by {abs(d):.3g} {unit} "
            f"({ci}; block t p = {p:.2g})")
