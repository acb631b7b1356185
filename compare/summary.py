"""The report's summary: per-case means and the case differences, with the right interval.

One :class:`Summary` is computed per report (:func:`summarize`) and shown both at the top of
the report and, by ``tumbler demo``, on the console: the same draw of resamples, so the same
interval for the same data.

Rules
-----
- **Minimum.** No interval and no verdict from fewer than ``minimum`` circulations
  (:data:`MIN_CIRCULATIONS`, 10): the table says "too few (n = 2 < 10)".
- **Kind of interval.** One statistic, :func:`compare.stats.block_intervals`: a circular
  block bootstrap over time blocks of each run's circulations (blocks of
  :data:`compare.stats.BLOCK_PERIODS` median periods), Student's t with ``K - 1`` degrees
  of freedom over ``K`` whole blocks; with several runs of a case (files: initial beds,
  recordings) the larger of that and the between-run standard error (``runs - 1``
  degrees of freedom). A difference: the two standard errors in quadrature, Welch-
  Satterthwaite degrees of freedom. The number of blocks, runs and degrees of freedom
  are in the tables. Drift, displacement and period of the same circulations share their
  resamples, and the resamples of a case are seeded by its label (not its place in the
  file list), so the same tracks give the same intervals in whatever order they are read.
- **Verdict.** A difference "agrees" when its interval holds 0, otherwise it names the case
  with the larger value and by how much.

Case labels are short (``exp-smooth``, ``sim-rough``; :func:`short_labels`) with a legend,
and conditions that differ between two compared cases are said in words
(:func:`condition_differences`: "bed bead diameter: 2.0 mm vs 8.0 mm").

Examples
--------
>>> import numpy as np
>>> mean_interval(np.arange(5.0))["method"]
'too few (n = 5 < 10)'
>>> r = mean_interval(np.arange(12.0))      # no start times: independent values
>>> r["method"], r["blocks"], r["dof"]
('block bootstrap', 12, 11.0)
"""

from __future__ import annotations

import math
import warnings
import zlib
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .stats import BLOCK_PERIODS, MIN_BLOCKS, circulation_blocks
from .tracks import case_tracer_diameter_m

__all__ = ["MIN_CIRCULATIONS", "SUMMARY_QUANTITIES", "Summary",
           "mean_interval", "difference_interval", "short_labels", "condition_differences",
           "summarize", "format_interval", "fmt_quantity", "DECIMALS"]

#: Fewest circulations a mean or a difference is given an interval and a verdict from.
MIN_CIRCULATIONS = 10

#: Summarised quantities: column -> (name, display unit, scale from SI to the unit).
#: Displayed with :data:`DECIMALS` decimals; drift and displacement signed (poleward +).
SUMMARY_QUANTITIES = {
    "drift_m": ("drift", "mm", 1e3),
    "displacement_m": ("displacement", "mm", 1e3),
    "period_s": ("period", "s", 1.0),
}


#: Decimals and sign of each quantity in the tables (mm: 10 um; s: 1 ms).
DECIMALS = {"drift_m": (2, True), "displacement_m": (2, True), "period_s": (3, False)}


def fmt_quantity(q, mean, low=math.nan, high=math.nan, method="", difference=False) -> str:
    """:func:`format_interval` of quantity ``q`` (SI) in its display unit."""
    decimals, sign = DECIMALS[q]
    return format_interval(mean, low, high, SUMMARY_QUANTITIES[q][2], method, decimals,
                           sign or difference)


def _too_few(n, minimum):
    return f"too few (n = {n} < {minimum})"


def _rng(seed, key):
    return np.random.default_rng([int(seed), *key])


def _label_key(*labels):
    """Seed words from case labels: a case draws the same resamples in any file order."""
    return tuple(zlib.crc32(str(label).encode()) for label in labels)


