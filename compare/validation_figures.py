"""Figures of the validation study's tables (PNG, matplotlib's Agg backend).

Near-wall drift and displacement against the start's ``|x|``, the free surface at the
equator, the single-tracer power, the counts that separate the walls, the flowing layer's
topography and the mean trajectories: each function draws one figure from the tables of
:mod:`compare.nearwall`, :mod:`compare.surface`, :mod:`compare.power` and
:mod:`compare.meanpaths`. Axes in cm and mm, tables in SI units.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from .power import MIN_POOL
from .validation_summary import mean_path_intervals

__all__ = ["CASE_COLOURS", "make_figures", "by_x_figure", "surface_figure", "power_figure",
           "separation_figure", "topography_figure", "mean_trajectory_figure"]

#: One colour per case in the figures, in the order the cases are given (reference first).
CASE_COLOURS = ("tab:blue", "tab:red", "tab:orange", "tab:green", "tab:purple", "tab:brown",
                "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def make_figures(tables: dict, names, fig_dir: Path, mean_paths=None, radius_m=0.07):
    """Write the study's PNGs into ``fig_dir`` (created).

    Parameters
    ----------
    tables : dict of pandas.DataFrame
        The validation tables (``by_start_x``, ``surface_profile``, ``single_tracer`` and,
        where present, ``mean_trajectories``, ``layer_topography``, ``tracer_separation``).
    names : sequence of str
        Case names, the reference first (one colour each, :data:`CASE_COLOURS`).
    fig_dir : Path
    mean_paths : dict, optional
        Case -> the paths of :func:`compare.meanpaths.mean_trajectories`.
    radius_m : float
        Tumbler radius [m] (the wall in the topography figure).
    """
    import matplotlib

    matplotlib.use("Agg")
    fig_dir.mkdir(parents=True, exist_ok=True)
    colours = dict(zip(names, itertools.cycle(CASE_COLOURS)))
    by_x_figure(tables["by_start_x"], names, colours, fig_dir / "drift_displacement_vs_x.png")
    surface_figure(tables["surface_profile"], names, colours, fig_dir / "surface_profile.png")
    if mean_paths:
        mean_trajectory_figure(tables["mean_trajectories"], mean_paths, names, colours,
                               fig_dir / "mean_trajectories.png")
    if "layer_topography" in tables and len(tables["layer_topography"]):
        topography_figure(tables["layer_topography"], names, colours, radius_m,
                          fig_dir / "layer_topography.png")
    if "tracer_separation" in tables and len(tables["tracer_separation"]):
        separation_figure(tables["tracer_separation"], fig_dir / "tracer_separation.png")
    if len(tables["single_tracer"]):
        power_figure(tables["single_tracer"], names, colours,
                     fig_dir / "single_tracer_power.png")


def by_x_figure(bx, names, colours, path: Path):
    """Near-wall drift and displacement against the start's ``|x|`` (bins, 95 % CI)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(7.5, 3.0), dpi=90)
    for ax, q, title in zip(axes, ("drift_m", "displacement_m"), ("drift", "displacement")):
        for k, n in enumerate(names):
            r = bx[(bx["case"] == n) & (bx["quantity"] == q)]
            xc = 0.5 * (r["bin_low_m"] + r["bin_high_m"]) * 100 + (k - 1) * 0.12
            ax.errorbar(xc, r["mean"] * 1e3, yerr=[(r["mean"] - r["mean_ci_low"]) * 1e3,
                                                   (r["mean_ci_high"] - r["mean"]) * 1e3],
                        fmt="o-", ms=3, capsize=2, color=colours[n], label=n)
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_xlabel("start |x| [cm]")
        ax.set_ylabel(f"{title} [mm] (poleward +)")
        ax.set_title(f"near-wall {title}, mean and 95 % CI", fontsize=9)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def surface_figure(sp, names, colours, path: Path):
    """The free surface at the equator per case, mean +- 2 standard errors."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.0), dpi=90)
    for n in names:
        r = sp[sp["case"] == n]
        ax.errorbar(r["y_m"] * 100, r["z_top_mean_m"] * 100, yerr=2 * r["z_top_se_m"] * 100,
                    fmt=".-", ms=3, capsize=1.5, color=colours[n], label=n)
    ax.set_xlabel("y [cm] (bed rises on +y)")
    ax.set_ylabel("free surface z [cm]")
    ax.set_title("free surface at the equator (|x| < d), mean +- 2 s.e.", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def power_figure(pw, names, colours, path: Path):
    """The resampled power of n circulations per wall (:func:`compare.single_tracer_power`)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.0), dpi=90)
    for n in names[1:]:
        r = pw[pw["b"] == n]
        ax.semilogx(r["n_circulations"], r["power"], "o-", ms=3, color=colours[n],
                    label=f"{names[0]} vs {n}")
    ax.axhline(0.8, color="0.6", lw=0.6, ls="--")
    ax.set_xlabel("circulations per wall starting at |x| ~ 3 cm")
    ax.set_ylabel("P(95 % CI excludes 0)")
    ax.set_title("drift difference, resampled pilot circulations", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def separation_figure(sep, path: Path, counts=np.logspace(0, 5, 60), min_pool=MIN_POOL):
    """When n circulations per wall separate the walls: |difference| over the expected
    half-width of its 95 % interval, ``|d| sqrt(n) / (1.96 sqrt((s_a^2 + s_b^2) f))`` with
    ``f`` the serial-correlation inflation; above 1 the interval excludes 0 on average,
    above 1.43 in 80 % of experiments. Rows measured on fewer than ``min_pool``
    circulations of either wall are left out (their s.d. and difference mean little)."""
    import matplotlib.pyplot as plt

    styles = {("tracers", "any depth"): ("tab:purple", "-"),
              ("tracers", "near wall"): ("tab:purple", "--"),
              ("beds", "any depth"): ("tab:gray", "-"), ("beds", "near wall"): ("tab:gray", "--")}
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.2), dpi=90, sharey=True)
    for ax, q in zip(axes, ("drift_m", "displacement_m")):
        for _, r in sep[sep["quantity"] == q].iterrows():
            if not 0 < r["n_for_80pct"] < np.inf or min(r["n_a"], r["n_b"]) < min_pool:
                continue
            where = r["starts"].split(", ")[-1]
            colour, ls = styles.get((r["particles"], where), ("k", ":"))
            half = 1.96 * np.sqrt((r["std_a"] ** 2 + r["std_b"] ** 2) * r["serial_inflation"]
                                  / counts)
            lw = 1.0 + sep["b"].drop_duplicates().tolist().index(r["b"])
            ax.loglog(counts, abs(r["difference"]) / half, color=colour, ls=ls, lw=lw,
                      label=f"{r['a']} - {r['b']}, {r['particles']}, {where}")
        for level, txt, shift in ((1.0, "CI excludes 0 (mean)", 0.75),
                                  (2.8 / 1.96, "80 % power", 1.12)):
            ax.axhline(level, color="0.5", lw=0.6, ls=":")
            ax.text(1.2, level * shift, txt, fontsize=7, color="0.4")
        ax.set_xlabel("circulations per wall (starts at |x| ~ 3 cm)")
        ax.set_title(q[:-2], fontsize=9)
    axes[0].set_ylabel("|difference| / 95 % half-width")
    axes[1].legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def topography_figure(topo, names, colours, radius_m, path: Path):
    """The flowing layer's surface and lower boundary in three planes (the paper's Fig. 13)."""
    import matplotlib.pyplot as plt

    planes = sorted(topo["y_plane_m"].unique(), reverse=True)
    fig, axes = plt.subplots(1, len(planes), figsize=(3.6 * len(planes), 3.0), dpi=90,
                             sharey=True)
    for ax, y in zip(np.atleast_1d(axes), planes):
        xw = np.linspace(-1, 1, 201) * math.sqrt(max(radius_m ** 2 - y ** 2, 0))
        ax.plot(xw * 100, -np.sqrt(np.maximum(radius_m ** 2 - y ** 2 - xw ** 2, 0)) * 100,
                ":", color="0.5", lw=0.8)
        for n in names:
            r = topo[(topo["case"] == n) & (topo["y_plane_m"] == y)]
            ax.plot(r["x_m"] * 100, r["surface_z_m"] * 100, "-", color=colours[n], lw=1,
                    label=n)
            ax.plot(r["x_m"] * 100, r["boundary_z_m"] * 100, "--", color=colours[n], lw=1)
        ax.set_title(f"plane y = {y * 100:+.1f} cm", fontsize=9)
        ax.set_xlabel("x [cm]")
    np.atleast_1d(axes)[0].set_ylabel("z [cm]")
    fig.suptitle("free surface (solid) and v_y = 0 boundary (dashed)", fontsize=9)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path)
    plt.close(fig)


