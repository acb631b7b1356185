"""The validation study's tables as Markdown (``summary.md``).

:func:`summary_markdown` renders the tables of the study (:mod:`compare.nearwall`,
:mod:`compare.surface`, :mod:`compare.power`, :mod:`compare.tracers`,
:mod:`compare.meanpaths`, the slip and the runs) in the order of docs/validation.md;
:func:`markdown` renders any table.
"""

from __future__ import annotations

import numpy as np

from .power import MIN_POOL

__all__ = ["summary_markdown", "markdown", "mean_path_intervals"]


def _ci_text(row, scale=1.0) -> str:
    """A sample row's interval of the mean as ``[low, high]``, scaled."""
    return f"[{_fmt(row['mean_ci_low'], scale)}, {_fmt(row['mean_ci_high'], scale)}]"


def _fmt(v, scale=1.0, digits=3):
    return "nan" if v is None or not np.isfinite(v) else f"{v * scale:.{digits}g}"


def markdown(df, digits=4, index=False) -> str:
    """A DataFrame as a Markdown table (numbers to ``digits`` significant digits)."""
    if index:
        df = df.reset_index()
    if df.empty:
        return "(none)"

    def cell(v):
        if isinstance(v, (float, np.floating)):
            return _fmt(float(v), 1.0, digits)
        return str(v)

    head = "| " + " | ".join(str(c) for c in df.columns) + " |"
    rule = "|" + "---|" * len(df.columns)
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([head, rule, *body])


#: Unit and scale of each quantity in the Markdown tables.
_UNITS = {"drift_m": ("mm", 1e3), "displacement_m": ("mm", 1e3), "period_s": ("s", 1.0)}


def _blocks_text(row) -> str:
    """``K blocks of L s, R run(s), dof D`` (or why there is no interval)."""
    if "blocks" not in row or not np.isfinite(row.get("dof", np.nan)):
        return str(row.get("interval", "")) or "nan"
    return (f"{int(row['blocks'])} of {_fmt(row['block_s'], 1, 3)} s, {int(row['runs'])} "
            f"run(s), dof {_fmt(row['dof'], 1, 3)}")


def _samples_lines(near_wall) -> list:
    out = ["## Per case (mean [95 % block-bootstrap CI], n)", "",
           "| case | starts | quantity | n | mean | 95 % CI | blocks | median | std |",
           "|---|---|---|---|---|---|---|---|---|"]
    for _, r in near_wall.iterrows():
        u, s = _UNITS[r["quantity"]]
        out.append(f"| {r['case']} | {r['starts']} | {r['quantity'][:-2]} [{u}] | "
                   f"{int(r['count'])} | {_fmt(r['mean'], s)} | {_ci_text(r, s)} | "
                   f"{_blocks_text(r)} | {_fmt(r['median'], s)} | {_fmt(r['std'], s)} |")
    return out


def _differences_lines(differences) -> list:
    out = ["## Smooth minus rough (95 % block-bootstrap CI, its t test's p and dof)", "",
           "| a - b | starts | quantity | difference | 95 % CI | p | dof | ratio a / b |",
           "|---|---|---|---|---|---|---|---|"]
    for _, r in differences.iterrows():
        u, s = _UNITS[r["quantity"]]
        ratio = r["mean_a"] / r["mean_b"] if r["mean_b"] else np.nan
        out.append(f"| {r['a']} - {r['b']} | {r['starts']} | {r['quantity'][:-2]} [{u}] | "
                   f"{_fmt(r['difference'], s)} | [{_fmt(r['ci_low'], s)}, "
                   f"{_fmt(r['ci_high'], s)}] | {_fmt(r.get('p', np.nan), 1, 2)} | "
                   f"{_fmt(r.get('dof', np.nan), 1, 3)} | {_fmt(ratio, 1, 3)} |")
    return out


def _binned_lines(tables) -> list:
    cols = ["case", "bin_low_m", "bin_high_m", "quantity", "count", "mean", "mean_ci_low",
            "mean_ci_high", "blocks", "dof"]
    out = ["## Near-wall drift and displacement by start |x|", ""]
    bx, depth = tables["by_start_x"], tables.get("by_start_depth")
    if len(bx):
        out.append(markdown(bx[bx["quantity"] != "period_s"][[c for c in cols if c in bx]]))
    if depth is not None and len(depth):
        out += ["", "## Drift and displacement by start depth (starts at |x| ~ 0.03 m)", "",
                markdown(depth[depth["quantity"] != "period_s"][[c for c in cols
                                                                 if c in depth]])]
    return out


def _power_and_fold_lines(tables) -> list:
    out = ["## Single-tracer power (resampled drift, starts at |x| ~ 0.03 m)", "",
           markdown(tables["single_tracer"], 3), "",
           "## Folding check (x < 0 minus x > 0, near-wall starts)", ""]
    if len(tables["fold_check"]):
        fold = tables["fold_check"]
        out.append(markdown(fold[[c for c in ("case", "quantity", "n_a", "n_b", "difference",
                                              "ci_low", "ci_high", "p", "dof")
                                  if c in fold]], 3))
    return out


