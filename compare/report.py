"""Comparison reports: HTML (self-contained), Markdown, CSV tables and PNG figures.

:func:`build_report` takes the circulations of every case (:class:`compare.tracks.CaseData`)
and writes, into one directory::

    report.html                self-contained (Jinja2 template compare/templates/
                               report.html.j2): summary table, definitions, caveats,
                               details; figures embedded as base64 PNG
    report.md                  the same tables, figures linked
    summary.csv                per case: n, mean drift, displacement, period, intervals
    summary_comparisons.csv    smooth - rough, experiment - simulation: differences,
                               intervals, verdicts in words, other conditions that differ
    circulations.csv           every circulation of every track (status column)
    statistics.csv             per case, overall and binned by |x| and depth
    reference.csv              per case, starts near x = +-3 cm by the wall (paper's Fig. 11)
    comparisons.csv            smooth - rough and experiment - simulation differences
    agreement.csv              experiment - simulation only, with the verdicts
    fold_check.csv             x < 0 against x > 0 per case
    tracks.csv                 per track: samples, rate, fixed-bed share, counts by status
    fig_trajectories.png       top view of circulations aligned at their start (Fig. 8)
    fig_drift_vs_x.png         drift and displacement against start |x| (Figs. 11, 20)
    fig_drift_vs_depth.png     drift and displacement against start depth
    fig_periods.png            period distributions
    fig_classification.png     side view of one track per case: fixed bed, flowing layer, starts
    fig_drift_vs_conditions.png  mean drift, displacement against the conditions that vary
                               between cases (roughness, rpm, fill: Figs. 11, 20), if any
    fig_definitions.png        one model circulation: what drift and displacement measure

The summary (:mod:`compare.summary`) gives no interval and no verdict from fewer than
``min_circulations`` circulations; every interval of the report (summary, tables, figures)
is the block-bootstrap t interval of :func:`compare.stats.block_intervals` (time blocks of
each run, between-run scatter where a case has several runs), with its blocks and degrees
of freedom stated. Figures use matplotlib's constrained layout and short case labels
(``exp-smooth``, ``sim-rough``; the legend table maps them to the cases).

Figures are drawn on matplotlib's Agg canvas without pyplot (no display, no global
state, so reports can be built in threads, e.g. on a Dask worker).
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from tumblerlab._version import __version__

from . import stats
from .selection import StartSelection
from .summary import (MIN_CIRCULATIONS, SUMMARY_QUANTITIES, Summary, fmt_quantity,
                      summarize)
from .tracks import CaseData

__all__ = ["ReportOptions", "ReportResult", "build_report", "markdown_table"]


@dataclass(frozen=True)
class ReportOptions:
    """What the report selects and how it computes.

    Parameters
    ----------
    title : str
    abs_x_range_m, depth_range_m, wall_distance_range_m : (float, float), optional
        Only complete circulations starting within these ranges [m] enter the statistics
        and comparisons (figures against position show all): the fields of
        :class:`compare.StartSelection` (:attr:`start_selection`).
    x_bin_m, depth_bin_m : float
        Bin widths [m] of start ``|x|`` and start depth.
    n_resamples : int
        Bootstrap resamples.
    confidence : float
        Confidence level of every interval.
    segments_per_case : int
        Trajectory segments drawn per case.
    seed : int
        Seed of every random choice (resamples, drawn segments).
    reference_abs_x_range_m, reference_wall_distance_range_m : (float, float)
        The *reference starts* [m]: the paper's single-trajectory values (Figs. 11, 20,
        22) start at ``x = -0.03 m`` a few millimetres above the wall; the report
        tabulates the circulations starting in these ranges separately
        (:attr:`reference_selection`).
    min_circulations : int
        Fewest circulations a mean or a difference gets an interval and a verdict from
        (:data:`compare.summary.MIN_CIRCULATIONS`); fewer are shown as "too few".
    caveats : tuple of str
        Caveats of the caller (e.g. the demo's scale-down), put first among the report's.
    appendix : tuple of (title, text, pandas.DataFrame or None)
        Further sections, appended to the details.
    """

    title: str = "Per-circulation drift and displacement"
    abs_x_range_m: tuple | None = None
    depth_range_m: tuple | None = None
    wall_distance_range_m: tuple | None = None
    x_bin_m: float = 0.01
    depth_bin_m: float = 0.005
    n_resamples: int = 2000
    confidence: float = 0.95
    segments_per_case: int = 7
    seed: int = 0
    reference_abs_x_range_m: tuple = (0.025, 0.035)
    reference_wall_distance_range_m: tuple = (0.0, 0.004)
    min_circulations: int = MIN_CIRCULATIONS
    caveats: tuple = ()
    appendix: tuple = ()

    @property
    def start_selection(self) -> StartSelection:
        """The starts that enter the statistics (``abs_x_range_m``, ``depth_range_m``,
        ``wall_distance_range_m``), as a :class:`compare.StartSelection`."""
        return StartSelection(abs_x_range_m=self.abs_x_range_m,
                              depth_range_m=self.depth_range_m,
                              wall_distance_range_m=self.wall_distance_range_m)

    @property
    def reference_selection(self) -> StartSelection:
        """The reference starts, as a :class:`compare.StartSelection`."""
        return StartSelection(abs_x_range_m=self.reference_abs_x_range_m,
                              wall_distance_range_m=self.reference_wall_distance_range_m)


@dataclass
class ReportResult:
    """Paths written and the tables computed (``summary``: the report's summary table, the
    one draw that the console shows too)."""

    directory: Path
    files: list = field(default_factory=list)
    statistics: pd.DataFrame = field(default_factory=pd.DataFrame)
    comparisons: pd.DataFrame = field(default_factory=pd.DataFrame)
    fold: pd.DataFrame = field(default_factory=pd.DataFrame)
    summary: Summary | None = None


# ------------------------------------------------------------------ tables

def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{v:.{digits}g}"
    return str(v)


def markdown_table(df: pd.DataFrame) -> str:
    """A pandas table as GitHub Markdown (values formatted with 3 significant digits)."""
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in df.itertuples(index=False):
        lines.append("| " + " | ".join(_fmt(v).replace("|", "/") for v in row) + " |")
    return "\n".join(lines)




def _with_ci(mean, lo, hi, scale):
    if not math.isfinite(mean):
        return "–"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{mean * scale:.3g}"
    return f"{mean * scale:.3g} [{lo * scale:.3g}, {hi * scale:.3g}]"






def _reference_text(o):
    (x0, x1), (w0, w1) = o.reference_abs_x_range_m, o.reference_wall_distance_range_m
    return (f"Circulations starting at {x0 * 1e2:g} cm <= |x| <= {x1 * 1e2:g} cm and "
            f"{w0 * 1e3:g}-{w1 * 1e3:g} mm from the wall, where the paper reports single "
            "trajectories (Figs. 11, 20, 22: x = -0.03 m, 2-4 mm above the wall).")






# ------------------------------------------------------------------ figures

def _figure(size):
    """A figure on the Agg canvas, outside pyplot (no global state: thread-safe)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _colours(labels):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {lab: cmap(i % 10) for i, lab in enumerate(labels)}


def _fig_trajectories(data: CaseData, path: Path, names=None):
    names = names or {}
    labels = list(data.segments) or list(data.metadata)
    n = max(len(labels), 1)
    cols = min(n, 4)
    rows = int(math.ceil(n / cols))
    fig = _figure((3.4 * cols, 3.6 * rows))
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for ax, label in zip(axes.ravel(), labels):
        for t, p, x0 in data.segments.get(label, []):
            off_mm = (p[:, 0] - x0) * np.sign(x0 or 1.0) * 1e3
            line, = ax.plot(off_mm, p[:, 1] * 1e2, lw=0.9)
            ax.plot(off_mm[0], p[0, 1] * 1e2, "*", color=line.get_color(), ms=8)
            ax.plot(off_mm[-1], p[-1, 1] * 1e2, "s", mfc="none", color=line.get_color(), ms=6)
        ax.axvline(0, color="0.7", lw=0.6)
        ax.set_title(names.get(label, label), fontsize=9)
        ax.set_xlabel("poleward offset (mm)")
        ax.set_ylabel("y (cm)")
    fig.suptitle("Top view of single circulations, aligned at their start (star); "
                 "end = square", fontsize=9)
    for ax, label in zip(axes.ravel(), labels):
        if not data.segments.get(label):
            ax.text(0.5, 0.5, "no complete circulation", ha="center", va="center",
                    fontsize=8, color="0.4", transform=ax.transAxes)
    fig.savefig(path, dpi=110)


def _fig_against(circ: pd.DataFrame, table: pd.DataFrame, binning: str, column: str,
                 xlabel: str, path: Path, colours, names=None):
    names = names or {}
    fig = _figure((10, 4))
    axes = fig.subplots(1, 2)
    for ax, q in zip(axes, ("drift_m", "displacement_m")):
        name, unit, scale = stats.QUANTITIES[q]
        n_cases = max(circ["case"].nunique(), 1)
        for k, (case, group) in enumerate(circ.groupby("case", sort=False)):
            c = colours.get(case)
            alpha = 0.5 if len(group) < 300 else 0.15
            ax.plot(group[column] * 1e2, group[q] * scale, ".", ms=2.5, alpha=alpha, color=c)
            b = table[(table["case"] == case) & (table["binning"] == binning)
                      & (table["quantity"] == q)] if len(table) else table
            if len(b):
                width = (b["bin_high_m"] - b["bin_low_m"]).to_numpy() * 1e2
                dodge = (k - (n_cases - 1) / 2) * 0.08 * width / n_cases
                mid = 0.5 * (b["bin_low_m"] + b["bin_high_m"]).to_numpy() * 1e2 + dodge
                m = b["mean"] * scale
                err = np.vstack([(b["mean"] - b["mean_ci_low"]) * scale,
                                 (b["mean_ci_high"] - b["mean"]) * scale])
                err = np.where(np.isfinite(err), err, 0.0)
                ax.errorbar(mid, m, yerr=err, fmt="o-", ms=4, capsize=3, color=c,
                            label=names.get(case, case))
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"{name} per circulation ({unit}, poleward +)")
        ax.set_title(f"{name}: bin means with block-bootstrap CI", fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(fontsize=7)
    fig.savefig(path, dpi=110)


def _fig_periods(circ: pd.DataFrame, path: Path, colours, names=None):
    names = names or {}
    fig = _figure((6, 4))
    ax = fig.subplots()
    values = circ["period_s"].to_numpy(float)
    values = values[np.isfinite(values)]
    if values.size:
        lo, hi = float(np.min(values)), float(np.max(values))
        n_bins = int(np.clip(np.sqrt(values.size / max(circ["case"].nunique(), 1)), 8, 40))
        bins = np.linspace(lo, hi + 1e-9, n_bins + 1)
        for case, group in circ.groupby("case", sort=False):
            ax.hist(group["period_s"], bins=bins, histtype="step", density=True, lw=1.4,
                    color=colours.get(case),
                    label=f"{names.get(case, case)} (median {group['period_s'].median():.3g} s)")
        ax.legend(fontsize=7)
    ax.set_xlabel("circulation period (s)")
    ax.set_ylabel("probability density (1/s)")
    fig.savefig(path, dpi=110)


def _fig_classification(data: CaseData, path: Path, names=None):
    names = names or {}
    labels = list(data.examples)
    n = len(labels)
    cols = min(n, 4)
    rows = int(math.ceil(n / cols))
    fig = _figure((3.4 * cols, 3.5 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for ax, label in zip(axes.ravel(), labels):
        name, res = data.examples[label]
        p, bed = res.positions_m, res.is_bed
        radius = data.metadata[label].tumbler_radius_m
        ax.plot(p[bed, 1] * 1e2, p[bed, 2] * 1e2, ".", ms=1.5, color="tab:blue",
                label="fixed bed")
        ax.plot(p[~bed, 1] * 1e2, p[~bed, 2] * 1e2, ".", ms=1.5, color="tab:orange",
                label="flowing layer")
        starts = res.table
        ax.plot(starts["start_y_m"] * 1e2, starts["start_z_m"] * 1e2, "k*", ms=6,
                label="starts")
        th = np.linspace(0, 2 * np.pi, 200)
        ax.plot(radius * 1e2 * np.cos(th), radius * 1e2 * np.sin(th), color="0.7", lw=0.6)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{names.get(label, label)}: track '{name}'\n"
                     f"bed tolerance {res.bed_tolerance_m_s * 1e3:.3g} mm/s", fontsize=8)
        ax.set_xlabel("y (cm)")
        ax.set_ylabel("z (cm)")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker="o", ms=4, color="tab:blue", label="fixed bed"),
               Line2D([], [], ls="", marker="o", ms=4, color="tab:orange",
                      label="flowing layer"),
               Line2D([], [], ls="", marker="*", ms=6, color="k", label="starts")]
    axes.ravel()[0].legend(handles=handles, fontsize=6, loc="upper left")
    fig.savefig(path, dpi=110)


