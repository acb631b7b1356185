"""Comparison reports: HTML (self-contained), Markdown, CSV tables and PNG figures.

:func:`build_report` takes the circulations of every case (:class:`compare.tracks.CaseData`)
and writes, into one directory::

    report.html                self-contained: figures embedded as base64 PNG
    report.md                  the same tables, figures linked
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

Figures are drawn on matplotlib's Agg canvas without pyplot (no display, no global
state, so reports can be built in threads, e.g. on a Dask worker).
"""

from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from tumblerlab._version import __version__

from . import stats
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
        and comparisons (figures against position show all).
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
        tabulates the circulations starting in these ranges separately.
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


@dataclass
class ReportResult:
    """Paths written and the tables computed."""

    directory: Path
    files: list = field(default_factory=list)
    statistics: pd.DataFrame = field(default_factory=pd.DataFrame)
    comparisons: pd.DataFrame = field(default_factory=pd.DataFrame)
    fold: pd.DataFrame = field(default_factory=pd.DataFrame)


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


def _html_table(df: pd.DataFrame) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>"
                   for row in df.itertuples(index=False))
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _with_ci(mean, lo, hi, scale):
    if not math.isfinite(mean):
        return "–"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{mean * scale:.3g}"
    return f"{mean * scale:.3g} [{lo * scale:.3g}, {hi * scale:.3g}]"


def _overview(table: pd.DataFrame, data: CaseData, confidence) -> pd.DataFrame:
    """One row per case: counts and the overall statistics with intervals."""
    rows = []
    overall = table[table["binning"] == "all"] if len(table) else table
    counts = data.circulations.groupby(["case", "status"]).size().unstack(fill_value=0) \
        if len(data.circulations) else pd.DataFrame()
    for case, meta in data.metadata.items():
        row = {"case": case, "source": meta.source,
               "wall": meta.wall_kind if meta.wall_kind == "smooth"
               else f"rough {meta.wall_particle_diameter_m * 1e3:g} mm",
               "fill": f"{meta.fill_fraction:.0%}", "rpm": f"{meta.omega_rpm:.3g}"}
        c = counts.loc[case] if case in counts.index else {}
        row["complete"] = int(c.get("complete", 0)) if len(c) else 0
        row["left out"] = int(sum(v for k, v in dict(c).items() if k != "complete")) \
            if len(c) else 0
        for q, (name, unit, scale) in stats.QUANTITIES.items():
            sel = overall[(overall["case"] == case) & (overall["quantity"] == q)] \
                if len(overall) else overall
            if len(sel):
                r = sel.iloc[0]
                row["n used"] = int(r["count"])
                row[f"{name} mean [{confidence:.0%} CI] ({unit})"] = _with_ci(
                    r["mean"], r["mean_ci_low"], r["mean_ci_high"], scale)
                row[f"{name} median ({unit})"] = _fmt(r["median"] * scale)
                row[f"{name} std ({unit})"] = _fmt(r["std"] * scale)
        rows.append(row)
    return pd.DataFrame(rows)


def _comparison_display(comp: pd.DataFrame) -> pd.DataFrame:
    if comp.empty:
        return comp
    rows = []
    for r in comp.to_dict("records"):
        name, unit, scale = stats.QUANTITIES[r["quantity"]]
        rows.append({"comparison": r["kind"], "a": r["a"], "b": r["b"], "quantity": name,
                     "a - b [CI]": _with_ci(r["difference"], r["ci_low"], r["ci_high"],
                                            scale) + f" {unit}",
                     "n a / n b": f"{r['n_a']} / {r['n_b']}",
                     "Welch p": _fmt(r["welch_p"], 2), "Mann-Whitney p": _fmt(r["mannwhitney_p"], 2),
                     "verdict": r["verdict"] + (f" ({r['note']})" if r.get("note") else "")})
    return pd.DataFrame(rows)


def _reference_text(o):
    (x0, x1), (w0, w1) = o.reference_abs_x_range_m, o.reference_wall_distance_range_m
    return (f"Circulations starting at {x0 * 1e2:g} cm <= |x| <= {x1 * 1e2:g} cm and "
            f"{w0 * 1e3:g}-{w1 * 1e3:g} mm from the wall, where the paper reports single "
            "trajectories (Figs. 11, 20, 22: x = -0.03 m, 2-4 mm above the wall).")


def _reference_display(reference: pd.DataFrame, confidence) -> pd.DataFrame:
    rows = []
    if reference.empty:
        return pd.DataFrame(rows)
    for case, group in reference.groupby("case", sort=False):
        row = {"case": case}
        for r in group.to_dict("records"):
            name, unit, scale = stats.QUANTITIES[r["quantity"]]
            row["n"] = r["count"]
            row[f"{name} mean [{confidence:.0%} CI]"] = _with_ci(
                r["mean"], r["mean_ci_low"], r["mean_ci_high"], scale) + f" {unit}"
        rows.append(row)
    return pd.DataFrame(rows)