def mean_trajectory_figure(table, paths, names, colours, path: Path):
    """Top view of the mean paths (the paper's Fig. 6) and their drift and displacement."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.2), dpi=90)
    styles = dict(zip(names, itertools.cycle(("-", "--", ":", "-."))))
    for n in names:
        xs = table[(table["case"] == n) & (table["series"] == "x")]
        for j, (_, row) in enumerate(xs.iterrows()):
            p = paths[n].get((row["start_abs_x_m"], row["start_wall_distance_m"]))
            if p is None:
                continue
            axes[0].plot(p[:, 0] * 100, p[:, 1] * 100, styles[n], lw=0.8, color=colours[n],
                         label=n if j == 0 else None)
            axes[0].plot(p[0, 0] * 100, p[0, 1] * 100, "*", ms=5, color="k")
    axes[0].set_xlabel("x [cm] (equator at 0)")
    axes[0].set_ylabel("y [cm]")
    axes[0].set_title("mean paths, top view (cf. the paper's Fig. 6)", fontsize=9)
    if axes[0].get_legend_handles_labels()[0]:      # no complete path: no legend
        axes[0].legend(fontsize=7)
    for ax, q in zip(axes[1:], ("drift", "displacement")):
        for n in names:
            r = mean_path_intervals(table[(table["case"] == n) & (table["series"] == "x")])
            err = np.vstack([r[f"{q}_m"] - r[f"{q}_ci_low_m"], r[f"{q}_ci_high_m"] - r[f"{q}_m"]])
            ax.errorbar(r["start_abs_x_m"] * 100, r[f"{q}_m"] * 1e3,
                        yerr=np.where(np.isfinite(err), err, 0.0) * 1e3, fmt="o-", ms=3,
                        capsize=2, color=colours[n], label=n)
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_xlabel("start |x0| [cm]")
        ax.set_ylabel(f"{q} [mm] (poleward +)")
        ax.set_title(f"mean-path {q}, 95 % t over time blocks", fontsize=9)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
