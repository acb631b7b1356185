"""Restate the 4 mm and 8 mm verdicts from the committed tables (issue 21, items 3-5).

Reads only docs/figures/validation/*.csv (the runs themselves are not on this machine) and
writes three new tables there:

- ``restated_mean_paths.csv``: the mean paths' drift and displacement from 1 d at
  |x0| = 3 cm with 95 % t intervals over their time blocks (blocks - 1 dof), and the
  smooth-minus-rough differences with Welch-Satterthwaite dof;
- ``blocks_per_run.csv``: how many whole time blocks of the block statistic
  (compare.stats.BLOCK_PERIODS periods) each committed run's window holds;
- ``tracer_own_numbers.csv``: the experiment-like 1.5 d tracers' drift, displacement and
  period per wall (independent-circulation t intervals: one run cannot give more), beside
  the beds' and the paper's Fig. 8;
- ``decidable_by_n.csv``: what a lab recording of N circulations per wall can decide.

Run: ``python bench/paper_runs/restate_verdicts.py`` (a second; no simulation).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from compare.validation_summary import mean_path_intervals
from tumblerlab.app.pipelines.validation import DECIDABLE_N, decidable_by_n, whole_blocks

FIG = Path(__file__).resolve().parents[2] / "docs" / "figures" / "validation"


def mean_paths() -> pd.DataFrame:
    rows = []
    for scale in ("mid", "exp"):
        mt = mean_path_intervals(pd.read_csv(FIG / f"{scale}_mean_trajectories.csv"))
        sel = mt[(mt["series"] == "x") & np.isclose(mt["start_abs_x_m"], 0.03)]
        by = sel.set_index("case")
        for case, r in by.iterrows():
            rows.append({"scale": scale, "case": case, "kind": "case", **{
                k: r[k] for k in ("drift_m", "drift_se_m", "drift_ci_low_m", "drift_ci_high_m",
                                  "displacement_m", "displacement_se_m",
                                  "displacement_ci_low_m", "displacement_ci_high_m", "dof")}})
        ref = by.loc["smooth"]
        for case, r in by.drop(index="smooth").iterrows():
            row = {"scale": scale, "case": f"smooth - {case}", "kind": "difference"}
            for q in ("drift", "displacement"):
                sa, sb = ref[f"{q}_se_m"], r[f"{q}_se_m"]
                se = math.hypot(sa, sb)
                dof = se ** 4 / (sa ** 4 / ref["dof"] + sb ** 4 / r["dof"])
                d = ref[f"{q}_m"] - r[f"{q}_m"]
                half = stats.t.ppf(0.975, dof) * se
                row.update({f"{q}_m": d, f"{q}_se_m": se, f"{q}_ci_low_m": d - half,
                            f"{q}_ci_high_m": d + half, f"{q}_dof": dof})
            rows.append(row)
    return pd.DataFrame(rows)


def blocks_per_run() -> pd.DataFrame:
    rows = []
    for scale in ("pilot", "mid", "exp"):
        runs = pd.read_csv(FIG / f"{scale}_runs.csv")
        nw = pd.read_csv(FIG / f"{scale}_near_wall.csv")
        for r in runs.to_dict("records"):
            period = nw[(nw["case"] == r["case"]) & (nw["quantity"] == "period_s")
                        & nw["starts"].str.startswith("all")]["mean"].iat[0]
            end = r.get("window_end_s", r["duration_s"])
            end = r["duration_s"] if not np.isfinite(end) else end
            start = r["spin_up_discarded_s"]
            rows.append({"scale": scale, "case": r["case"], "window_start_s": start,
                         "window_end_s": end, "mean_period_s": period,
                         "blocks_of_2_periods": whole_blocks(start, end, period),
                         "blocks_of_1_period": whole_blocks(start, end, period, 1.0),
                         "rotation_for_10_blocks_s": start + period + 10 * 2 * period})
    return pd.DataFrame(rows)


def tracer_own_numbers() -> pd.DataFrame:
    samples = pd.read_csv(FIG / "exp_tracer_samples.csv")
    rows = []
    for r in samples.to_dict("records"):
        n, s = int(r["count"]), r["std"]
        half = stats.t.ppf(0.975, n - 1) * s / math.sqrt(n) if n >= 2 else math.nan
        rows.append({"case": r["case"], "particles": r["particles"], "quantity": r["quantity"],
                     "n": n, "distinct_tracks": r["distinct_tracks"], "mean": r["mean"],
                     "std": s, "t_ci_low": r["mean"] - half, "t_ci_high": r["mean"] + half,
                     "interval": "t over independent circulations (one run: no block "
                                 "interval)"})
    return pd.DataFrame(rows)


def decidable() -> pd.DataFrame:
    sep = pd.read_csv(FIG / "exp_tracer_separation.csv")
    sep = sep[sep["particles"] == "beds"]
    out = []
    for r in sep.to_dict("records"):
        t = decidable_by_n(r["std_a"], r["std_b"], r["serial_inflation"],
                           r["serial_inflation"], n_values=DECIDABLE_N)
        t.insert(0, "quantity", r["quantity"])
        t.insert(0, "starts", r["starts"])
        t["std_smooth_m"], t["std_rough_m"] = r["std_a"], r["std_b"]
        t["serial_inflation"] = r["serial_inflation"]
        t["measured_difference_m"] = r["difference"]
        t["decides_measured_difference"] = t["min_detectable_difference_m"] <= \
            abs(r["difference"])
        t["tracking_hours_per_wall"] = t["n_per_wall"] / r["share_of_circulations"] * \
            (r["tracking_hours_for_80pct_correlated"] * 3600 * r["share_of_circulations"]
             / r["n_for_80pct_correlated"]) / 3600 if r["n_for_80pct_correlated"] > 0 \
            else np.nan
        out.append(t)
    return pd.concat(out, ignore_index=True)


def main():
    tables = {"restated_mean_paths": mean_paths(), "blocks_per_run": blocks_per_run(),
              "tracer_own_numbers": tracer_own_numbers(), "decidable_by_n": decidable()}
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 30)
    for name, t in tables.items():
        t.to_csv(FIG / f"{name}.csv", index=False, float_format="%.6g")
        print(f"== {name}.csv\n{t.to_string(index=False)}\n")


if __name__ == "__main__":
    main()