def mean_path_intervals(mt, confidence=0.95):
    """95 % t intervals of the mean paths' drift and displacement: ``value +- t(K - 1) se``
    over the ``blocks_complete`` time blocks (K < 2: none). Columns added:
    ``<q>_ci_low_m, <q>_ci_high_m`` and ``dof``."""
    from scipy import stats

    out = mt.copy()
    dof = out["blocks_complete"].astype(float) - 1
    t = np.where(dof >= 1, stats.t.ppf(0.5 + confidence / 2, np.maximum(dof, 1)), np.nan)
    for q in ("drift", "displacement"):
        out[f"{q}_ci_low_m"] = out[f"{q}_m"] - t * out[f"{q}_se_m"]
        out[f"{q}_ci_high_m"] = out[f"{q}_m"] + t * out[f"{q}_se_m"]
    out["dof"] = dof
    return out


def _mean_path_lines(tables) -> list:
    mt = mean_path_intervals(tables["mean_trajectories"])[
        ["case", "series", "start_abs_x_m", "start_wall_distance_m", "drift_m", "drift_se_m",
         "drift_ci_low_m", "drift_ci_high_m", "displacement_m", "displacement_se_m",
         "period_s", "blocks_complete", "dof"]]
    return ["", "## Mean trajectories through the mean velocity field (the paper's "
            "measure; starts below the axis, folded; s.e. over time blocks, 95 % t "
            "interval with blocks - 1 dof)", "",
            markdown(mt, 3), "", markdown(tables["mean_trajectory_differences"], 3), "",
            "## Flowing-layer thickness (v_y = 0 to the 0.3 solid-fraction surface, "
            "vertical; the paper's Fig. 13)", "", markdown(tables["layer_thickness"], 4)]


def _tracer_lines(tables) -> list:
    out = ["", "## Single tracers of 1.5 d, starts at |x| ~ 0.03 m at any depth", ""]
    for _, r in tables["tracer_samples"].iterrows():
        u, sc = _UNITS[r["quantity"]]
        out.append(f"- {r['case']}, {r['particles']}: {r['quantity'][:-2]} "
                   f"{_fmt(r['mean'], sc)} {_ci_text(r, sc)} {u}, std {_fmt(r['std'], sc)}, "
                   f"n = {int(r['count'])} from {r['distinct_tracks']} tracks")
    out += ["", "### Smooth minus rough", "", markdown(tables["tracer_differences"], 3), "",
            "### Power and tracking time of a single-tracer experiment", "",
            markdown(tables["tracer_power"], 3) if len(tables["tracer_power"])
            else f"(none: fewer than {MIN_POOL} tracer circulations per wall start in "
                 "the range)"]
    if "tracer_depths" in tables:
        out += ["", "### Where tracers and beds circulate (start's distance from the "
                "wall, in bed diameters)", "", markdown(tables["tracer_depths"], 3)]
    if "tracer_separation" in tables:
        out += ["", "### Circulations per wall for 80 % power, by kind of start", "",
                markdown(tables["tracer_separation"], 3)]
    return out


def summary_markdown(tables: dict, names) -> str:
    """The validation's tables as Markdown, in the order of docs/validation.md.

    Parameters
    ----------
    tables : dict of pandas.DataFrame
        The tables of :func:`tumblerlab.app.pipelines.validation.analyse` (``runs``,
        ``near_wall``, ``differences``, ``bed_slip``, ``angle_of_repose``, ``by_start_x``,
        ``single_tracer``, ``fold_check``, ``paper_consistency``; optionally
        ``by_start_depth``, the mean-trajectory tables and the tracer tables).
    names : sequence of str
        Case names (unused by the text; kept for the caller's symmetry with the figures).

    Returns
    -------
    str
    """
    out = ["# Validation study: tables", "", "## Runs", "", markdown(tables["runs"]), "",
           *_samples_lines(tables["near_wall"]), "",
           *_differences_lines(tables["differences"]), "",
           "## Bed rotation below the axis, v_theta / (omega rho) (1 = solid body)", "",
           markdown(tables["bed_slip"]), "", "## Dynamic angle of repose", "",
           markdown(tables["angle_of_repose"]), "", *_binned_lines(tables), "",
           *_power_and_fold_lines(tables)]
    if "mean_trajectories" in tables:
        out += _mean_path_lines(tables)
    if "tracer_samples" in tables:
        out += _tracer_lines(tables)
    out += ["", "## The paper's k_n and gamma_n from its own formulas", "",
            markdown(tables["paper_consistency"].T.rename(columns={0: "value"}), index=True), ""]
    return "\n".join(out)
