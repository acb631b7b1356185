"""The report's summary: per-case means and the case differences, with the right interval.

One :class:`Summary` is computed per report (:func:`summarize`) and shown both at the top of
the report and, by ``tumbler demo``, on the console: the same draw of resamples, so the same
interval for the same data.

Rules
-----
- **Minimum.** No interval and no verdict from fewer than ``minimum`` circulations
  (:data:`MIN_CIRCULATIONS`, 10): the table says "too few (n = 2 < 10)".
- **Kind of interval.** With at least :data:`BOOTSTRAP_MIN_N` (30) circulations per sample,
  a bias-corrected and accelerated (BCa) bootstrap interval from :func:`scipy.stats.bootstrap`
  (``n_resamples`` resamples, seeded); between the minimum and 30, where the bootstrap's
  intervals are too narrow, Student's t interval of the mean (Welch's for a difference).
  Drift, displacement and period of the same circulations share their resamples, and
  the resamples of a case are seeded by its label (not its place in the file list), so
  the same tracks give the same intervals in whatever order they are read.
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
>>> r = mean_interval(np.arange(12.0))
>>> r["method"], round(r["low"], 3), round(r["high"], 3)
('t', 3.209, 7.791)
"""

from __future__ import annotations

import math
import warnings
import zlib
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

__all__ = ["MIN_CIRCULATIONS", "BOOTSTRAP_MIN_N", "SUMMARY_QUANTITIES", "Summary",
           "mean_interval", "difference_interval", "short_labels", "condition_differences",
           "summarize", "format_interval", "fmt_quantity", "DECIMALS"]

#: Fewest circulations a mean or a difference is given an interval and a verdict from.
MIN_CIRCULATIONS = 10

#: Fewest circulations (per sample) for a BCa bootstrap interval; below: Student's t.
BOOTSTRAP_MIN_N = 30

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