#: Case conditions a figure can be drawn against: metadata field -> (name, unit, scale).
_CONDITIONS = {
    "wall_particle_diameter_m": ("wall roughness (wall-particle diameter)", "mm", 1e3),
    "omega_rad_s": ("rotation rate", "rpm", 60 / (2 * np.pi)),
    "fill_fraction": ("fill", "%", 100.0),
    "tracer_diameter_m": ("tracer diameter", "mm", 1e3),
}


def _varying_conditions(metadata: dict) -> list:
    """The conditions of :data:`_CONDITIONS` that take several values among the cases."""
    out = []
    for field_name in _CONDITIONS:
        values = {round(float(getattr(m, field_name)), 9) for m in metadata.values()}
        if len(values) > 1:
            out.append(field_name)
    return out


def _fig_conditions(summary: pd.DataFrame, metadata: dict, varying: list, path: Path):
    """Drift and displacement means against each varying condition (one row each)."""
    fig = _figure((10, 3.6 * len(varying)))
    axes = fig.subplots(len(varying), 2, squeeze=False)
    for row, cond in zip(axes, varying):
        cname, cunit, cscale = _CONDITIONS[cond]
        others = [c for c in ("source", "wall_kind", *_CONDITIONS) if c != cond
                  and not (cond == "wall_particle_diameter_m" and c == "wall_kind")]
        groups: dict = {}
        for label, meta in metadata.items():
            key = tuple(round(float(getattr(meta, c)), 9) if c in _CONDITIONS
                        else getattr(meta, c) for c in others)
            groups.setdefault(key, []).append(label)
        for ax, q in zip(row, ("drift_m", "displacement_m")):
            name, unit, scale = stats.QUANTITIES[q]
            for key, labels in groups.items():
                pts = []
                for label in labels:
                    r = summary[(summary["case"] == label) & (summary["quantity"] == q)]
                    if len(r):
                        r = r.iloc[0]
                        pts.append((getattr(metadata[label], cond) * cscale, r["mean"],
                                    r["mean_ci_low"], r["mean_ci_high"]))
                if not pts:
                    continue
                pts.sort()
                xs, m, lo, hi = (np.array(v, float) for v in zip(*pts))
                err = np.vstack([m - lo, hi - m]) * scale
                err = np.where(np.isfinite(err), err, 0.0)
                meta0 = metadata[labels[0]]
                tag = ", ".join(str(meta0.source if c == "source" else
                                    meta0.wall_kind if c == "wall_kind" else
                                    f"{getattr(meta0, c) * _CONDITIONS[c][2]:.3g}"
                                    f" {_CONDITIONS[c][1]}")
                                for c in others[:3])
                ax.errorbar(xs, m * scale, yerr=err, fmt="o-", capsize=3, ms=4, label=tag)
            ax.axhline(0, color="0.6", lw=0.6)
            ax.set_xlabel(f"{cname} ({cunit})")
            ax.set_ylabel(f"mean {name} ({unit}, poleward +)")
        handles, _ = row[0].get_legend_handles_labels()
        if handles:
            row[0].legend(fontsize=7)
    fig.savefig(path, dpi=110)


