"""Error against run time of a tumbler simulation (``tumbler study``).

One scene is run at several time steps, ``dt = t_c / k`` for ``k`` in
:data:`DT_DIVISORS`, and separately at softer and stiffer contacts
(``t_c`` times each of :data:`TC_FACTORS`, at ``dt = t_c / 50``; these change
the physics, not only the numerics). Each run reports

* the binary-collision restitution and contact time at its ``t_c`` and ``dt``,
  and the energy balance of an elastic binary collision
  (:mod:`sim.collision_probe`; exact values ``e``, ``t_c``, 0);
* the mean free-surface angle of the rotating phase (after the first
  ``discard_s``), with the standard error of the mean of its block averages;
* the tracers' mean circulation period, drift and displacement over all
  complete circulations (:func:`compare.track_circulations`), with bootstrap
  confidence intervals (:func:`compare.describe_sample`);
* its wall time.

The error of a tumbler observable is its difference from the finest run
(smallest ``dt`` at the scene's ``t_c``), and the reference's own statistical
uncertainty is written beside it: an error below that uncertainty is not
resolved. Every finished run is kept (``run_<label>.h5`` and
``case_<label>.json``): rerunning the study with the same settings reuses them.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError

from sim.collision_probe import probe_binary_collision

__all__ = ["DT_DIVISORS", "TC_FACTORS", "StudySettings", "StudyCase", "study_scene_text",
           "plan_study", "run_study", "OBSERVABLES"]

#: Default time steps, as divisors of t_c.
DT_DIVISORS = (10, 20, 50, 100, 200)
#: Default contact-time factors of the stiffness runs (0.5: stiffer, 1.25: softer; the
#: study scene at 1.5 t_c exceeds the 10 % overlap limit while the bed settles).
TC_FACTORS = (0.5, 1.25)
#: Observables of the table: (column, unit, description).
OBSERVABLES = (
    ("restitution", "", "binary-collision restitution"),
    ("contact_time_s", "s", "binary-collision contact time"),
    ("energy_rel_error", "", "elastic binary collision: KE after / before - 1"),
    ("surface_angle_rad", "rad", "mean free-surface angle"),
    ("period_s", "s", "tracer mean circulation period"),
    ("drift_m", "m", "tracer mean drift"),
    ("displacement_m", "m", "tracer mean displacement"),
)

_STUDY_SCENE = """\
# tumbler study: a small scene that runs the seven study cases in under 10 minutes on 2 cores.
# Scaled down from the standard case: R = 0.02 m, 3 mm beads (about 420 of them), a rough
# wall of 3 mm beads (a smooth wall lets this bed slip, and slipping tracers are never "fixed
# bed", so no circulation would start), 30 rpm, t_c = 1e-3 s (ten times the paper's, so the
# finest dt = t_c/200 = 5 us is affordable). 16 bed-sized tracers give the circulation
# statistics.
seed = 7
title = "study scene"

[tumbler]
radius_m = 0.02
fill_fraction = 0.3
rpm = 30.0

[wall]
kind = "rough"
particle_diameter_m = 0.003

[bed]
diameter_m = 0.003

[contact]
collision_time_s = 0.001
restitution = 0.87
mu_particle = 0.7
mu_wall = 0.7

[time]
duration_s = 5.0

[settle]
max_duration_s = 0.6

[output]
tracer_interval_s = 0.01
diagnostics_interval_s = 0.02

