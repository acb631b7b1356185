"""Statistics of per-circulation quantities: bootstrap intervals, two-sample tests, bins.

Conventions
-----------
- **Folding about the equator.** Drift and displacement are poleward-positive and starts
  are binned by ``|x|``, so circulations starting at ``x`` and ``-x`` are pooled: the
  statistics assume the flow is mirror-symmetric about the equator (``x = 0``). The
  assumption is checked per case by :func:`fold_check` (the two halves compared with the
  same tests as the cases).
- **Bootstrap.** Intervals of means are percentile bootstrap intervals from
  ``n_resamples`` resamples with replacement (default 2000, confidence 0.95), drawn from
  a :class:`numpy.random.Generator`; a given seed reproduces every interval. Quantities
  of the same circulations share resamples. The interval of a difference of means
  resamples both samples independently. Intervals of medians are distribution-free
  order-statistic intervals (:func:`median_ci`); :func:`bootstrap_ci` also bootstraps
  medians on request.
- **Two-sample tests.** Welch's t test (unequal variances) on the means and the
  Mann-Whitney U test (two-sided) on the distributions, both from :mod:`scipy.stats`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError

from .tracks import CASE_FIELDS

__all__ = ["QUANTITIES", "bootstrap_ci", "median_ci", "describe_sample", "describe_columns",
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


def describe_columns(matrix, *, n_resamples=2000, confidence=0.95, rng=None) -> list[dict]:
    """:func:`describe_sample` of each row of ``matrix`` (k, n), sharing the resamples.

    All rows describe the same ``n`` circulations (e.g. drift, displacement, period), so
    one set of resamples serves them all; non-finite columns are dropped first.
    """
    m = np.atleast_2d(np.asarray(matrix, float))
    m = m[:, np.all(np.isfinite(m), axis=0)]
    n = m.shape[1]
    out = []
    if n > 1:
        low, high = bootstrap_ci(m, "mean", n_resamples=n_resamples, confidence=confidence,
                                 rng=_rng(rng))
    for i, v in enumerate(m):
        d = {"count": n,
             "mean": float(np.mean(v)) if n else np.nan,
             "median": float(np.median(v)) if n else np.nan,
             "std": float(np.std(v, ddof=1)) if n > 1 else np.nan,
             "mean_ci_low": float(low[i]) if n > 1 else np.nan,
             "mean_ci_high": float(high[i]) if n > 1 else np.nan}
        d["median_ci_low"], d["median_ci_high"] = median_ci(v, confidence)
        out.append(d)
    return out


def describe_sample(values, *, n_resamples=2000, confidence=0.95, rng=None) -> dict:
    """Count, mean, median, standard deviation and confidence intervals of one sample.

    Returns
    -------
    dict
        ``count, mean, median, std`` (ddof = 1); ``mean_ci_low, mean_ci_high``
        (percentile bootstrap); ``median_ci_low, median_ci_high`` (order statistics,
        :func:`median_ci`). NaN where undefined; non-finite values are dropped.
    """
    v = np.asarray(values, float)
    return describe_columns(v[np.isfinite(v)][None, :], n_resamples=n_resamples,
                            confidence=confidence, rng=rng)[0]


def two_sample_columns(a, b, *, n_resamples=2000, confidence=0.95, rng=None) -> list[dict]:
    """:func:`two_sample` for each row of ``a`` (k, n_a) against ``b`` (k, n_b).

    Rows are quantities of the same circulations, so the resamples are shared;
    columns with a non-finite value are dropped first.
    """
    from scipy import stats

    a = np.atleast_2d(np.asarray(a, float))
    b = np.atleast_2d(np.asarray(b, float))
    a = a[:, np.all(np.isfinite(a), axis=0)]
    b = b[:, np.all(np.isfinite(b), axis=0)]
    na, nb = a.shape[1], b.shape[1]
    k = a.shape[0]
    enough = na >= 2 and nb >= 2
    if enough:
        rng = _rng(rng)
        reps = _bootstrap_stats(a, "mean", n_resamples, rng) - \
            _bootstrap_stats(b, "mean", n_resamples, rng)
        alpha = 1 - confidence
        lows, highs = np.quantile(reps, [alpha / 2, 1 - alpha / 2], axis=-1)
    out = []
    for i in range(k):
        va, vb = a[i], b[i]
        r = {"n_a": na, "n_b": nb,
             "mean_a": float(np.mean(va)) if na else np.nan,
             "mean_b": float(np.mean(vb)) if nb else np.nan}
        r["difference"] = r["mean_a"] - r["mean_b"]
        if not enough:
            r.update(ci_low=np.nan, ci_high=np.nan, welch_t=np.nan, welch_p=np.nan,
                     mannwhitney_u=np.nan, mannwhitney_p=np.nan)
            out.append(r)
            continue
        scale = max(abs(r["mean_a"]), abs(r["mean_b"]), np.finfo(float).tiny)
        if max(np.std(va), np.std(vb)) <= 1e-9 * scale:   # constant samples: no t statistic
            same = abs(r["difference"]) <= 1e-9 * scale
            t_stat, t_p = (0.0, 1.0) if same else (np.copysign(np.inf, r["difference"]), 0.0)
        else:
            t_stat, t_p = stats.ttest_ind(va, vb, equal_var=False)
        u_stat, u_p = stats.mannwhitneyu(va, vb, alternative="two-sided")
        r.update(ci_low=float(lows[i]), ci_high=float(highs[i]), welch_t=float(t_stat),
                 welch_p=float(t_p), mannwhitney_u=float(u_stat), mannwhitney_p=float(u_p))
        out.append(r)
    return out


def two_sample(a, b, *, n_resamples=2000, confidence=0.95, rng=None) -> dict:
    """Difference ``mean(a) - mean(b)`` with a bootstrap interval and two tests.

    Returns
    -------
    dict
        ``n_a, n_b, mean_a, mean_b, difference, ci_low, ci_high, welch_t, welch_p,
        mannwhitney_u, mannwhitney_p`` (NaN where a sample has fewer than 2 values).
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return two_sample_columns(a[np.isfinite(a)][None, :], b[np.isfinite(b)][None, :],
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
        subsets = [("all", np.nan, np.nan, group)]
        for binning, e in (edges.items() if binned else ()):
            which = np.digitize(group[column[binning]].to_numpy(), e) - 1
            for i in range(len(e) - 1):
                part = group[which == i]
                if len(part) >= min_count:
                    subsets.append((binning, e[i], e[i + 1], part))
        for binning, lo, hi, part in subsets:
            described = describe_columns(part[list(QUANTITIES)].to_numpy(float).T,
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
        neg = group.loc[group["start_x_m"] < 0, cols].to_numpy(float).T
        pos = group.loc[group["start_x_m"] > 0, cols].to_numpy(float).T
        res = two_sample_columns(neg, pos, n_resamples=n_resamples, confidence=confidence,
                                 rng=rng)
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
    return (f"differs: {name} in '{a}' is {more} than in '{b}' by {abs(d):.3g} {unit} "
            f"({ci}; Welch p = {row['welch_p']:.2g})")