# ------------------------------------------------------------------ the report

def _selection_text(o: ReportOptions) -> str:
    return o.start_selection.describe()


def _complete_in(circ: pd.DataFrame, selection: StartSelection) -> pd.DataFrame:
    """Complete circulations of ``circ`` whose start ``selection`` keeps."""
    return selection.select(circ[circ["status"] == "complete"])


def build_report(data: CaseData, out_dir, options: ReportOptions | None = None) -> ReportResult:
    """Write the comparison report of ``data`` into ``out_dir`` (created if needed).

    Parameters
    ----------
    data : CaseData
        From :func:`compare.tracks.load_circulations`.
    out_dir : str or Path
    options : ReportOptions, optional

    Returns
    -------
    ReportResult
    """
    o = options or ReportOptions()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(o.seed)
    res = ReportResult(out)

    def save_csv(df, name):
        df.to_csv(out / name, index=False)
        res.files.append(out / name)

    selected = _complete_in(data.circulations, o.start_selection) \
        if len(data.circulations) else data.circulations
    table = stats.case_statistics(selected, x_bin_m=o.x_bin_m, depth_bin_m=o.depth_bin_m,
                                  n_resamples=o.n_resamples, confidence=o.confidence, rng=rng)
    pairs = stats.pair_cases(data.metadata)
    comp = stats.compare_pairs(selected, pairs, n_resamples=o.n_resamples,
                               confidence=o.confidence, rng=rng) if len(selected) \
        else pd.DataFrame()
    fold = stats.fold_check(selected, n_resamples=o.n_resamples, confidence=o.confidence,
                            rng=rng) if len(selected) else pd.DataFrame()
    res.statistics, res.comparisons, res.fold = table, comp, fold
    summ = summarize(selected, data.metadata, pairs, confidence=o.confidence,
                     n_resamples=o.n_resamples, seed=o.seed, minimum=o.min_circulations)
    res.summary = summ

    ref_sel = _complete_in(data.circulations, o.reference_selection) \
        if len(data.circulations) else data.circulations
    reference = stats.case_statistics(ref_sel, binned=False, n_resamples=o.n_resamples,
                                      confidence=o.confidence, rng=rng)
    save_csv(reference, "reference.csv")
    save_csv(data.circulations, "circulations.csv")
    save_csv(table, "statistics.csv")
    save_csv(comp, "comparisons.csv")
    agreement = comp[comp["kind"] == "experiment - simulation"] if len(comp) else comp
    save_csv(agreement, "agreement.csv")
    save_csv(fold, "fold_check.csv")
    save_csv(data.tracks, "tracks.csv")
    save_csv(summ.cases, "summary.csv")
    save_csv(summ.comparisons, "summary_comparisons.csv")

    complete = data.complete if len(data.circulations) else data.circulations
    colours = _colours(list(data.metadata))
    short = summ.labels
    figures = [
        ("fig_trajectories.png", "Single circulations, top view (x along the axis, y "
         "horizontal across it), shifted to a common start; like the paper's Fig. 8.",
         lambda p: _fig_trajectories(data, p, short)),
        ("fig_drift_vs_x.png", "Drift and displacement per circulation against start |x| "
         "(points: circulations; markers: bin means with bootstrap CI).",
         lambda p: _fig_against(complete, table, "abs_x", "start_abs_x_m",
                                "start |x| (cm)", p, colours, short)),
        ("fig_drift_vs_depth.png", "Drift and displacement against start depth below the "
         "free surface.",
         lambda p: _fig_against(complete, table, "depth", "start_depth_m",
                                "start depth below the free surface (cm)", p, colours,
                                short)),
        ("fig_periods.png", "Distributions of the circulation period.",
         lambda p: _fig_periods(complete, p, colours, short)),
    ]
    if data.examples:
        figures.append((
            "fig_classification.png",
            "Side view (along the axis) of one track per case: samples classed fixed bed "
            "(moving as the solid body within the tolerance) and flowing layer, and the "
            "starts directly below the axis.",
            lambda p: _fig_classification(data, p, short)))
    varying = _varying_conditions(data.metadata)
    if varying:
        use_ref = len(reference) > 0
        summary = reference if use_ref else table[table["binning"] == "all"]
        which = "the reference starts" if use_ref else "all selected starts"
        names = ", ".join(_CONDITIONS[c][0] for c in varying)
        figures.append((
            "fig_drift_vs_conditions.png",
            f"Mean drift and displacement (with bootstrap CI) of {which} against the "
            f"conditions that vary between cases ({names}); like Figs. 11 and 20.",
            lambda p: _fig_conditions(summary, data.metadata, varying, p)))
    for name, _, draw in figures:
        draw(out / name)
        res.files.append(out / name)

    defs = out / "fig_definitions.png"
    _fig_definitions(defs)
    res.files.append(defs)

    sections = _detail_sections(data, o, summ, table, reference, fold)
    caveats = _caveats(data, o, summ)
    md = _markdown(o, summ, caveats, sections, figures, data)
    (out / "report.md").write_text(md)
    res.files.append(out / "report.md")
    (out / "report.html").write_text(_html(o, summ, caveats, sections, figures, out, data))
    res.files.append(out / "report.html")
    return res