[steady]
window_s = 0.5
"""


def study_scene_text(n_tracers: int = 16) -> str:
    """TOML text of the default study scene, with ``n_tracers`` bed-sized tracers."""
    tracers = "".join(f'\n[[tracer]]\nname = "tracer{i}"\ndiameter_m = 0.003\n'
                      for i in range(n_tracers))
    return _STUDY_SCENE + tracers


@dataclass
class StudySettings:
    """What the study runs.

    Parameters
    ----------
    dt_divisors : tuple of int
        Time steps ``t_c / k`` at the scene's ``t_c``; each ``k >= 10``.
    tc_factors : tuple of float
        Factors of ``t_c`` for the stiffness runs (at ``dt = t_c / 50``).
    duration_s : float, optional
        Simulated rotation per run [s] (default: the scene's).
    discard_s : float
        Start of the rotating phase left out of the surface-angle mean [s].
    threads : int, optional
        Engine threads.
    progress : bool
        Progress bars.
    seed : int
        Seed of the bootstrap.
    circulation_smoothing_s : float
        ``smoothing_s`` of :class:`compare.CirculationOptions` [s]: the DEM's
        instantaneous velocities rattle, so the fixed bed is classified from
        position differences over this window (0.1 s finds about ten times more
        complete circulations in the study scene than 0).
    """

    dt_divisors: tuple = DT_DIVISORS
    tc_factors: tuple = TC_FACTORS
    duration_s: float | None = None
    discard_s: float = 1.0
    threads: int | None = None
    progress: bool = True
    seed: int = 0
    circulation_smoothing_s: float = 0.1

    def validate(self):
        if not self.dt_divisors or any(not k >= 10 for k in self.dt_divisors):
            raise TumblerError(f"study: dt divisors {list(self.dt_divisors)}: expected numbers "
                               f">= 10 (dt <= t_c/10, the scene's stability limit)")
        if any(not (f > 0 and math.isfinite(f)) for f in self.tc_factors):
            raise TumblerError(f"study: t_c factors {list(self.tc_factors)}: expected positive "
                               f"numbers")
        if self.duration_s is not None and not self.duration_s > self.discard_s:
            raise TumblerError(f"study: duration {self.duration_s!r} s: expected more than the "
                               f"discarded start ({self.discard_s:g} s)")
        return self


@dataclass
class StudyCase:
    """One run of the study: a label, its t_c and dt [s], and what it varies."""

    label: str
    kind: str  # "dt" or "t_c"
    t_c_s: float
    dt_s: float
    result: dict = field(default_factory=dict)


def plan_study(scene, settings: StudySettings) -> list[StudyCase]:
    """The runs of a study: the dt ladder (finest last) and the t_c runs."""
    t_c = scene.contact.collision_time_s
    cases = [StudyCase(f"dt_tc{k:g}", "dt", t_c, t_c / k)
             for k in sorted(settings.dt_divisors)]
    for f in settings.tc_factors:
        if f == 1.0:
            continue
        cases.append(StudyCase(f"tc_x{f:g}", "t_c", t_c * f, t_c * f / 50.0))
    return cases


def _case_scene(scene, case: StudyCase, duration_s):
    sc = copy.deepcopy(scene)
    sc.contact.collision_time_s = case.t_c_s
    sc.time.time_step_s = case.dt_s
    if duration_s is not None:
        sc.time.duration_s = float(duration_s)
    return sc


def _surface_angle(diag, discard_s, n_blocks=5, t_max_s=math.inf):
    """Mean angle of the rotating phase in ``[discard_s, t_max_s]`` and the block standard
    error."""
    rot = diag[(diag["phase"] == 1) & (diag["t_s"] >= discard_s) & (diag["t_s"] <= t_max_s)]
    a = rot["surface_angle_rad"].to_numpy()
    a = a[np.isfinite(a)]
    if a.size < 2 * n_blocks:
        return {"value": float(np.mean(a)) if a.size else math.nan, "uncertainty": math.nan,
                "count": int(a.size)}
    blocks = np.array([b.mean() for b in np.array_split(a, n_blocks)])
    return {"value": float(a.mean()), "uncertainty": float(blocks.std(ddof=1) /
                                                             math.sqrt(n_blocks)),
            "count": int(a.size)}


def _circulation_stats(path, tracer_names, settings, t_max_s=math.inf):
    """Mean period, drift and displacement over the tracers' complete circulations (of the
    samples up to ``t_max_s``)."""
    import dataclasses

    import pandas as pd

    from compare import CirculationOptions, describe_sample, track_circulations
    from tumblerlab.trackfile import read_track

    tables = []
    for name in tracer_names:
        opts = CirculationOptions(smoothing_s=settings.circulation_smoothing_s)
        track = read_track(path, name)
        if math.isfinite(t_max_s):
            data = track.data[track.data["t"] <= t_max_s].reset_index(drop=True)
            track = dataclasses.replace(track, data=data)
        tab = track_circulations(track, opts).table
        tables.append(tab[tab["status"] == "complete"])
    circ = pd.concat(tables) if tables else pd.DataFrame()
    out = {}
    for col in ("period_s", "drift_m", "displacement_m"):
        values = circ[col].to_numpy() if len(circ) else np.empty(0)
        if values.size >= 2:
            d = describe_sample(values, rng=settings.seed)
            half = (d["mean_ci_high"] - d["mean_ci_low"]) / 2
            out[col] = {"value": float(d["mean"]), "uncertainty": float(half),
                        "count": int(d["count"])}
        else:
            out[col] = {"value": float(values.mean()) if values.size else math.nan,
                        "uncertainty": math.nan, "count": int(values.size)}
    return out


def _run_case(scene, case, out_dir: Path, settings: StudySettings, log):
    """Run one case (or reuse its finished run), then measure its observables.

    A run stopped by the engine's guards (:class:`sim.engine.InstabilityError`)
    is a result: its row says ``unstable`` and the message is kept.
    """
    from sim.engine import InstabilityError
    from sim.scene import scene_to_toml
    from sim.tumbler import run_scene

    sc = _case_scene(scene, case, settings.duration_s)
    toml = scene_to_toml(sc)
    path = out_dir / f"run_{case.label}.h5"
    record = out_dir / f"case_{case.label}.json"
    run = None
    if record.exists() and path.exists():
        old = json.loads(record.read_text())
        if old.get("scene_toml") == toml:
            log(f"[study] {case.label}: reusing the finished run {path.name}")
            run = old["result"]
            if run.get("status") == "unstable":
                return _unstable(run)
    if run is None:
        for stale in (path, Path(str(path) + ".checkpoint")):
            stale.unlink(missing_ok=True)
        log(f"[study] {case.label}: t_c = {case.t_c_s:g} s, dt = {case.dt_s:g} s "
            f"(t_c/{case.t_c_s / case.dt_s:.4g}), {sc.time.duration_s:g} s of rotation")
        t0 = time.perf_counter()
        try:
            res = run_scene(sc, path, threads=settings.threads, progress=settings.progress)
        except InstabilityError as exc:
            log(f"[study] {case.label}: unstable ({exc})")
            run = {"wall_s": time.perf_counter() - t0, "status": "unstable",
                   "message": str(exc), "n_particles": 0, "steps": 0}
            record.write_text(json.dumps({"scene_toml": toml, "result": run}, indent=1))
            return _unstable(run)
        wall_s = time.perf_counter() - t0
        if res.status != "finished":
            raise TumblerError(f"study: run {case.label} did not finish ({res.status}); "
                               f"its checkpoint is {path}.checkpoint")
        run = {"wall_s": wall_s, "status": "finished",
               "n_particles": int(res.results.get("n_bed", 0)) + len(sc.tracers),
               "steps": int(round(sc.time.duration_s / case.dt_s))}
        record.write_text(json.dumps({"scene_toml": toml, "result": run}, indent=1))
    return {**run, **_measure_case(sc, case, path, settings)}


def _unstable(run):
    """Result of a run stopped by the engine's guards: every observable NaN."""
    nan = {"value": math.nan, "uncertainty": math.nan}
    return {**run, "max_overlap_ratio": math.nan, "probe": {},
            "observables": {name: dict(nan) for name, _, _ in OBSERVABLES}}