def mean_interval(values, *, confidence=0.95, n_resamples=2000, seed=0, key=(0,),
                  minimum=MIN_CIRCULATIONS) -> dict:
    """Mean of ``values`` with its interval (BCa bootstrap, or t below 30 values).

    Returns
    -------
    dict
        ``n, mean, low, high, method`` (``"BCa"``, ``"t"`` or ``"too few (n = .. < ..)"``;
        ``low, high`` NaN then). ``key`` (ints) with ``seed`` seeds the resamples: equal
        keys draw equal resamples.
    """
    from scipy import stats

    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    n = int(v.size)
    out = {"n": n, "mean": float(np.mean(v)) if n else math.nan, "low": math.nan,
           "high": math.nan}
    if n < max(minimum, 2):
        return {**out, "method": _too_few(n, minimum)}
    if np.ptp(v) == 0:
        return {**out, "low": out["mean"], "high": out["mean"],
                "method": "BCa" if n >= BOOTSTRAP_MIN_N else "t"}
    if n < BOOTSTRAP_MIN_N:
        half = stats.t.ppf(0.5 + confidence / 2, n - 1) * np.std(v, ddof=1) / math.sqrt(n)
        return {**out, "low": float(out["mean"] - half), "high": float(out["mean"] + half),
                "method": "t"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.bootstrap((v,), np.mean, n_resamples=n_resamples,
                              confidence_level=confidence, method="BCa", vectorized=True,
                              rng=_rng(seed, key))
    return {**out, "low": float(res.confidence_interval.low),
            "high": float(res.confidence_interval.high), "method": "BCa"}


def difference_interval(a, b, *, confidence=0.95, n_resamples=2000, seed=0, key=(0,),
                        minimum=MIN_CIRCULATIONS) -> dict:
    """``mean(a) - mean(b)`` with its interval, Welch's and Mann-Whitney's p.

    BCa bootstrap (both samples resampled independently) when both hold at least
    :data:`BOOTSTRAP_MIN_N` values, else Welch's t interval; nothing below ``minimum``.

    Returns
    -------
    dict
        ``n_a, n_b, difference, low, high, method, welch_p, mannwhitney_p``.
    """
    from scipy import stats

    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    na, nb = int(a.size), int(b.size)
    out = {"n_a": na, "n_b": nb,
           "difference": float(np.mean(a) - np.mean(b)) if na and nb else math.nan,
           "low": math.nan, "high": math.nan, "welch_p": math.nan, "mannwhitney_p": math.nan}
    if min(na, nb) < max(minimum, 2):
        return {**out, "method": _too_few(min(na, nb), minimum)}
    va, vb = np.var(a, ddof=1) / na, np.var(b, ddof=1) / nb
    if va + vb == 0:
        same = out["difference"] == 0
        return {**out, "low": out["difference"], "high": out["difference"],
                "welch_p": 1.0 if same else 0.0, "mannwhitney_p": 1.0 if same else 0.0,
                "method": "t"}
    out["welch_p"] = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    out["mannwhitney_p"] = float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)
    if min(na, nb) < BOOTSTRAP_MIN_N:
        dof = (va + vb) ** 2 / (va ** 2 / (na - 1) + vb ** 2 / (nb - 1))
        half = stats.t.ppf(0.5 + confidence / 2, dof) * math.sqrt(va + vb)
        return {**out, "low": float(out["difference"] - half),
                "high": float(out["difference"] + half), "method": "t"}

    def diff(x, y, axis=-1):
        return np.mean(x, axis=axis) - np.mean(y, axis=axis)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.bootstrap((a, b), diff, n_resamples=n_resamples,
                              confidence_level=confidence, method="BCa", vectorized=True,
                              rng=_rng(seed, key))
    return {**out, "low": float(res.confidence_interval.low),
            "high": float(res.confidence_interval.high), "method": "BCa"}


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
        ``source``, ``wall_kind``, ``n`` and per quantity ``<q>``, ``<q>_low``,
        ``<q>_high``, ``<q>_method`` (SI units).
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
        return (f"Intervals are {self.confidence:.0%} intervals of the mean. With at least "
                f"{BOOTSTRAP_MIN_N} circulations: bias-corrected and accelerated (BCa) "
                f"bootstrap, scipy.stats.bootstrap, {self.n_resamples} resamples, seed "
                f"{self.seed}; with {self.minimum} to {BOOTSTRAP_MIN_N - 1}: Student's t "
                f"interval (Welch's for a difference), since the bootstrap's intervals are "
                f"too narrow at small n. Below {self.minimum} circulations no interval and "
                f"no verdict are given (\"too few\"). A difference agrees when its interval "
                f"holds 0.")

    def console_lines(self) -> list[str]:
        """The summary as console text: the same numbers as the report's table."""
        lines = [f"per-circulation means, {self.confidence:.0%} intervals "
                 "(drift, displacement in mm; period in s):"]
        width = max([len(str(v)) for v in self.cases["short"]] + [4]) if len(self.cases) \
            else 4
        for r in self.cases.to_dict("records"):
            parts = [f"{name} " + fmt_quantity(q, r[q], r[q + "_low"], r[q + "_high"],
                                                r[q + "_method"])
                     for q, name in ((q, v[0]) for q, v in SUMMARY_QUANTITIES.items())]
            lines.append(f"  {r['short']:<{width}}  n = {r['n']:<4} " + "; ".join(parts))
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
        for q in SUMMARY_QUANTITIES:
            values = [] if g is None else g[q].to_numpy(float)
            r = mean_interval(values, confidence=confidence, n_resamples=n_resamples,
                              seed=seed, key=(1, *_label_key(label)),
                              minimum=minimum)
            row.update({q: r["mean"], f"{q}_low": r["low"], f"{q}_high": r["high"],
                        f"{q}_method": r["method"]})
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
                                    confidence=confidence, n_resamples=n_resamples,
                                    seed=seed, key=(2, *_label_key(a, b)),
                                    minimum=minimum)
            comp.append({"kind": pair["kind"], "a": a, "b": b, "short_a": labels[a],
                         "short_b": labels[b], "quantity": q, **r,
                         "verdict": _verdict(pair["kind"], labels[a], labels[b], q, r,
                                             confidence),
                         "conditions": "; ".join(words)})
    columns = ["kind", "a", "b", "short_a", "short_b", "quantity", "n_a", "n_b", "difference",
               "low", "high", "method", "welch_p", "mannwhitney_p", "verdict", "conditions"]
    return Summary(pd.DataFrame(rows), pd.DataFrame(comp, columns=columns), labels, minimum,
                   confidence, n_resamples, seed)