# ------------------------------------------------------------------ summary and sections

def _summary_display(summ: Summary) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The summary's two tables for display: cases, then the compared pairs."""
    rows = []
    for r in summ.cases.to_dict("records"):
        row = {"case": r["short"], "n": r["n"]}
        methods = set()
        for q, (name, unit, scale) in SUMMARY_QUANTITIES.items():
            row[f"{name} ({unit})"] = fmt_quantity(q, r[q], r[f"{q}_low"], r[f"{q}_high"],
                                                   r[f"{q}_method"])
            methods.add(r[f"{q}_method"])
        row["interval"] = _interval_words(r, methods)
        rows.append(row)
    cases = pd.DataFrame(rows)
    rows = []
    comp = summ.comparisons
    for kind in ("smooth - rough", "experiment - simulation"):
        part = comp[comp["kind"] == kind] if len(comp) else comp
        for (a, b), group in part.groupby(["short_a", "short_b"], sort=False):
            row = {"comparison": f"{a} minus {b}",
                   "kind": "smooth against rough" if kind == "smooth - rough"
                   else "experiment against simulation",
                   "n": f"{group['n_a'].iat[0]} / {group['n_b'].iat[0]}"}
            for r in group.to_dict("records"):
                name, unit, scale = SUMMARY_QUANTITIES[r["quantity"]]
                cell = r["verdict"] if r["method"].startswith("too few") else \
                    f"{fmt_quantity(r['quantity'], r['difference'], r['low'], r['high'], difference=True)}: " \
                    f"{r['verdict']}"
                row[f"{name} ({unit})"] = cell
            row["other conditions that differ"] = group["conditions"].iat[0] or "none"
            rows.append(row)
    return cases, pd.DataFrame(rows)


