"""How many circulations separate two walls: resampled power and normal-theory counts.

A single-tracer experiment (the paper's Fig. 8) collects circulations one after another;
how many does it need, per wall, before the difference of the walls' mean drift (or
displacement) is resolved? :func:`single_tracer_power` resamples measured circulations,
:func:`separation_counts` gives the normal-theory count for 80 % power at the 5 % level,
``(1.96 + 0.84)^2 (s_a^2 + s_b^2) / diff^2 = 7.85 (s_a^2 + s_b^2) / diff^2``, per kind of
particle and of start, inflated by the serial correlation of a particle's successive
circulations (:func:`serial_correlation`), and the hours of tracking that takes.

Circulation tables have a ``case`` column; the first case named is the reference ``a``.
Tracers are told from beds by :func:`compare.selection.is_tracer_track`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from .selection import StartSelection, tracer_rows
from .stats import two_sample

__all__ = ["MIN_POOL", "ANY_DEPTH_STARTS", "NEAR_WALL_X_STARTS", "serial_correlation",
           "single_tracer_power", "separation_counts"]

#: Fewest circulations per wall from which a power or a count for 80 % power is computed:
#: below it the sample's s.d. and difference are too uncertain to resample (a pool of 3
#: would "separate" the walls in 5 circulations), and the rows say so instead.
MIN_POOL = 10
#: Labels of the ``starts`` column of :func:`separation_counts`.
ANY_DEPTH_STARTS = "abs(x) ~ 0.03 m, any depth"
NEAR_WALL_X_STARTS = "abs(x) ~ 0.03 m, near wall"
#: ``(z_{0.975} + z_{0.8})^2``: the normal-theory factor of a count for 80 % power.
_N80 = 7.85


def serial_correlation(circ: pd.DataFrame, quantity="drift_m") -> dict:
    """Correlation of successive circulations of the same track.

    A single tracer's circulations follow one another: a tracer deep in the bed tends to
    stay deep, so its successive drifts may be correlated, and n correlated circulations
    then carry less information than n independent ones. The lag-1 correlation ``rho`` of
    ``quantity`` over consecutive circulations of each track (pooled) gives the usual
    inflation ``(1 + rho) / (1 - rho)`` of the count needed (first-order autoregression).

    Parameters
    ----------
    circ : pandas.DataFrame
        Circulations (columns ``track``, ``start_time_s`` and ``quantity``).
    quantity : str

    Returns
    -------
    dict
        ``pairs`` (number of consecutive pairs), ``rho`` (NaN below 10 pairs) and
        ``inflation`` (1 when rho <= 0 or undefined).
    """
    a, b = [], []
    for _, g in circ.sort_values("start_time_s").groupby("track", sort=False):
        v = g[quantity].to_numpy(float)
        a.extend(v[:-1])
        b.extend(v[1:])
    rho = float(np.corrcoef(a, b)[0, 1]) if len(a) >= 10 else float("nan")
    infl = (1 + rho) / (1 - rho) if np.isfinite(rho) and 0 < rho < 1 else 1.0
    return {"pairs": len(a), "rho": rho, "inflation": float(infl)}


def single_tracer_power(circ: pd.DataFrame, cases, selection: StartSelection, rng, *,
                        counts=(5, 10, 20, 50, 100, 200, 500, 1000), draws=2000,
                        confidence=0.95) -> pd.DataFrame:
    """How often n circulations per wall separate the reference's drift from another's.

    For each case after the first and each ``n`` of ``counts``, ``draws`` pairs of
    samples of n circulations are drawn with replacement from the two cases' drifts of
    the starts ``selection`` keeps (the experiment's: ``|x|`` around 0.03 m at any
    depth); the fraction whose ``confidence`` Welch interval of the difference of means
    excludes 0 is the power. Pairs of pools with fewer than :data:`MIN_POOL` circulations
    give no rows. ``n_for_80pct_normal`` is the normal-theory count for 80 % power at the
    5 % level, ``7.85 (s_a^2 + s_b^2) / (mean_a - mean_b)^2``.

    Returns
    -------
    pandas.DataFrame
        ``a, b, n_circulations, power, pool_a, pool_b, share_of_starts_in_range,
        drift_difference_m, drift_std_a_m, drift_std_b_m, n_for_80pct_normal``.
    """
    from scipy import stats

    def pool(n):
        g = circ[circ["case"] == n]
        s = selection.select(g)
        return s["drift_m"].to_numpy(float), len(s) / max(len(g), 1)

    a, share_a = pool(cases[0])
    rows = []
    for other in cases[1:]:
        b, share_b = pool(other)
        for n in counts:
            if min(len(a), len(b)) < MIN_POOL:
                break
            xa = rng.choice(a, size=(draws, n))
            xb = rng.choice(b, size=(draws, n))
            va, vb = xa.var(axis=1, ddof=1) / n, xb.var(axis=1, ddof=1) / n
            se = np.sqrt(va + vb)
            dof = (va + vb) ** 2 / np.maximum(va ** 2 / (n - 1) + vb ** 2 / (n - 1), 1e-300)
            tq = stats.t.ppf(0.5 + confidence / 2, dof)
            diff = xa.mean(axis=1) - xb.mean(axis=1)
            power = float(np.mean(np.abs(diff) > tq * se))
            rows.append({"a": cases[0], "b": other, "n_circulations": n, "power": power,
                         "pool_a": len(a), "pool_b": len(b),
                         "share_of_starts_in_range": 0.5 * (share_a + share_b),
                         "drift_difference_m": float(a.mean() - b.mean()),
                         "drift_std_a_m": float(a.std(ddof=1)),
                         "drift_std_b_m": float(b.std(ddof=1)),
                         "n_for_80pct_normal": float(_N80 * (a.var(ddof=1) + b.var(ddof=1))
                                                     / max((a.mean() - b.mean()) ** 2,
                                                           1e-300))})
    return pd.DataFrame(rows)


def _count_for_80pct(a, b, difference):
    spread = a.var(ddof=1) + b.var(ddof=1)
    n80 = _N80 * spread / difference ** 2 if difference != 0 else \
        (np.inf if spread > 0 else np.nan)
    return np.nan if min(len(a), len(b)) < MIN_POOL else n80


def separation_counts(circ: pd.DataFrame, cases, selection: StartSelection, rng, *,
                      n_resamples=2000) -> pd.DataFrame:
    """How many circulations per wall separate the reference from each case, per start.

    For tracers and beds apart, and for two kinds of start: those in ``selection``'s
    ``|x|`` range at any depth (:data:`ANY_DEPTH_STARTS`, the experiment's selection) and
    those of them in its wall band too (:data:`NEAR_WALL_X_STARTS`, a depth selection
    that X-ray tracking allows; a tracer's band is wider by the selection's
    ``tracer_extra_radius_m``). For drift and displacement: the difference of means with
    its bootstrap interval, the normal-theory count for 80 % power at the 5 % level, that
    count scaled by the serial-correlation inflation of the particles' successive
    circulations (:func:`serial_correlation`), and the hours of tracking one tracer needs
    to collect it: the count over the share of all its circulations that start in the
    selection, times the mean recirculation time (the larger of the two walls'). Below
    :data:`MIN_POOL` circulations in either pool the counts are NaN: the difference and
    its interval still describe the sample.

    Returns
    -------
    pandas.DataFrame
        One row per particles, starts, case after the first and quantity.
    """
    tracer = tracer_rows(circ)
    in_x = replace(selection, wall_distance_range_m=None).mask(circ)
    near = selection.mask(circ)
    rows = []
    for who, kind in (("tracers", tracer), ("beds", ~tracer)):
        wall = {n: kind & (circ["case"] == n).to_numpy() for n in cases}
        inflation = {(n, q): serial_correlation(circ[wall[n]], q)["inflation"]
                     for n in cases for q in ("drift_m", "displacement_m") if wall[n].any()}
        for starts, sel in ((ANY_DEPTH_STARTS, in_x), (NEAR_WALL_X_STARTS, in_x & near)):
            for other in cases[1:]:
                pair = (cases[0], other)
                share = [sel[wall[n]].mean() if wall[n].any() else np.nan for n in pair]
                period = [circ.loc[wall[n], "period_s"].mean() for n in pair]
                for q in ("drift_m", "displacement_m"):
                    a, b = (circ.loc[wall[n] & sel, q].to_numpy(float) for n in pair)
                    if len(a) < 2 or len(b) < 2:
                        continue
                    diff = two_sample(a, b, n_resamples=n_resamples, rng=rng)
                    n80 = _count_for_80pct(a, b, diff["difference"])
                    infl = max(inflation[(n, q)] for n in pair)
                    hours = max(n80 / max(f, 1e-12) * t / 3600.0
                                for f, t in zip(share, period))
                    rows.append({"particles": who, "starts": starts, "a": pair[0],
                                 "b": other, "quantity": q, "n_a": len(a), "n_b": len(b),
                                 "difference": diff["difference"],
                                 "ci_low": diff["ci_low"], "ci_high": diff["ci_high"],
                                 "std_a": float(a.std(ddof=1)),
                                 "std_b": float(b.std(ddof=1)),
                                 "n_for_80pct": n80, "serial_inflation": infl,
                                 "n_for_80pct_correlated": n80 * infl,
                                 "share_of_circulations": float(np.nanmin(share)),
                                 "tracking_hours_for_80pct_correlated": hours * infl})
    return pd.DataFrame(rows)
