"""Statistics of per-circulation quantities: bootstrap intervals, two-sample tests, bins.

Conventions
-----------
- **Folding about the equator.** Drift and displacement are poleward-positive and starts
  are binned by ``|x|``, so circulations starting at ``x`` and ``-x`` are pooled: the
  statistics assume the flow is mirror-symmetric about the equator (``x = 0``). The
  assumption is checked per case by :func:`fold_check` (the two halves compared with the
  same tests as the cases).
- **Bootstrap.** Percentile intervals from ``n_resamples`` resamples with replacement
  (default 2000, confidence 0.95), drawn from a :class:`numpy.random.Generator`; a given
  seed reproduces every interval. The interval of a difference of means resamples both
  samples independently.
- **Two-sample tests.** Welch's t test (unequal variances) on the means and the
  Mann-Whitney U test (two-sided) on the distributions, both from :mod:`scipy.stats`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError

from .tracks import CASE_FIELDS

__all__ = ["QUANTITIES", "bootstrap_ci", "describe_sample", "two_sample", "bin_edges",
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


def _resample_counts(rng, n, b):
    """Counts (b, n): how often each of n values appears in each of b resamples."""
    idx = rng.integers(0, n, size=(b, n))
    flat = idx + n * np.arange(b)[:, None]
    return np.bincount(flat.ravel(), minlength=b * n).reshape(b, n).astype(float)


def _bootstrap_stats(values, statistic, n_resamples, rng):
    """Bootstrap replicates of ``statistic`` along the last axis: shape (..., B)."""
    v = np.asarray(values, float)
    n = v.shape[-1]
    out = np.empty(v.shape[:-1] + (n_resamples,))
    batch = int(np.prod(v.shape[:-1], dtype=np.int64)) or 1
    per = max(1, _MAX_ELEMENTS // max(n * (batch if statistic == "median" else 1), 1))
    done = 0
    while done < n_resamples:
        b = min(per, n_resamples - done)
        if statistic == "mean":
            w = _resample_counts(rng, n, b)
            out[..., done:done + b] = v @ w.T / n
        elif statistic == "median":
            idx = rng.integers(0, n, size=(b, n))
            out[..., done:done + b] = np.median(v[..., idx], axis=-1)
        else:
            raise ValueError(f"statistic must be 'mean' or 'median'; got {statistic!r}")
        done += b
    return out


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


def describe_sample(values, *, n_resamples=2000, confidence=0.95, rng=None) -> dict:
    """Count, mean, median, standard deviation and bootstrap intervals of one sample.

    Returns
    -------
    dict
        ``count, mean, median, std`` (ddof = 1), ``mean_ci_low, mean_ci_high``,
        ``median_ci_low, median_ci_high`` (NaN where undefined).
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    rng = _rng(rng)
    n = v.size
    out = {"count": n,
           "mean": float(np.mean(v)) if n else np.nan,
           "median": float(np.median(v)) if n else np.nan,
           "std": float(np.std(v, ddof=1)) if n > 1 else np.nan}
    lo, hi = bootstrap_ci(v, "mean", n_resamples=n_resamples, confidence=confidence, rng=rng) \
        if n > 1 else (np.nan, np.nan)
    out.update(mean_ci_low=lo, mean_ci_high=hi)
    lo, hi = bootstrap_ci(v, "median", n_resamples=n_resamples, confidence=confidence,
                          rng=rng) if n > 1 else (np.nan, np.nan)
    out.update(median_ci_low=lo, median_ci_high=hi)
    return out


