"""Near-wall statistics of the validation study (the paper's Figs. 10, 11, 20).

Drift, displacement and period of the complete circulations that start near the wall
around ``|x| = 0.03 m`` (a :class:`compare.StartSelection` per case, since the band is
counted in each case's bed diameters), per case and as differences of the first case
(the reference, e.g. the smooth wall) minus each other, and the dependence of near-wall
circulations on the start's ``|x|`` and of all circulations in the ``|x|`` range on the
start's depth.

Every function takes a circulation table with a ``case`` column (from
:func:`compare.load_circulations`) and the case names in order, the reference first.
Intervals are the block-bootstrap intervals of :func:`compare.stats.block_intervals`
(time blocks of each run, between-run scatter where a case has several runs) drawn from
``rng``; the functions draw in a
fixed order, so the same ``rng`` state gives the same numbers.
"""

from __future__ import annotations

from dataclasses import replace

import pandas as pd

from .selection import StartSelection
from .stats import case_statistics, circulation_blocks, describe_sample, two_sample

__all__ = ["NEAR_WALL_STARTS", "ALL_STARTS", "near_wall_statistics", "near_wall_differences",
           "statistics_by_start_x", "statistics_by_start_depth"]

#: Labels of the ``starts`` column: the near-wall selection, and every start in steady flow.
NEAR_WALL_STARTS = "near wall, abs(x) ~ 0.03 m"
ALL_STARTS = "all (steady flow)"
_QUANTITIES = ("drift_m", "displacement_m", "period_s")
_BINNED_COLUMNS = ["case", "binning", "bin_low_m", "bin_high_m", "quantity", "count", "mean",
                   "mean_ci_low", "mean_ci_high"]


def _of_case(circ, case):
    return circ[circ["case"] == case]


def near_wall_statistics(circ: pd.DataFrame, cases, selections: dict, *, rng,
                         n_resamples=2000) -> pd.DataFrame:
    """Drift, displacement and period of near-wall starts, and the period of all, per case.

    Parameters
    ----------
    circ : pandas.DataFrame
        Complete circulations (columns ``case``, ``track``, the start's position and the
        quantities).
    cases : sequence of str
        Case names, in the order of the rows.
    selections : dict
        Case name -> :class:`compare.StartSelection` of its near-wall starts.
    rng : numpy.random.Generator
    n_resamples : int
        Bootstrap resamples.

    Returns
    -------
    pandas.DataFrame
        Per case: three rows (``starts`` = :data:`NEAR_WALL_STARTS`, one per quantity)
        and one row of the period of every circulation (:data:`ALL_STARTS`); columns
        ``case, starts, quantity``, the fields of :func:`compare.describe_sample` and
        ``distinct_tracks``.
    """
    rows = []
    for n in cases:
        g = _of_case(circ, n)
        sel = selections[n].select(g)
        tracks = int(sel["track"].nunique())
        for q in _QUANTITIES:
            rows.append({"case": n, "starts": NEAR_WALL_STARTS, "quantity": q,
                         **describe_sample(sel[q], blocks=circulation_blocks(sel),
                                           n_resamples=n_resamples, rng=rng),
                         "distinct_tracks": tracks})
        rows.append({"case": n, "starts": ALL_STARTS, "quantity": "period_s",
                     "distinct_tracks": int(g["track"].nunique()),
                     **describe_sample(g["period_s"], blocks=circulation_blocks(g),
                                       n_resamples=n_resamples, rng=rng)})
    return pd.DataFrame(rows)


def near_wall_differences(circ: pd.DataFrame, cases, selections: dict, *, rng,
                          n_resamples=2000) -> pd.DataFrame:
    """The reference case (``cases[0]``) minus each other, near-wall starts and all.

    Returns
    -------
    pandas.DataFrame
        Per other case: drift, displacement and period of the near-wall starts and the
        period of all; columns ``a, b, starts, quantity`` and the fields of
        :func:`compare.two_sample`.
    """
    ref = cases[0]
    near = {n: selections[n].select(_of_case(circ, n)) for n in cases}
    rows = []
    for n in cases[1:]:
        for q in _QUANTITIES:
            rows.append({"a": ref, "b": n, "starts": NEAR_WALL_STARTS, "quantity": q,
                         **two_sample(near[ref][q], near[n][q],
                                      a_blocks=circulation_blocks(near[ref]),
                                      b_blocks=circulation_blocks(near[n]),
                                      n_resamples=n_resamples, rng=rng)})
        a, b = _of_case(circ, ref), _of_case(circ, n)
        rows.append({"a": ref, "b": n, "starts": ALL_STARTS, "quantity": "period_s",
                     **two_sample(a["period_s"], b["period_s"],
                                  a_blocks=circulation_blocks(a),
                                  b_blocks=circulation_blocks(b),
                                  n_resamples=n_resamples, rng=rng)})
    return pd.DataFrame(rows)


def near_wall_circulations(circ: pd.DataFrame, cases, selections: dict) -> pd.DataFrame:
    """Every case's circulations in its selection's wall band, at any ``|x|``."""
    return pd.concat([replace(selections[n], abs_x_range_m=None).select(_of_case(circ, n))
                      for n in cases])


def statistics_by_start_x(circ: pd.DataFrame, cases, selections: dict, *, rng,
                          n_resamples=2000, x_bin_m=0.01, min_count=5) -> pd.DataFrame:
    """Near-wall circulations (each selection's wall band, any ``|x|``) in bins of ``|x|``.

    Returns
    -------
    pandas.DataFrame
        The ``abs_x`` rows of :func:`compare.case_statistics` (bins of ``x_bin_m`` [m]
        with at least ``min_count`` circulations).
    """
    st = case_statistics(near_wall_circulations(circ, cases, selections), x_bin_m=x_bin_m,
                         min_count=min_count, n_resamples=n_resamples, rng=rng)
    if not len(st):
        return pd.DataFrame(columns=_BINNED_COLUMNS)
    return st[st["binning"] == "abs_x"].reset_index(drop=True)


def statistics_by_start_depth(circ: pd.DataFrame, selection: StartSelection, *, rng,
                              depth_bin_m: float, n_resamples=2000,
                              min_count=5) -> pd.DataFrame:
    """Circulations in ``selection``'s ``|x|`` range, at any depth, in bins of start depth.

    Returns
    -------
    pandas.DataFrame
        The ``depth`` rows of :func:`compare.case_statistics` (bins of ``depth_bin_m``
        [m], usually a bed diameter).
    """
    in_x = StartSelection(abs_x_range_m=selection.abs_x_range_m).select(circ)
    if not len(in_x):
        return pd.DataFrame(columns=_BINNED_COLUMNS)
    sd = case_statistics(in_x, depth_bin_m=depth_bin_m, min_count=min_count,
                         n_resamples=n_resamples, rng=rng)
    return sd[sd["binning"] == "depth"].reset_index(drop=True)