def mean_interval(values, *, blocks=None, confidence=0.95, n_resamples=2000, seed=0,
                  key=(0,), minimum=MIN_CIRCULATIONS) -> dict:
    """Mean of ``values`` with its interval: :func:`compare.stats.block_intervals`.

    Parameters
    ----------
    values : array_like
        One quantity of the circulations.
    blocks : dict, optional
        :func:`compare.stats.circulation_blocks` of the same circulations (start times,
        runs, block length); None: independent values (each its own block).

    Returns
    -------
    dict
        ``n, mean, low, high, method`` (``"block bootstrap"``, ``"between runs"``, or why
        there is none, e.g. ``"too few (n = .. < ..)"``; ``low, high`` NaN then), ``se``,
        ``blocks``, ``runs``, ``dof``, ``block_s``. ``key`` (ints) with ``seed`` seeds the
        resamples: equal keys draw equal resamples.
    """
    from .stats import block_intervals

    v = np.asarray(values, float)
    n = int(np.isfinite(v).sum())
    r = block_intervals(v[None, :], **_block_args(blocks), n_resamples=n_resamples,
                        confidence=confidence, rng=_rng(seed, key))[0]
    out = {"n": n, "mean": r["mean"] if n else math.nan, "low": r["mean_ci_low"],
           "high": r["mean_ci_high"], "method": r["interval"], "se": r["se"],
           "blocks": r["blocks"], "runs": r["runs"], "dof": r["dof"],
           "block_s": r["block_s"]}
    if n < max(minimum, 2):
        out.update(low=math.nan, high=math.nan, se=math.nan, dof=math.nan,
                   method=_too_few(n, minimum))
    elif not math.isfinite(out["low"]):
        out.update(method=r["interval"] if r["interval"].startswith("too few")
                   else f"too few blocks ({r['blocks']})")
    return out


def _block_args(blocks):
    blocks = blocks or {}
    return {"times": blocks.get("times"), "runs": blocks.get("runs"),
            "block_s": blocks.get("block_s")}


def difference_interval(a, b, *, a_blocks=None, b_blocks=None, confidence=0.95,
                        n_resamples=2000, seed=0, key=(0,),
                        minimum=MIN_CIRCULATIONS) -> dict:
    """``mean(a) - mean(b)`` with its interval: :func:`compare.stats.block_difference`.

    Each case's mean and standard error from :func:`mean_interval` (its blocks), the
    difference's t interval with Welch-Satterthwaite degrees of freedom; nothing below
    ``minimum`` circulations or without an interval of each mean.

    Returns
    -------
    dict
        ``n_a, n_b, difference, low, high, method, dof, p`` (the block t test) and the
        independence tests ``welch_p, mannwhitney_p`` (reported, not used for verdicts).
    """
    from scipy import stats

    from .stats import block_difference

    ra = mean_interval(a, blocks=a_blocks, confidence=confidence, n_resamples=n_resamples,
                       seed=seed, key=(*key, 1), minimum=minimum)
    rb = mean_interval(b, blocks=b_blocks, confidence=confidence, n_resamples=n_resamples,
                       seed=seed, key=(*key, 2), minimum=minimum)
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    na, nb = int(a.size), int(b.size)
    out = {"n_a": na, "n_b": nb,
           "difference": float(np.mean(a) - np.mean(b)) if na and nb else math.nan,
           "low": math.nan, "high": math.nan, "dof": math.nan, "p": math.nan,
           "welch_p": math.nan, "mannwhitney_p": math.nan}
    if min(na, nb) < max(minimum, 2):
        return {**out, "method": _too_few(min(na, nb), minimum)}
    if np.var(a) + np.var(b) > 0:
        out["welch_p"] = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
        out["mannwhitney_p"] = float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)
    if not (math.isfinite(ra["low"]) and math.isfinite(rb["low"])):
        bad = ra if not math.isfinite(ra["low"]) else rb
        return {**out, "method": bad["method"]}
    d = block_difference(ra, rb, confidence)
    return {**out, "low": d["ci_low"], "high": d["ci_high"], "dof": d["dof"], "p": d["p"],
            "method": ra["method"] if ra["method"] == rb["method"]
            else f"{ra['method']} / {rb['method']}"}