def _fold_display(fold: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for r in fold.to_dict("records"):
        name, unit, scale = stats.QUANTITIES[r["quantity"]]
        consistent = ("–" if not math.isfinite(r["welch_p"]) else
                      "consistent" if r["ci_low"] <= 0 <= r["ci_high"] else "asymmetric")
        rows.append({"case": r["case"], "quantity": name,
                     "x<0 minus x>0 [CI]": _with_ci(r["difference"], r["ci_low"],
                                                    r["ci_high"], scale) + f" {unit}",
                     "n x<0 / n x>0": f"{r['n_a']} / {r['n_b']}",
                     "Welch p": _fmt(r["welch_p"], 2), "folding": consistent})
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ figures

def _figure(size):
    """A figure on the Agg canvas, outside pyplot (no global state: thread-safe)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def _colours(labels):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {lab: cmap(i % 10) for i, lab in enumerate(labels)}


def _fig_trajectories(data: CaseData, path: Path):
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
        ax.set_title(label, fontsize=8)
        ax.set_xlabel("poleward offset from start (mm)")
        ax.set_ylabel("y (cm)")
    fig.suptitle("Top view of single circulations, aligned at their start (star); "
                 "end = square", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _fig_against(circ: pd.DataFrame, table: pd.DataFrame, binning: str, column: str,
                 xlabel: str, path: Path, colours):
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
                ax.errorbar(mid, m, yerr=err, fmt="o-", ms=4, capsize=3, color=c, label=case)
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"{name} per circulation ({unit}, poleward +)")
        ax.set_title(f"{name}: bin means with bootstrap CI", fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _fig_periods(circ: pd.DataFrame, path: Path, colours):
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
                    label=f"{case} (median {group['period_s'].median():.3g} s)")
        ax.legend(fontsize=7)
    ax.set_xlabel("circulation period (s)")
    ax.set_ylabel("probability density (1/s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _fig_classification(data: CaseData, path: Path):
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
        ax.set_aspect("equal")
        ax.set_title(f"{label}\n{name}, tolerance {res.bed_tolerance_m_s * 1e3:.3g} mm/s",
                     fontsize=7)
        ax.set_xlabel("y (cm)")
        ax.set_ylabel("z (cm)")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker="o", ms=4, color="tab:blue", label="fixed bed"),
               Line2D([], [], ls="", marker="o", ms=4, color="tab:orange",
                      label="flowing layer"),
               Line2D([], [], ls="", marker="*", ms=6, color="k", label="starts")]
    axes.ravel()[0].legend(handles=handles, fontsize=6, loc="upper left")
    fig.tight_layout()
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
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ------------------------------------------------------------------ the report

def _selection_text(o: ReportOptions) -> str:
    parts = []
    for name, r in (("|x|", o.abs_x_range_m), ("depth", o.depth_range_m),
                    ("distance from the wall", o.wall_distance_range_m)):
        if r is not None:
            parts.append(f"{r[0] * 1e2:g} cm <= start {name} <= {r[1] * 1e2:g} cm")
    return ("complete circulations with " + " and ".join(parts)) if parts \
        else "all complete circulations"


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

    selected = stats.select_starts(data.circulations, abs_x_range_m=o.abs_x_range_m,
                                   depth_range_m=o.depth_range_m,
                                   wall_distance_range_m=o.wall_distance_range_m) \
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

    ref_sel = stats.select_starts(data.circulations, abs_x_range_m=o.reference_abs_x_range_m,
                                  wall_distance_range_m=o.reference_wall_distance_range_m) \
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

    complete = data.complete if len(data.circulations) else data.circulations
    colours = _colours(list(data.metadata))
    figures = [
        ("fig_trajectories.png", "Single circulations, top view (x along the axis, y "
         "horizontal across it), shifted to a common start; like the paper's Fig. 8.",
         lambda p: _fig_trajectories(data, p)),
        ("fig_drift_vs_x.png", "Drift and displacement per circulation against start |x| "
         "(points: circulations; markers: bin means with bootstrap CI).",
         lambda p: _fig_against(complete, table, "abs_x", "start_abs_x_m",
                                "start |x| (cm)", p, colours)),
        ("fig_drift_vs_depth.png", "Drift and displacement against start depth below the "
         "free surface.",
         lambda p: _fig_against(complete, table, "depth", "start_depth_m",
                                "start depth below the free surface (cm)", p, colours)),
        ("fig_periods.png", "Distributions of the circulation period.",
         lambda p: _fig_periods(complete, p, colours)),
    ]
    if data.examples:
        figures.append((
            "fig_classification.png",
            "Side view (along the axis) of one track per case: samples classed fixed bed "
            "(moving as the solid body within the tolerance) and flowing layer, and the "
            "starts directly below the axis.",
            lambda p: _fig_classification(data, p)))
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

    overview = _overview(table, data, o.confidence)
    agree_disp = _comparison_display(agreement)
    comp_disp = _comparison_display(comp[comp["kind"] == "smooth - rough"] if len(comp) else comp)
    fold_disp = _fold_display(fold) if len(fold) else pd.DataFrame()
    ref_disp = _reference_display(reference, o.confidence)
    sections = _sections(data, o, overview, agree_disp, comp_disp, fold_disp, ref_disp)
    md = _markdown(o, sections, figures)
    (out / "report.md").write_text(md)
    res.files.append(out / "report.md")
    (out / "report.html").write_text(_html(o, sections, figures, out))
    res.files.append(out / "report.html")
    return res


def _sections(data, o, overview, agree, comp, fold, reference):
    sel = _selection_text(o)
    fold_note = ("Statistics are folded about the equator: drift and displacement are "
                 "positive poleward (away from x = 0) and starts are binned by |x|, which "
                 "pools the two halves of the tumbler assuming mirror symmetry. The fold "
                 "check below compares the halves.")
    method = ("A sample is in the fixed bed when its speed relative to the solid body "
              "(omega x r) is below the tolerance listed per track in tracks.csv "
              "(default 0.2 omega R); a circulation runs from one passage directly below "
              "the rotation axis in the fixed bed to the next. Depth is measured vertically "
              "at y = 0 from the flat free surface at the fill level; distance from the wall "
              "is R - |r|. Partial circulations and those with gaps are listed in "
              "circulations.csv with their status and left out of the statistics. "
              f"Intervals: percentile bootstrap, {o.n_resamples} resamples, seed {o.seed}; "
              "tests: Welch t and Mann-Whitney U (two-sided).")
    cases = [f"{label}: {meta.describe()}" for label, meta in data.metadata.items()]
    warn = [("Warnings", "\n".join(data.warnings), None)] if data.warnings else []
    summary = []
    if len(agree):
        lines = [f"{r['a']} vs {r['b']}, {r['quantity']}: {r['verdict']}"
                 for r in agree.to_dict("records")]
        summary = [("Summary: experiment against simulation", "\n".join(lines), None)]
    return summary + warn + [
        ("Cases", "\n".join(cases), None),
        ("Method", method + " " + fold_note + f" Statistics use {sel}.", None),
        ("Per-case statistics", f"Means with {o.confidence:.0%} bootstrap CI; binned "
         "values in statistics.csv.", overview),
        ("Reference starts", _reference_text(o) if len(reference) else
         _reference_text(o) + " No circulation starts there.", reference),
        ("Experiment against simulation", "Difference experiment minus simulation per "
         "quantity, with a plain verdict." if len(agree) else
         "No experiment case has a matching simulation case.", agree),
        ("Smooth against rough", "Difference smooth wall minus rough wall." if len(comp)
         else "No smooth/rough pair with otherwise equal conditions.", comp),
        ("Folding about the equator", fold_note, fold),
    ]


def _markdown(o, sections, figures):
    lines = [f"# {o.title}", "", f"tumblerlab {__version__}", ""]
    for title, text, table in sections:
        lines += [f"## {title}", "", text, ""]
        if table is not None and len(table):
            lines += [markdown_table(table), ""]
    lines += ["## Figures", ""]
    for name, caption, _ in figures:
        lines += [f"![{caption}]({name})", "", caption, ""]
    return "\n".join(lines)


_CSS = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;font-size:12px;margin:0.5em 0}"
        "td,th{border:1px solid #bbb;padding:3px 6px;text-align:left}"
        "th{background:#eee}img{max-width:100%}pre{white-space:pre-wrap}")


def _html(o, sections, figures, out):
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>"
             f"{html.escape(o.title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(o.title)}</h1><p>tumblerlab {__version__}</p>"]
    for title, text, table in sections:
        parts.append(f"<h2>{html.escape(title)}</h2><pre>{html.escape(text)}</pre>")
        if table is not None and len(table):
            parts.append(_html_table(table))
    parts.append("<h2>Figures</h2>")
    for name, caption, _ in figures:
        data = base64.b64encode((out / name).read_bytes()).decode()
        parts.append(f"<figure><img alt='{html.escape(name)}' src='data:image/png;base64,"
                     f"{data}'><figcaption>{html.escape(caption)}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)