def two_sample(a, b, *, n_resamples=2000, confidence=0.95, rng=None) -> dict:
    """Difference ``mean(a) - mean(b)`` with a bootstrap interval and two tests.

    Returns
    -------
    dict
        ``n_a, n_b, mean_a, mean_b, difference, ci_low, ci_high, welch_t, welch_p,
        mannwhitney_u, mannwhitney_p`` (NaN where a sample has fewer than 2 values).
    """
    from scipy import stats

    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    out = {"n_a": a.size, "n_b": b.size,
           "mean_a": float(np.mean(a)) if a.size else np.nan,
           "mean_b": float(np.mean(b)) if b.size else np.nan}
    out["difference"] = out["mean_a"] - out["mean_b"]
    nan = dict(ci_low=np.nan, ci_high=np.nan, welch_t=np.nan, welch_p=np.nan,
               mannwhitney_u=np.nan, mannwhitney_p=np.nan)
    if a.size < 2 or b.size < 2:
        out.update(nan)
        return out
    rng = _rng(rng)
    reps = _bootstrap_stats(a, "mean", n_resamples, rng) - \
        _bootstrap_stats(b, "mean", n_resamples, rng)
    alpha = 1 - confidence
    lo, hi = np.quantile(reps, [alpha / 2, 1 - alpha / 2])
    scale = max(abs(out["mean_a"]), abs(out["mean_b"]), np.finfo(float).tiny)
    if max(np.std(a), np.std(b)) <= 1e-9 * scale:     # constant samples: no t statistic
        same = abs(out["difference"]) <= 1e-9 * scale
        t_stat, t_p = (0.0, 1.0) if same else (np.copysign(np.inf, out["difference"]), 0.0)
    else:
        t_stat, t_p = stats.ttest_ind(a, b, equal_var=False)
    u_stat, u_p = stats.mannwhitneyu(a, b, alternative="two-sided")
    out.update(ci_low=float(lo), ci_high=float(hi), welch_t=float(t_stat), welch_p=float(t_p),
               mannwhitney_u=float(u_stat), mannwhitney_p=float(u_p))
    return out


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
                    n_resamples=2000, confidence=0.95, rng=None) -> pd.DataFrame:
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

    Returns
    -------
    pandas.DataFrame
        Long table: ``case, binning ("all", "abs_x", "depth"), bin_low_m, bin_high_m,
        quantity`` and the fields of :func:`describe_sample`.
    """
    rng = _rng(rng)
    rows = []
    if circ.empty:
        return pd.DataFrame(rows)
    edges = {"abs_x": bin_edges(circ["start_abs_x_m"], x_bin_m),
             "depth": bin_edges(circ["start_depth_m"], depth_bin_m,
                                start=min(0.0, float(np.nanmin(circ["start_depth_m"]))))}
    column = {"abs_x": "start_abs_x_m", "depth": "start_depth_m"}
    for case, group in circ.groupby("case", sort=False):
        subsets = [("all", np.nan, np.nan, group)]
        for binning, e in edges.items():
            which = np.digitize(group[column[binning]].to_numpy(), e) - 1
            for i in range(len(e) - 1):
                part = group[which == i]
                if len(part) >= min_count:
                    subsets.append((binning, e[i], e[i + 1], part))
        for binning, lo, hi, part in subsets:
            for q in QUANTITIES:
                rows.append({"case": case, "binning": binning, "bin_low_m": lo,
                             "bin_high_m": hi, "quantity": q,
                             **describe_sample(part[q].to_numpy(), n_resamples=n_resamples,
                                               confidence=confidence, rng=rng)})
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
        neg = group[group["start_x_m"] < 0]
        pos = group[group["start_x_m"] > 0]
        for q in QUANTITIES:
            rows.append({"case": case, "quantity": q,
                         **two_sample(neg[q], pos[q], n_resamples=n_resamples,
                                      confidence=confidence, rng=rng)})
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
        for q in QUANTITIES:
            res = two_sample(ga[q], gb[q], n_resamples=n_resamples, confidence=confidence,
                             rng=rng)
            row = {**pair, "quantity": q, **res}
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
        return f"agrees within the {pct} CI: {name} difference {d:+.3g} {unit} ({ci})"
    more = "larger" if d > 0 else "smaller"
    return (f"differs: {name} in '{a}' is {more} than in '{b}' by {abs(d):.3g} {unit} "
            f"({ci}; Welch p = {row['welch_p']:.2g})")