def short_labels(metadata: dict) -> dict:
    """Case label -> short label: ``exp-smooth``, ``sim-rough``, numbered when shared.

    Cases of the same source and wall are told apart by their rough-wall particle size
    (``sim-rough-6mm``), else by what they track (``sim-rough-beds``: tagged bed particles,
    ``sim-rough-tracer12mm``), failing that by a number (``sim-smooth-2``).
    """
    base = {}
    for label, m in metadata.items():
        base[label] = f"{'exp' if m.source == 'experiment' else 'sim'}-{m.wall_kind}"
    out = {}
    for label, short in base.items():
        same = [k for k, v in base.items() if v == short]
        if len(same) > 1 and metadata[label].wall_kind == "rough":
            sizes = {k: f"{metadata[k].wall_particle_diameter_m * 1e3:g}mm" for k in same}
            if len(set(sizes.values())) == len(same):
                short = f"{short}-{sizes[label]}"
                same = [label]
        if len(same) > 1:                       # tagged bed particles against a tracer
            kinds = {k: _tracked(metadata[k]) for k in same}
            if len(set(kinds.values())) == len(same):
                short = f"{short}-{kinds[label]}"
                same = [label]
        if len(same) > 1:
            short = f"{short}-{same.index(label) + 1}"
        out[label] = short
    return out


def _tracked(meta) -> str:
    """``beds`` when the tracked particle is a bed particle (within 10 % of the bed's
    diameter, as :func:`compare.tracks.case_key`), else ``tracer<d>mm``."""
    d, bed = meta.tracer_diameter_m, meta.bed_particle_diameter_m
    return "beds" if abs(d / bed - 1) <= 0.1 else f"tracer{d * 1e3:g}mm"


#: Conditions compared in words: field -> (words, unit, scale, format).
_CONDITION_WORDS = {
    "source": ("source", "", None, None),
    "wall_kind": ("wall", "", None, None),
    "wall_particle_diameter_m": ("wall bead diameter", "mm", 1e3, "{:.1f}"),
    "tumbler_radius_m": ("tumbler radius", "mm", 1e3, "{:.1f}"),
    "fill_fraction": ("fill", "%", 100.0, "{:.0f}"),
    "omega_rad_s": ("rotation rate", "rpm", 60 / (2 * math.pi), "{:.3g}"),
    "bed_particle_diameter_m": ("bed bead diameter", "mm", 1e3, "{:.1f}"),
    "bed_particle_density_kg_m3": ("bed bead density", "kg/m³", 1.0, "{:.0f}"),
    "tracer_diameter_m": ("tracer diameter", "mm", 1e3, "{:.1f}"),
    "tracer_density_kg_m3": ("tracer density", "kg/m³", 1.0, "{:.0f}"),
}


def _words_value(name, value):
    _, unit, scale, fmt = _CONDITION_WORDS[name]
    if scale is None:
        return str(value)
    return fmt.format(value * scale) + (unit if unit == "%" else f" {unit}")


def condition_differences(ma, mb, *, skip=("source",), rel=0.02) -> list[str]:
    """What differs between two cases' metadata, in words.

    Returns
    -------
    list of str
        E.g. ``["bed bead diameter: 2.0 mm vs 8.0 mm", "tracer diameter: 3.0 mm vs
        12.0 mm"]``; numbers within ``rel`` of each other count as equal.
    """
    out = []
    for name in _CONDITION_WORDS:
        if name in skip:
            continue
        if name == "tracer_diameter_m":   # a tagged bed particle is bed-sized, not its own
            a, b = case_tracer_diameter_m(ma), case_tracer_diameter_m(mb)
        else:
            a, b = getattr(ma, name), getattr(mb, name)
        if isinstance(a, str):
            same = a == b
        else:
            same = abs(a - b) <= rel * max(abs(a), abs(b)) + 1e-12
        if not same:
            words = _CONDITION_WORDS[name][0]
            out.append(f"{words}: {_words_value(name, a)} vs {_words_value(name, b)}")
    return out