def _interval_words(r: dict, methods: set) -> str:
    """The interval's kind, blocks, runs and degrees of freedom, in words."""
    if all(m.startswith("too few") for m in methods):
        return sorted(methods)[0]
    dof = r.get("drift_m_dof", math.nan)
    how = "; ".join(sorted(m for m in methods if not m.startswith("too few")))
    return (f"{how}: {r.get('blocks', 0)} blocks of {r.get('block_s', math.nan):.3g} s, "
            f"{r.get('runs', 1)} run(s), dof {dof:.3g}")


def _legend(data: CaseData, summ: Summary) -> pd.DataFrame:
    rows = []
    for label, meta in data.metadata.items():
        wall = "smooth wall" if meta.wall_kind == "smooth" else \
            f"rough wall of {meta.wall_particle_diameter_m * 1e3:.1f} mm beads"
        rows.append({"label": summ.labels[label], "case": label,
                     "conditions": f"{meta.source}, {wall}, tumbler radius "
                                   f"{meta.tumbler_radius_m * 1e3:.1f} mm, fill "
                                   f"{meta.fill_fraction:.0%}, {meta.omega_rpm:.3g} rpm "
                                   f"({meta.omega_rad_s:.3g} rad/s), bed beads "
                                   f"{meta.bed_particle_diameter_m * 1e3:.1f} mm "
                                   f"({meta.bed_particle_density_kg_m3:.0f} kg/m³), tracer "
                                   f"{meta.tracer_diameter_m * 1e3:.1f} mm "
                                   f"({meta.tracer_density_kg_m3:.0f} kg/m³)"})
    return pd.DataFrame(rows)


