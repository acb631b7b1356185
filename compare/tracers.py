"""Single tracers in a bed: where they circulate and what an experiment with one measures.

The paper's experiment tracks one X-ray-opaque tracer of 1.5 bed diameters and keeps its
circulations starting at ``-3.5 cm <= x <= -2.5 cm`` at any depth. In a simulation with
several tracers (each an independent single-tracer experiment) :func:`tracer_experiment`
gives the statistics such an experiment would report, beside the beds' under the same
selection, and :func:`tracer_depths` where the tracers start their circulations compared
with the beds (a larger tracer may segregate to the wall or the surface).

Circulation tables have a ``case`` column; the first case named is the reference.
Tracers are the tracks named ``tracer...`` (:func:`compare.selection.is_tracer_track`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from .power import separation_counts, serial_correlation, single_tracer_power
from .selection import StartSelection, tracer_rows
from .stats import circulation_blocks, describe_sample, two_sample

__all__ = ["tracer_depths", "tracer_experiment"]


def _quartiles(name: str, unit: str, values) -> dict:
    """``{name_q25_unit, name_median_unit, name_q75_unit}`` of the finite values."""
    q = np.nanquantile(values, [0.25, 0.5, 0.75])
    return {f"{name}_{k}_{unit}": float(v) for k, v in zip(("q25", "median", "q75"), q)}


def tracer_depths(circ: pd.DataFrame, cases, selection: StartSelection,
                  bed_diameter_m: float) -> pd.DataFrame:
    """Where tracers and beds circulate: the distance of their starts from the wall.

    Per case and kind of particle, over all circulations given: the quartiles of the
    start's distance from the wall ``R - |r|`` in bed diameters, the share starting in
    ``selection``'s wall band (for tracers wider by its ``tracer_extra_radius_m``), the
    median in the first and the second half of the circulations' start times (a trend
    is segregation still developing), and the quartiles of the start's ``|x|`` (axial
    segregation) with the share in ``selection``'s ``|x|`` range.

    Parameters
    ----------
    circ : pandas.DataFrame
        Circulations (``case``, ``track``, ``start_time_s``, ``start_abs_x_m``,
        ``start_wall_distance_m``).
    cases : sequence of str
    selection : StartSelection
        Its wall band and its ``|x|`` range are used apart.
    bed_diameter_m : float
        Bed diameter [m], the unit of the distances.

    Returns
    -------
    pandas.DataFrame
        ``case, particles, circulations, wall_distance_q25_d, wall_distance_median_d,
        wall_distance_q75_d, near_wall_share, median_first_half_d, median_second_half_d,
        abs_x_q25_m, abs_x_median_m, abs_x_q75_m, abs_x_share_in_range``.
    """
    tracer = tracer_rows(circ)
    near = replace(selection, abs_x_range_m=None, depth_range_m=None).mask(circ)
    in_x = StartSelection(abs_x_range_m=selection.abs_x_range_m).mask(circ)
    wall_d = circ["start_wall_distance_m"].to_numpy(float) / bed_diameter_m
    abs_x = circ["start_abs_x_m"].to_numpy(float)
    start = circ["start_time_s"].to_numpy(float)
    rows = []
    for n in cases:
        for who, kind in (("tracers", tracer), ("beds", ~tracer)):
            g = kind & (circ["case"] == n).to_numpy()
            if not g.any():
                continue
            w, ax = wall_d[g], abs_x[g]
            early = start[g] <= np.median(start[g])
            rows.append({"case": n, "particles": who, "circulations": int(g.sum()),
                         **_quartiles("wall_distance", "d", w),
                         "near_wall_share": float(near[g].mean()),
                         "median_first_half_d": float(np.nanmedian(w[early])),
                         "median_second_half_d": float(np.nanmedian(w[~early]))
                         if (~early).any() else np.nan,
                         **_quartiles("abs_x", "m", ax),
                         "abs_x_share_in_range": float(in_x[g].mean())})
    return pd.DataFrame(rows)


def _tracking_time(circ, tracer, in_x, power):
    """Serial correlation and hours of tracking per row of ``power`` (one per case b)."""
    extra = []
    for _, r in power.drop_duplicates("b").iterrows():
        per_wall = []
        for n in (r["a"], r["b"]):
            of_case = tracer & (circ["case"] == n).to_numpy()
            sc = serial_correlation(circ[of_case])
            per_wall.append((sc, float(circ.loc[of_case, "period_s"].mean()),
                             float(in_x[of_case].mean())))
        infl = max(w[0]["inflation"] for w in per_wall)
        n80 = r["n_for_80pct_normal"]
        hours = max(n80 / max(share, 1e-12) * period / 3600.0
                    for _, period, share in per_wall)
        extra.append({"b": r["b"], "serial_pairs": sum(w[0]["pairs"] for w in per_wall),
                      "serial_rho_a": per_wall[0][0]["rho"],
                      "serial_rho_b": per_wall[1][0]["rho"],
                      "n_for_80pct_correlated": n80 * infl,
                      "tracking_hours_for_80pct": hours,
                      "tracking_hours_for_80pct_correlated": hours * infl})
    return pd.DataFrame(extra)


def tracer_experiment(circ: pd.DataFrame, cases, selection: StartSelection, rng, *,
                      n_resamples=2000, counts=(5, 7, 10, 20, 50, 100, 200, 500),
                      bed_diameter_m=None) -> dict:
    """Drift statistics of single tracers under the experiment's selection.

    The experiment keeps circulations starting in ``selection``'s ``|x|`` range at any
    depth (both halves of the tumbler count). The tracers stand for independent
    single-tracer experiments; the beds' circulations under the same selection are shown
    beside them.

    Parameters
    ----------
    circ : pandas.DataFrame
        Complete circulations of every case.
    cases : sequence of str
        The reference first.
    selection : StartSelection
        ``|x|`` range of the experiment and the wall band of the near-wall counts (with
        the tracers' extra radius).
    rng : numpy.random.Generator
    n_resamples : int
    counts : sequence of int
        Circulations per wall of the resampled power.
    bed_diameter_m : float, optional
        Bed diameter [m]: given, the tables of :func:`tracer_depths` and
        :func:`compare.separation_counts` are added.

    Returns
    -------
    dict of pandas.DataFrame
        ``tracer_samples`` (per case and particle kind: drift, displacement, period with
        intervals), ``tracer_differences`` (reference minus each case, tracers and beds),
        ``tracer_power`` (resampled power of n tracer circulations per wall and the
        counts and hours of X-ray tracking for 80 % power, with and without the serial
        correlation of a tracer's successive circulations) and, with ``bed_diameter_m``,
        ``tracer_depths`` and ``tracer_separation``.
    """
    tracer = tracer_rows(circ)
    x_only = StartSelection(abs_x_range_m=selection.abs_x_range_m)
    in_x = x_only.mask(circ)
    rows, diffs, pools = [], [], {}
    for who, mask in (("tracers", tracer), ("beds", ~tracer)):
        for n in cases:
            of_case = mask & (circ["case"] == n).to_numpy()
            g = circ[of_case & in_x]
            pools[(who, n)] = g
            for q in ("drift_m", "displacement_m", "period_s"):
                rows.append({"case": n, "particles": who, "quantity": q,
                             "distinct_tracks": int(g["track"].nunique()),
                             "share_of_starts_in_range": float(of_case[in_x].sum()
                                                               / max(of_case.sum(), 1)),
                             **describe_sample(g[q], blocks=circulation_blocks(g),
                                               n_resamples=n_resamples, rng=rng)})
        for n in cases[1:]:
            for q in ("drift_m", "displacement_m"):
                ga, gb = pools[(who, cases[0])], pools[(who, n)]
                if len(ga) >= 2 and len(gb) >= 2:
                    diffs.append({"particles": who, "a": cases[0], "b": n, "quantity": q,
                                  **two_sample(ga[q], gb[q], a_blocks=circulation_blocks(ga),
                                               b_blocks=circulation_blocks(gb),
                                               n_resamples=n_resamples, rng=rng)})
    power = single_tracer_power(circ[tracer], cases, x_only, rng, counts=counts)
    if len(power):
        power = power.merge(_tracking_time(circ, tracer, in_x, power), on="b", how="left")
    out = {"tracer_samples": pd.DataFrame(rows), "tracer_differences": pd.DataFrame(diffs),
           "tracer_power": power}
    if bed_diameter_m is not None:
        out["tracer_depths"] = tracer_depths(circ, cases, selection, bed_diameter_m)
        out["tracer_separation"] = separation_counts(circ, cases, selection, rng,
                                                     n_resamples=n_resamples)
    return out