def format_interval(mean, low, high, scale=1.0, method="", decimals=2, sign=True) -> str:
    """``"+1.23 [+0.50, +1.96]"``, or the method's "too few" text and the mean.

    >>> format_interval(1.234e-3, 0.5e-3, 1.96e-3, 1e3)
    '+1.23 [+0.50, +1.96]'
    >>> format_interval(2e-3, float("nan"), float("nan"), 1e3, "too few (n = 2 < 10)")
    'too few (n = 2 < 10); mean +2.00'
    """
    if not math.isfinite(mean):
        return "–"
    f = f"{{:{'+' if sign else ''}.{decimals}f}}"
    text = f.format(mean * scale)
    if method.startswith("too few"):
        return f"{method}; mean {text}"
    if math.isfinite(low) and math.isfinite(high):
        return f"{text} [{f.format(low * scale)}, {f.format(high * scale)}]"
    return text


def _verdict(kind, short_a, short_b, quantity, r, confidence):
    name, unit, scale = SUMMARY_QUANTITIES[quantity]
    if r["method"].startswith("too few"):
        return r["method"]
    if r["low"] <= 0 <= r["high"]:
        return "agree" if kind == "experiment - simulation" else "no difference"
    larger, smaller = (short_a, short_b) if r["difference"] > 0 else (short_b, short_a)
    return f"{larger} larger by {abs(r['difference']) * scale:.2g} {unit}"


@dataclass
class Summary:
    """The summary of a report.

    Attributes
    ----------
    cases : pandas.DataFrame
        One row per case (in the report's order): ``case`` (full label), ``short``,
        ``source``, ``wall_kind``, ``n``, ``blocks``, ``runs``, ``block_s`` and per
        quantity ``<q>``, ``<q>_low``, ``<q>_high``, ``<q>_method``, ``<q>_dof`` (SI
        units).
    comparisons : pandas.DataFrame
        One row per compared pair and quantity: ``kind`` ("smooth - rough",
        "experiment - simulation"), ``a``, ``b``, ``short_a``, ``short_b``, ``quantity``,
        the fields of :func:`difference_interval`, ``verdict`` (words) and
        ``conditions`` (what else differs, in words).
    labels : dict
        Case label -> short label.
    minimum, confidence, n_resamples, seed
        How it was computed.
    """

    cases: pd.DataFrame
    comparisons: pd.DataFrame
    labels: dict = field(default_factory=dict)
    minimum: int = MIN_CIRCULATIONS
    confidence: float = 0.95
    n_resamples: int = 2000
    seed: int = 0

    def case_row(self, label) -> dict:
        """The row of one case (full or short label)."""
        sel = self.cases[(self.cases["case"] == label) | (self.cases["short"] == label)]
        return sel.iloc[0].to_dict()

    def method_text(self) -> str:
        """How the intervals were computed, one paragraph."""
        return (f"Intervals are {self.confidence:.0%} intervals of the mean that include the "
                f"realisation scatter: the circulations of each run (file) are resampled by a "
                f"circular block bootstrap over time blocks of {BLOCK_PERIODS:g} median "
                f"circulation periods ({self.n_resamples} resamples, seed {self.seed}), and "
                f"the interval is the mean +- Student's t with K - 1 degrees of freedom "
                f"times that standard error, K the number of whole blocks; a case of several "
                f"runs uses the larger of that and the spread of its run means (runs - 1 "
                f"degrees of freedom). Fewer than {MIN_BLOCKS} blocks in a single run, or "
                f"fewer than {self.minimum} circulations: no interval and no verdict "
                f"(\"too few\"). A difference adds the standard errors in quadrature "
                f"(Welch-Satterthwaite degrees of freedom) and agrees when its interval "
                f"holds 0.")

    def console_lines(self) -> list[str]:
        """The summary as console text: the same numbers as the report's table."""
        lines = [f"per-circulation means, {self.confidence:.0%} block-bootstrap intervals "
                 "(drift, displacement in mm; period in s):"]
        width = max([len(str(v)) for v in self.cases["short"]] + [4]) if len(self.cases) \
            else 4
        for r in self.cases.to_dict("records"):
            parts = [f"{name} " + fmt_quantity(q, r[q], r[q + "_low"], r[q + "_high"],
                                                r[q + "_method"])
                     for q, name in ((q, v[0]) for q, v in SUMMARY_QUANTITIES.items())]
            dof = r.get("drift_m_dof", math.nan)
            blocks = (f" ({r.get('blocks', 0)} blocks, {r.get('runs', 1)} run(s), dof "
                      f"{dof:.3g})") if math.isfinite(dof) else ""
            lines.append(f"  {r['short']:<{width}}  n = {r['n']:<4} " + "; ".join(parts)
                         + blocks)
        for (kind, a, b), group in self.comparisons.groupby(["kind", "short_a", "short_b"],
                                                             sort=False):
            verdicts = "; ".join(f"{SUMMARY_QUANTITIES[r['quantity']][0]} {r['verdict']}"
                                 for r in group.to_dict("records"))
            lines.append(f"  {a} vs {b} ({kind}): {verdicts}")
        return lines