def _measure_case(sc, case, path, settings):
    """Observables of one finished run (binary-collision probe at its t_c and dt)."""
    from sim.output import read_diagnostics

    probe = probe_binary_collision(case.t_c_s, sc.contact.restitution, case.dt_s,
                                   radius_m=sc.bed.diameter_m / 2,
                                   density_kg_m3=sc.bed.density_kg_m3)
    diag = read_diagnostics(path)
    overlap = diag["max_overlap_ratio"].to_numpy()
    return {
        "max_overlap_ratio": float(np.nanmax(overlap)) if overlap.size else math.nan,
        "probe": probe.as_dict(),
        "observables": {
            "restitution": {"value": probe.restitution_measured, "uncertainty": 0.0},
            "contact_time_s": {"value": probe.contact_time_s, "uncertainty": 0.0},
            "energy_rel_error": {"value": probe.energy_rel_error, "uncertainty": 0.0},
            "surface_angle_rad": _surface_angle(diag, settings.discard_s),
            **_circulation_stats(path, [t.name for t in sc.tracers], settings),
        },
    }


def study_table(scene, cases: list[StudyCase]):
    """One row per case: value, error against the reference and the reference uncertainty.

    The reference of the tumbler observables is the finest ``dt`` run at the
    scene's ``t_c``; the binary-collision observables are compared with their
    exact values (``e``, ``t_c``, 0).
    """
    import pandas as pd

    ref = min((c for c in cases if c.kind == "dt"), key=lambda c: c.dt_s)
    exact = {"restitution": scene.contact.restitution, "energy_rel_error": 0.0}
    rows = []
    for c in cases:
        row = {"case": c.label, "kind": c.kind, "status": c.result.get("status", "finished"),
               "t_c_s": c.t_c_s, "dt_s": c.dt_s,
               "tc_over_dt": c.t_c_s / c.dt_s, "wall_s": c.result["wall_s"],
               "n_particles": c.result["n_particles"],
               "max_overlap_ratio": c.result["max_overlap_ratio"]}
        for name, _, _ in OBSERVABLES:
            obs = c.result["observables"][name]
            if name == "contact_time_s":
                target, target_unc = c.t_c_s, 0.0
            elif name in exact:
                target, target_unc = exact[name], 0.0
            else:
                target = ref.result["observables"][name]["value"]
                target_unc = ref.result["observables"][name]["uncertainty"]
            row[name] = obs["value"]
            row[f"{name}_uncertainty"] = obs["uncertainty"]
            row[f"{name}_count"] = obs.get("count", math.nan)
            row[f"{name}_error"] = abs(obs["value"] - target)
            row[f"{name}_reference_uncertainty"] = target_unc
            # both runs' uncertainties: an error below this is not resolved (a run is
            # its own reference: 0)
            row[f"{name}_combined_uncertainty"] = (
                0.0 if c is ref or name in exact or name == "contact_time_s"
                else math.hypot(obs["uncertainty"], target_unc))
        for key in ("restitution_worst_rel_error", "contact_time_worst_rel_error",
                    "energy_worst_rel_error"):
            row[key] = c.result["probe"].get(key, math.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def plot_study(table, path):
    """Error against wall time, one panel per observable (log-log), reference band dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(16, 7.5))
    for ax, (name, unit, desc) in zip(axes.flat, OBSERVABLES):
        for kind, marker in (("dt", "o"), ("t_c", "s")):
            sub = table[(table["kind"] == kind) & (table[f"{name}_error"] > 0)]
            ax.loglog(sub["wall_s"], sub[f"{name}_error"], marker, ls="-" if kind == "dt"
                      else "none", label="dt = t_c/k" if kind == "dt" else "other t_c")
            for _, r in sub.iterrows():
                ax.annotate(f"{r['tc_over_dt']:g}" if kind == "dt" else f"t_c={r['t_c_s']:g}",
                            (r["wall_s"], r[f"{name}_error"]), fontsize=7)
        unc = table[f"{name}_reference_uncertainty"].max()
        if unc > 0 and math.isfinite(unc):
            ax.axhline(unc, ls="--", color="grey", label="reference uncertainty")
        ax.set_title(desc, fontsize=9)
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel(f"|error| [{unit}]" if unit else "|error|")
        ax.legend(fontsize=7)
    axes.flat[-1].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(scene, table) -> str:
    lines = [f"# Error against run time: {scene.title}", "",
             f"t_c = {scene.contact.collision_time_s:g} s, e = {scene.contact.restitution:g}, "
             f"R = {scene.tumbler.radius_m:g} m, d = {scene.bed.diameter_m:g} m. Reference of "
             "the tumbler observables: the finest dt at the scene's t_c (its uncertainty: "
             "95 % bootstrap half-width for circulations, block standard error for the angle). "
             "Binary-collision observables against their exact values.", ""]
    head = ["case", "status", "t_c/dt", "wall [s]"] + [n for n, _, _ in OBSERVABLES]
    lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for _, r in table.iterrows():
        cells = [r["case"], r["status"], f"{r['tc_over_dt']:g}", f"{r['wall_s']:.1f}"]
        for n, _, _ in OBSERVABLES:
            cells.append(f"{r[n]:.5g} (err {r[f'{n}_error']:.2g} +- "
                         f"{r[f'{n}_reference_uncertainty']:.2g})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_study(scene, out_dir, settings: StudySettings | None = None, log=print):
    """Run every case, write ``study_table.csv``, ``study.md`` and ``study_error.png``.

    Parameters
    ----------
    scene : sim.scene.Scene
        The scene studied (its dt is replaced by each case's).
    out_dir : str or Path
        Output folder (created).
    settings : StudySettings, optional
    log : callable
        Receives one line per step.

    Returns
    -------
    pandas.DataFrame
        The table (see :func:`study_table`).
    """
    settings = (settings or StudySettings()).validate()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = plan_study(scene, settings)
    for case in cases:
        case.result = _run_case(scene, case, out_dir, settings, log)
    table = study_table(scene, cases)
    table.to_csv(out_dir / "study_table.csv", index=False)
    (out_dir / "study.md").write_text(_markdown(scene, table))
    plot_study(table, out_dir / "study_error.png")
    log(f"[study] wrote {out_dir / 'study_table.csv'}, study.md and study_error.png")
    return table