#: The definitions at the top of the report (d'Ortona et al. 2015, Sec. III).
DEFINITIONS = (
    ("circulation", "The tracer's path from one passage directly below the rotation axis "
     "in the fixed bed (the start, where it turns with the tumbler as a solid body) up to "
     "the free surface, down the flowing layer and back into the bed, to the next passage "
     "below the axis."),
    ("drift", "The axial distance between the start of a circulation and the start of the "
     "next: x at the next start minus x at this start, positive poleward (away from the "
     "equator x = 0). The paper's measure of the net axial transport per circulation."),
    ("displacement", "The largest axial offset from the start during the circulation, "
     "signed (positive poleward): how far the path curves in the flowing layer, even when "
     "it returns to the same |x| (zero drift)."),
    ("period", "Time between two starts."),
    ("fixed bed, flowing layer", "A sample is in the fixed bed when its speed relative to "
     "the solid-body rotation omega x r is below the tolerance (default 0.2 omega R); every "
     "other sample is in the flowing layer."),
)


def _caveats(data: CaseData, o: ReportOptions, summ: Summary) -> list[str]:
    """What the numbers do not say, most important first."""
    out = list(o.caveats)
    comp = summ.comparisons
    exp_sim = comp[comp["kind"] == "experiment - simulation"] if len(comp) else comp
    if not len(exp_sim):
        out.append("This is not a validation: no experiment case has a matching simulation "
                   "case, so the report only describes and compares cases.")
    else:
        for (a, b), g in exp_sim.groupby(["short_a", "short_b"], sort=False):
            if g["conditions"].iat[0]:
                out.append(f"{a} against {b} is not a validation: other conditions differ "
                           f"({g['conditions'].iat[0]}), so a difference mixes the tool's "
                           f"error with the change of conditions.")
    out.append("\"agree\" means that the difference's interval holds 0: the data cannot tell "
               "the cases apart at this number of circulations, not that they are equal.")
    few = [f"{r['short']} (n = {r['n']})" for r in summ.cases.to_dict("records")
           if r["n"] < summ.minimum]
    if few:
        out.append(f"Too few circulations for an interval or a verdict (fewer than "
                   f"{summ.minimum}): " + ", ".join(few) + ".")
    out.append("Successive circulations of one tracer are correlated, and the tagged "
               "particles of one simulation share one realisation of the flow: the intervals "
               "resample time blocks, not circulations, so they include the scatter within a "
               "run on time scales up to the block length. With a single run per case they "
               "cannot include a scatter between initial beds that persists over the whole "
               "run; only several runs (files) of a case measure that.")
    out.append("Drift and displacement are folded about the equator (poleward positive, "
               "starts binned by |x|), which assumes mirror symmetry; the fold check in the "
               "details tests it.")
    return out


def _too_few_or(n, minimum, text):
    return f"too few (n = {n} < {minimum})" if n < minimum else text


