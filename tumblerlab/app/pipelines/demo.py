"""``tumbler demo``: the whole validation, end to end, on the bundled samples.

1. Track both sample X-ray recordings (smooth and rough wall) with
   :func:`tracking.track`, and measure the tracking error against the truth
   stored beside them (positions, and per-circulation drift and displacement).
2. Run the two matching simulations (the sample scene files, scaled down so
   that the demo finishes in minutes; see ``data_samples/README.md``) with
   :func:`sim.tumbler.run_scene`.
3. Split every path into circulations and write the comparison report with
   :func:`compare.load_circulations` and :func:`compare.build_report`, with a
   section that states the scale-down and its cost in accuracy.

The packages are used only through their public entry points and the track
files they write.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError

__all__ = ["DemoSettings", "DemoResult", "find_samples", "run_demo", "tracking_error"]

WALLS = ("smooth", "rough")
SAMPLE_FILES = ("xray_{w}.tif", "geometry_{w}.toml", "truth_{w}.h5",
                "truth_{w}_circulations.csv", "sim_{w}.toml")


@dataclass
class DemoSettings:
    """What the demo runs.

    Parameters
    ----------
    samples_dir : Path
        The bundled samples (``data_samples/``).
    sim_duration_s : float, optional
        Simulated rotation time [s] of each simulation (default: the scene's).
    settle_max_s : float, optional
        Upper bound on the settling time [s] (default: the scene's).
    threads : int, optional
        Engine threads.
    progress : bool
        Show progress bars.
    """

    samples_dir: Path
    sim_duration_s: float | None = None
    settle_max_s: float | None = None
    threads: int | None = None
    progress: bool = True


@dataclass
class DemoResult:
    """Paths and headline numbers of a demo run."""

    out_dir: Path
    report_html: Path
    tracking: pd.DataFrame
    headline: pd.DataFrame
    timings_s: dict = field(default_factory=dict)

    def summary_lines(self) -> list[str]:
        lines = [f"report: {self.report_html}", "", "tracking error against the stored truth:"]
        for _, r in self.tracking.iterrows():
            lines.append(f"  {r['wall']:>6}: found {r['found']}/{r['frames']} frames; RMS x "
                         f"{r['rms_x_mm']:.2f} mm, y {r['rms_y_mm']:.2f} mm, z (depth) "
                         f"{r['rms_z_mm']:.2f} mm; drift error {r['drift_rmse_mm']:.2f} mm "
                         f"over {r['circulations_matched']} circulations")
        lines.append("")
        lines.append("per-circulation drift and displacement (mean, 95 % CI) [mm]:")
        for _, r in self.headline.iterrows():
            lines.append(f"  {r['case']}: n = {r['n']}, drift {r['drift_mm']:+.2f} "
                         f"[{r['drift_lo_mm']:+.2f}, {r['drift_hi_mm']:+.2f}], displacement "
                         f"{r['displacement_mm']:+.2f} [{r['displacement_lo_mm']:+.2f}, "
                         f"{r['displacement_hi_mm']:+.2f}]")
        lines.append("")
        lines.append("time [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings_s.items()))
        return lines


def find_samples(samples_dir=None) -> Path:
    """The samples folder: the one given, else ``./data_samples``, else the source tree's."""
    candidates = [Path(samples_dir)] if samples_dir else [
        Path.cwd() / "data_samples", Path(__file__).resolve().parents[2] / "data_samples"]
    for cand in candidates:
        if all((cand / f.format(w=w)).is_file() for f in SAMPLE_FILES for w in WALLS):
            return cand
    missing = [str(candidates[0] / f.format(w=w)) for f in SAMPLE_FILES for w in WALLS
               if not (candidates[0] / f.format(w=w)).is_file()]
    raise TumblerError(f"sample files not found (looked in {', '.join(map(str, candidates))}; "
                       f"missing e.g. {missing[0]}); run from the repository root or give "
                       f"--samples DIR")


def tracking_error(tracked, truth, tracked_circ=None, truth_circ=None) -> dict:
    """RMS error [m] of a tracked path against the truth, matched by sample time.

    Parameters
    ----------
    tracked, truth : pandas.DataFrame
        Track samples (``t``, ``x``, ``y``, ``z``); lost samples (NaN) are skipped.
    tracked_circ, truth_circ : pandas.DataFrame, optional
        Complete circulations (``start_time_s``, ``drift_m``, ``displacement_m``);
        each truth circulation is matched to the tracked one starting nearest in
        time (within a quarter period).
    """
    t_true = truth["t"].to_numpy()
    idx = np.clip(np.searchsorted(t_true, tracked["t"].to_numpy()), 0, len(t_true) - 1)
    dt = np.abs(t_true[idx] - tracked["t"].to_numpy())
    ok = np.isfinite(tracked["x"].to_numpy()) & (dt < 1e-6)
    out = {"found": int(np.isfinite(tracked["x"].to_numpy()).sum()), "frames": len(tracked)}
    for c in "xyz":
        d = tracked[c].to_numpy()[ok] - truth[c].to_numpy()[idx[ok]]
        out[f"rms_{c}_m"] = float(np.sqrt(np.mean(d ** 2))) if d.size else math.nan
        out[f"bias_{c}_m"] = float(np.mean(d)) if d.size else math.nan
    out.update(drift_rmse_m=math.nan, displacement_rmse_m=math.nan, circulations_matched=0)
    if tracked_circ is not None and truth_circ is not None and len(tracked_circ) and len(truth_circ):
        period = float(np.median(truth_circ["period_s"]))
        starts = tracked_circ["start_time_s"].to_numpy()
        d_drift, d_disp = [], []
        for _, row in truth_circ.iterrows():
            k = int(np.argmin(np.abs(starts - row["start_time_s"])))
            if abs(starts[k] - row["start_time_s"]) < 0.25 * period:
                d_drift.append(tracked_circ["drift_m"].iloc[k] - row["drift_m"])
                d_disp.append(tracked_circ["displacement_m"].iloc[k] - row["displacement_m"])
        if d_drift:
            out["drift_rmse_m"] = float(np.sqrt(np.mean(np.square(d_drift))))
            out["displacement_rmse_m"] = float(np.sqrt(np.mean(np.square(d_disp))))
            out["circulations_matched"] = len(d_drift)
    return out


def _track_recordings(samples: Path, tracks_dir: Path, settings: DemoSettings, log):
    from tracking import track

    results = {}
    for wall in WALLS:
        log(f"[track] {wall}: xray_{wall}.tif")
        res = track(samples / f"xray_{wall}.tif", samples / f"geometry_{wall}.toml",
                    tracks_dir / f"experiment_{wall}.h5", qa_dir=tracks_dir / f"qa_{wall}",
                    progress=settings.progress)
        results[wall] = res
    return results


def _run_simulations(samples: Path, tracks_dir: Path, settings: DemoSettings, log):
    from sim.scene import load_scene
    from sim.tumbler import run_scene

    out = {}
    for wall in WALLS:
        scene = load_scene(samples / f"sim_{wall}.toml")
        if settings.settle_max_s is not None:
            scene.settle.max_duration_s = min(scene.settle.max_duration_s, settings.settle_max_s)
        duration = settings.sim_duration_s or scene.time.duration_s
        log(f"[sim] {wall}: {scene.title} for {duration:g} s of rotation")
        path = tracks_dir / f"simulation_{wall}.h5"
        for stale in (path, Path(str(path) + ".checkpoint")):
            stale.unlink(missing_ok=True)
        res = run_scene(scene, path, duration_s=duration, threads=settings.threads,
                        progress=settings.progress)
        out[wall] = (scene, res)
    return out


def _scale_down_text(samples: Path, sims) -> str:
    """The report section that states the scale-down and its cost."""
    from tumblerlab.trackfile import read_metadata

    exp = read_metadata(samples / "truth_smooth.h5")
    rows = []
    for wall, (scene, res) in sims.items():
        n = res.results.get("n_bed", "?")
        rows.append(f"| {wall} | {scene.tumbler.radius_m:g} | {scene.bed.diameter_m * 1e3:g} | "
                    f"{scene.wall_particle_diameter_m * 1e3:g} | {n} | "
                    f"{scene.contact.collision_time_s:g} | {scene.tumbler.omega_rad_s:.3g} | "
                    f"{res.time_s:g} |")
    return "\n".join([
        "## Scale-down of the demo simulations",
        "",
        f"The sample recordings follow the paper's experiment: R = {exp.tumbler_radius_m:g} m, "
        f"{exp.bed_particle_diameter_m * 1e3:g} mm beds, {exp.omega_rad_s:.3g} rad/s, a "
        f"{exp.tracer_diameter_m * 1e3:g} mm tracer. To finish in minutes on two cores, the "
        "demo simulations keep the tumbler, fill and rotation rate but scale the particles up "
        "and soften the contacts:",
        "",
        "| wall | R [m] | bed d [mm] | wall particle d [mm] | bed particles | t_c [s] | omega [rad/s] | rotation simulated [s] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
        "Costs in accuracy: (1) D/d is several times smaller than the experiment's 70, and the "
        "paper's Fig. 22 shows that smooth-minus-rough differences grow with particle size, "
        "so the simulated differences are larger than at the experiment's scale; (2) a "
        "collision time 20 times the paper's 1e-4 s makes overlaps about 20 times larger "
        "(still a few per cent of d) and changes the free-surface angle and circulation "
        "period by amounts that `tumbler study` measures; (3) a few seconds of rotation "
        "start from a freshly settled bed, before the flow is fully steady, and give about "
        "one circulation per tagged particle; (4) the rough wall's particles are at the "
        "scene's bound of 6 mm; (5) at D/d = 17 the bed slips against the smooth wall (it "
        "turns slower than the tumbler), so fewer of its samples count as fixed bed and "
        "fewer circulations are complete than with the rough wall (see the report's "
        "classification check). Agreement between these simulations and the recordings "
        "is therefore not expected: the demo shows the pipeline, not a validation. The "
        "validation at the paper's scale is bench/validate_paper.py.",
    ])


def _headline(data, confidence=0.95, seed=0) -> pd.DataFrame:
    from compare import describe_sample

    rows = []
    complete = data.complete
    for case, grp in complete.groupby("case", sort=True):
        d = describe_sample(grp["drift_m"].to_numpy(), rng=seed, confidence=confidence)
        s = describe_sample(grp["displacement_m"].to_numpy(), rng=seed, confidence=confidence)
        meta = data.metadata[case]
        rows.append({"case": case, "source": meta.source, "wall_kind": meta.wall_kind,
                     "n": int(len(grp)),
                     "drift_mm": 1e3 * d["mean"], "drift_lo_mm": 1e3 * d["mean_ci_low"],
                     "drift_hi_mm": 1e3 * d["mean_ci_high"],
                     "displacement_mm": 1e3 * s["mean"],
                     "displacement_lo_mm": 1e3 * s["mean_ci_low"],
                     "displacement_hi_mm": 1e3 * s["mean_ci_high"]})
    return pd.DataFrame(rows)


def run_demo(out_dir, settings: DemoSettings, log=print) -> DemoResult:
    """Run the demo into ``out_dir``; return its paths and headline numbers."""
    from compare import CirculationOptions, ReportOptions, build_report, load_circulations
    from compare import track_circulations
    from tumblerlab.trackfile import read_track

    out = Path(out_dir)
    tracks_dir = out / "tracks"
    tracks_dir.mkdir(parents=True, exist_ok=True)
    samples = settings.samples_dir
    timings = {}

    t0 = time.perf_counter()
    tracked = _track_recordings(samples, tracks_dir, settings, log)
    timings["tracking"] = time.perf_counter() - t0

    rows = []
    for wall, res in tracked.items():
        exp_track = read_track(res.path, "tracer")
        truth = read_track(samples / f"truth_{wall}.h5")
        truth_circ = pd.read_csv(samples / f"truth_{wall}_circulations.csv")
        circ = track_circulations(exp_track, CirculationOptions(smoothing_s=0.25)).table
        circ = circ[circ["status"] == "complete"]
        err = tracking_error(exp_track.data, truth.data, circ, truth_circ)
        rows.append({"wall": wall, "found": err["found"], "frames": err["frames"],
                     **{f"rms_{c}_mm": 1e3 * err[f"rms_{c}_m"] for c in "xyz"},
                     **{f"bias_{c}_mm": 1e3 * err[f"bias_{c}_m"] for c in "xyz"},
                     "drift_rmse_mm": 1e3 * err["drift_rmse_m"],
                     "displacement_rmse_mm": 1e3 * err["displacement_rmse_m"],
                     "circulations_matched": err["circulations_matched"],
                     "frames_per_s": res.frames_per_s})
    tracking_table = pd.DataFrame(rows)
    tracking_table.to_csv(out / "tracking_error.csv", index=False, float_format="%.6g")

    t0 = time.perf_counter()
    sims = _run_simulations(samples, tracks_dir, settings, log)
    timings["simulation"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log("[compare] circulations and report")
    paths = [tracks_dir / f"experiment_{w}.h5" for w in WALLS] + \
            [tracks_dir / f"simulation_{w}.h5" for w in WALLS]
    # Simulated beds of 8 mm beads rattle (soft contacts): their instantaneous velocities
    # are noisier than the bed's solid-body motion, so the fixed bed is told from the
    # positions (differenced over the 0.05 s samples), as for the X-ray tracks.
    data = load_circulations(paths, CirculationOptions(use_recorded_velocity=False),
                             experiment_options=CirculationOptions(smoothing_s=0.25),
                             segments_per_case=7, rng=0)
    report = build_report(data, out / "report",
                          ReportOptions(title="tumblerlab demo: smooth and rough walls, "
                                              "X-ray samples and scaled-down DEM"))
    headline = _headline(data)
    headline.to_csv(out / "headline.csv", index=False, float_format="%.6g")
    _append_demo_sections(report, _scale_down_text(samples, sims), tracking_table)
    timings["compare"] = time.perf_counter() - t0
    (out / "demo_summary.json").write_text(json.dumps({
        "tracking": tracking_table.to_dict(orient="records"),
        "headline": headline.to_dict(orient="records"), "timings_s": timings}, indent=2,
        default=float) + "\n")
    html = report.directory / "report.html"
    return DemoResult(out_dir=out, report_html=html, tracking=tracking_table, headline=headline,
                      timings_s=timings)


def _append_demo_sections(report, scale_text: str, tracking_table: pd.DataFrame):
    """Add the demo's own sections (tracking error, scale-down) to the report files."""
    import html as html_mod

    table = tracking_table[["wall", "found", "frames", "rms_x_mm", "rms_y_mm", "rms_z_mm",
                            "drift_rmse_mm", "displacement_rmse_mm", "circulations_matched"]]
    md_table = "| " + " | ".join(table.columns) + " |\n| " + " | ".join("---" for _ in
                                                                        table.columns) + " |\n"
    for _, r in table.iterrows():
        md_table += "| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v)
                                      for v in r) + " |\n"
    text = ("## Tracking error against the stored truth\n\nPositions matched by sample time; "
            "drift and displacement matched per circulation (lengths in mm).\n\n" + md_table +
            "\n" + scale_text + "\n")
    md = report.directory / "report.md"
    if md.exists():
        md.write_text(md.read_text() + "\n" + text)
    page = report.directory / "report.html"
    if page.exists():
        body = "<pre style='white-space: pre-wrap'>" + html_mod.escape(text) + "</pre>"
        content = page.read_text()
        content = content.replace("</body>", body + "\n</body>") if "</body>" in content \
            else content + body
        page.write_text(content)