def summarize(circulations: pd.DataFrame, metadata: dict, pairs: list[dict], *,
              confidence=0.95, n_resamples=2000, seed=0,
              minimum=MIN_CIRCULATIONS) -> Summary:
    """Per-case means and pair differences of the complete circulations ``circulations``.

    Parameters
    ----------
    circulations : pandas.DataFrame
        Complete circulations that enter the statistics (column ``case``).
    metadata : dict
        Case label -> :class:`tumblerlab.trackfile.TrackMetadata`.
    pairs : list of dict
        From :func:`compare.stats.pair_cases` (``kind``, ``a``, ``b``).
    """
    labels = short_labels(metadata)
    groups = {case: g for case, g in circulations.groupby("case", sort=False)} \
        if len(circulations) else {}
    rows = []
    for label, meta in metadata.items():
        g = groups.get(label)
        row = {"case": label, "short": labels[label], "source": meta.source,
               "wall_kind": meta.wall_kind, "n": 0 if g is None else len(g)}
        blocks = None if g is None else circulation_blocks(g)
        for q in SUMMARY_QUANTITIES:
            values = [] if g is None else g[q].to_numpy(float)
            r = mean_interval(values, blocks=blocks, confidence=confidence,
                              n_resamples=n_resamples, seed=seed,
                              key=(1, *_label_key(label)), minimum=minimum)
            row.update({q: r["mean"], f"{q}_low": r["low"], f"{q}_high": r["high"],
                        f"{q}_method": r["method"], f"{q}_dof": r["dof"]})
        row.update(blocks=r["blocks"], runs=r["runs"], block_s=r["block_s"])
        rows.append(row)
    comp = []
    for pair in pairs:
        a, b = pair["a"], pair["b"]
        ga, gb = groups.get(a), groups.get(b)
        words = condition_differences(metadata[a], metadata[b],
                                      skip=("source", "wall_kind", "wall_particle_diameter_m")
                                      if pair["kind"] == "smooth - rough" else ("source",))
        for q in SUMMARY_QUANTITIES:
            r = difference_interval([] if ga is None else ga[q].to_numpy(float),
                                    [] if gb is None else gb[q].to_numpy(float),
                                    a_blocks=None if ga is None else circulation_blocks(ga),
                                    b_blocks=None if gb is None else circulation_blocks(gb),
                                    confidence=confidence, n_resamples=n_resamples,
                                    seed=seed, key=(2, *_label_key(a, b)),
                                    minimum=minimum)
            comp.append({"kind": pair["kind"], "a": a, "b": b, "short_a": labels[a],
                         "short_b": labels[b], "quantity": q, **r,
                         "verdict": _verdict(pair["kind"], labels[a], labels[b], q, r,
                                             confidence),
                         "conditions": "; ".join(words)})
    columns = ["kind", "a", "b", "short_a", "short_b", "quantity", "n_a", "n_b", "difference",
               "low", "high", "method", "dof", "p", "welch_p", "mannwhitney_p", "verdict",
               "conditions"]
    return Summary(pd.DataFrame(rows), pd.DataFrame(comp, columns=columns), labels, minimum,
                   confidence, n_resamples, seed)