def _detail_sections(data, o, summ, table, reference, fold):
    """(title, text, table) of the details, in order."""
    names = summ.labels
    minimum = summ.minimum
    rows = []
    overall = table[table["binning"] == "all"] if len(table) else table
    counts = data.circulations.groupby(["case", "status"]).size().unstack(fill_value=0) \
        if len(data.circulations) else pd.DataFrame()
    for case in data.metadata:
        c = dict(counts.loc[case]) if case in counts.index else {}
        row = {"case": names[case], "complete": int(c.get("complete", 0)),
               "left out": int(sum(v for k, v in c.items() if k != "complete"))}
        for q, (name, unit, scale) in SUMMARY_QUANTITIES.items():
            sel = overall[(overall["case"] == case) & (overall["quantity"] == q)] \
                if len(overall) else overall
            if len(sel):
                r = sel.iloc[0]
                row[f"{name} median ({unit})"] = _fmt(r["median"] * scale)
                row[f"{name} std ({unit})"] = _fmt(r["std"] * scale)
        rows.append(row)
    overview = pd.DataFrame(rows)

    ref_rows = []
    if len(reference):
        for case, group in reference.groupby("case", sort=False):
            row = {"case": names.get(case, case)}
            for r in group.to_dict("records"):
                name, unit, scale = SUMMARY_QUANTITIES[r["quantity"]]
                row["n"] = int(r["count"])
                row[f"{name} mean ({unit})"] = _too_few_or(
                    int(r["count"]), minimum, _with_ci(r["mean"], r["mean_ci_low"],
                                                       r["mean_ci_high"], scale))
            ref_rows.append(row)
    ref_disp = pd.DataFrame(ref_rows)

    def pairs_display(kind):
        comp = summ.comparisons
        part = comp[comp["kind"] == kind] if len(comp) else comp
        out = []
        for r in part.to_dict("records"):
            name, unit, scale = SUMMARY_QUANTITIES[r["quantity"]]
            few = r["method"].startswith("too few")
            out.append({"a": r["short_a"], "b": r["short_b"], "quantity": name,
                        "a minus b": "–" if few else
                        fmt_quantity(r["quantity"], r["difference"], r["low"], r["high"],
                                     difference=True) + f" {unit}",
                        "interval": r["method"], "n a / n b": f"{r['n_a']} / {r['n_b']}",
                        "dof": _fmt(r["dof"], 3), "p (block t)": _fmt(r["p"], 2),
                        "Welch p (independent)": _fmt(r["welch_p"], 2),
                        "verdict": r["verdict"]})
        return pd.DataFrame(out)

    fold_rows = []
    for r in (fold.to_dict("records") if len(fold) else []):
        name, unit, scale = SUMMARY_QUANTITIES[r["quantity"]]
        few = min(r["n_a"], r["n_b"]) < minimum
        consistent = (f"too few (n = {min(r['n_a'], r['n_b'])} < {minimum})" if few else
                      "–" if not math.isfinite(r["ci_low"]) else
                      "consistent" if r["ci_low"] <= 0 <= r["ci_high"] else "asymmetric")
        fold_rows.append({"case": names.get(r["case"], r["case"]), "quantity": name,
                          "x<0 minus x>0": "–" if few else _with_ci(
                              r["difference"], r["ci_low"], r["ci_high"], scale) + f" {unit}",
                          "n x<0 / n x>0": f"{r['n_a']} / {r['n_b']}",
                          "p (block t)": _fmt(r["p"], 2), "folding": consistent})
    method = ("A circulation runs from one passage directly below the rotation axis in the "
              "fixed bed to the next. Depth is measured vertically at y = 0 from the flat "
              "free surface at the fill level; distance from the wall is R - |r|. Partial "
              "circulations and those with gaps are listed in circulations.csv with their "
              "status and left out of the statistics. " + summ.method_text() +
              f" Binned values (statistics.csv, figures), the reference starts and the fold "
              f"check use the same block-bootstrap intervals ({o.n_resamples} resamples, "
              f"seed {o.seed}; their columns blocks, runs, dof); Welch t and Mann-Whitney U "
              "p values, which treat circulations as independent, are listed for reference "
              "only.")
    exp_sim, smooth_rough = pairs_display("experiment - simulation"), \
        pairs_display("smooth - rough")
    return [
        ("Method", method + f" Statistics use {_selection_text(o)}.", None),
        ("Per-case counts and spread", "Complete circulations used and left out; medians "
         "and standard deviations (means with intervals: the summary).", overview),
        ("Reference starts", _reference_text(o) if len(ref_disp) else
         _reference_text(o) + " No circulation starts there.", ref_disp),
        ("Experiment against simulation", "Difference experiment minus simulation."
         if len(exp_sim) else "No experiment case has a matching simulation case.", exp_sim),
        ("Smooth against rough", "Difference smooth wall minus rough wall." if
         len(smooth_rough) else "No smooth/rough pair with otherwise equal conditions.",
         smooth_rough),
        ("Folding about the equator", "Starts at x < 0 against starts at x > 0 per case.",
         pd.DataFrame(fold_rows)),
        *o.appendix,
    ]


def _summary_intro(o, summ):
    return (f"Per-circulation means with {o.confidence:.0%} intervals, per case and for the "
            f"compared pairs (a minus b); each difference's verdict in words. Lengths in mm, "
            f"periods in s; no interval or verdict from fewer than {summ.minimum} "
            f"circulations.")


def _markdown(o, summ, caveats, sections, figures, data):
    cases, pairs = _summary_display(summ)
    lines = [f"# {o.title}", "", f"tumblerlab {__version__}", "", "## Summary", "",
             _summary_intro(o, summ), "", markdown_table(cases), ""]
    if len(pairs):
        lines += [markdown_table(pairs), ""]
    lines += [summ.method_text(), "", "Case labels:", "", markdown_table(_legend(data, summ)),
              "", "## Definitions", ""]
    lines += [f"- **{term}**: {text}" for term, text in DEFINITIONS]
    lines += ["", "![definitions](fig_definitions.png)", "", _DEFINITIONS_CAPTION, "",
              "## Caveats", ""]
    lines += [f"- {c}" for c in caveats]
    if data.warnings:
        lines += ["", "Tracks that look wrong:", ""] + [f"- {w}" for w in data.warnings]
    lines += ["", "## Details", ""]
    for title, text, table in sections:
        lines += [f"### {title}", "", text, ""]
        if table is not None and len(table):
            lines += [markdown_table(table), ""]
    lines += ["### Figures", ""]
    for name, caption, _ in figures:
        lines += [f"![{caption}]({name})", "", caption, ""]
    return "\n".join(lines)


def _df_html(df, cls=""):
    if df is None or not len(df):
        return ""
    return df.to_html(index=False, border=0, classes=cls or None, na_rep="–", escape=True,
                      float_format=lambda v: f"{v:.3g}")


def _template():
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("compare", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"]),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    return env.get_template("report.html.j2")


def _png64(path):
    return base64.b64encode(Path(path).read_bytes()).decode()


def _html(o, summ, caveats, sections, figures, out, data):
    cases, pairs = _summary_display(summ)
    return _template().render(
        title=o.title, version=__version__, selection=_selection_text(o),
        summary_intro=_summary_intro(o, summ),
        summary_cases_html=_df_html(cases, "summary"),
        summary_comparisons_html=_df_html(pairs, "summary"),
        method_text=summ.method_text(), legend_html=_df_html(_legend(data, summ)),
        definitions=DEFINITIONS, definitions_png=_png64(out / "fig_definitions.png"),
        definitions_caption=_DEFINITIONS_CAPTION, caveats=caveats, warnings=data.warnings,
        sections=[{"title": t, "text": x, "table_html": _df_html(tb)} for t, x, tb in sections],
        figures=[{"name": n, "caption": c, "png": _png64(out / n)} for n, c, _ in figures])


_DEFINITIONS_CAPTION = (
    "One circulation of a model tracer (kinematic model, compare.kinematic). Left: side view "
    "along the axis, fixed bed (blue) and flowing layer (orange); the star is the start, "
    "directly below the axis. Right: the axial offset from the start against time; drift is "
    "the offset at the next start, displacement the largest offset on the way.")


def _fig_definitions(path: Path):
    """The definitions figure: one kinematic circulation, side view and axial offset."""
    from .circulations import CirculationOptions, track_circulations
    from .kinematic import kinematic_track

    k = kinematic_track(1, drift_m=3e-3, curvature_m=7e-3, sample_rate_hz=200.0,
                        trailing_fraction=0.05, lead_in_rad=0.05)
    res = track_circulations(k.to_track(), CirculationOptions())
    row = res.table[res.table["status"] == "complete"].iloc[0]
    p, bed, t = res.positions_m, res.is_bed, res.t_s
    radius = k.to_track().meta.tumbler_radius_m
    fig = _figure((8.0, 3.2))
    ax1, ax2 = fig.subplots(1, 2, width_ratios=(1, 1.4))
    th = np.linspace(0, 2 * np.pi, 200)
    ax1.plot(radius * 1e3 * np.cos(th), radius * 1e3 * np.sin(th), color="0.6", lw=0.8)
    ax1.plot(p[bed, 1] * 1e3, p[bed, 2] * 1e3, ".", ms=1.5, color="tab:blue")
    ax1.plot(p[~bed, 1] * 1e3, p[~bed, 2] * 1e3, ".", ms=1.5, color="tab:orange")
    ax1.plot(row["start_y_m"] * 1e3, row["start_z_m"] * 1e3, "k*", ms=9)
    ax1.plot([0], [0], "k+", ms=8)
    ax1.set_aspect("equal")
    ax1.set_xlabel("y (mm)")
    ax1.set_ylabel("z (mm)")
    ax1.set_title("side view: circulation", fontsize=9)
    sign = np.sign(row["start_x_m"]) or 1.0
    inside = (t >= row["start_time_s"]) & (t <= row["start_time_s"] + row["period_s"])
    off = (p[inside, 0] - row["start_x_m"]) * sign * 1e3
    tt = t[inside] - row["start_time_s"]
    layer = ~bed[inside]
    ax2.plot(tt, off, color="0.3", lw=1.0)
    ax2.plot(tt[layer], off[layer], ".", ms=2, color="tab:orange")
    ax2.axhline(0, color="0.7", lw=0.6)
    drift, disp = row["drift_m"] * 1e3, row["displacement_m"] * 1e3
    t_end = row["period_s"]
    ax2.annotate("", xy=(t_end, drift), xytext=(t_end, 0),
                 arrowprops=dict(arrowstyle="<->", color="tab:green"))
    ax2.text(t_end * 0.98, drift / 2, f"drift {drift:.1f} mm", color="tab:green",
             ha="right", va="center", fontsize=8)
    t_disp = tt[int(np.argmax(np.abs(off)))]
    ax2.annotate("", xy=(t_disp, disp), xytext=(t_disp, 0),
                 arrowprops=dict(arrowstyle="<->", color="tab:red"))
    ax2.text(t_disp * 0.97, disp * 0.5, f"displacement\n{disp:.1f} mm", color="tab:red",
             ha="right", va="center", fontsize=8)
    ax2.set_xlabel("time since the start (s)")
    ax2.set_ylabel("poleward offset from start (mm)")
    ax2.set_title("axial offset during the circulation", fontsize=9)
    fig.savefig(path, dpi=110)
