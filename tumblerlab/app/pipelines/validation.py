"""The reproduction of d'Ortona et al. (2015): run DEM cases, analyse them, write tables.

Runs (:func:`run_cases`): one ``sim`` run per case, one after the other, resumable (a
finished case is skipped, an interrupted one resumes from its checkpoint) with every
session recorded in ``OUT/manifest.json``. Analysis (:func:`analyse`): ``compare``'s
circulations of every case, and the tables of :mod:`compare.nearwall`,
:mod:`compare.surface`, :mod:`compare.power`, :mod:`compare.tracers` and
:mod:`compare.meanpaths`, with the run's own facts (from its ``sim`` records: scene,
results, diagnostics, snapshots), written to ``OUT/tables/*.csv``, ``OUT/summary.md`` and
``OUT/figures``. ``bench/validate_paper.py`` is the command line; docs/validation.md the
study.

Randomness: one ``numpy.random.Generator`` seeded by :attr:`ValidationSettings.seed` draws,
in a fixed order, every bootstrap interval and resample of the analysis, so the same runs
and settings give the same numbers.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from compare import CirculationOptions, StartSelection
from compare.meanpaths import MEAN_FIELD
from tumblerlab.errors import TumblerError

__all__ = ["ANALYSIS_OPTIONS", "PAPER", "ValidationSettings", "CaseRun", "CaseInterrupted",
           "load_manifest", "save_manifest", "writer_alive", "case_finished", "run_cases",
           "finished_runs", "paper_consistency", "case_runs", "bed_frames", "case_surface",
           "analyse", "angle_table", "write_circulations", "CIRCULATION_TABLE_COLUMNS",
           "DECIDABLE_N", "decidable_by_n", "whole_blocks"]

#: How circulations are found, the same for every case. A fixed-bed sample moves at less
#: than half the wall speed relative to the solid body, measured from position differences
#: over neighbouring samples (0.04 s): the instantaneous DEM velocities of coarse beads rattle
#: by tenths of the wall speed, and the smooth-wall bed slips (docs/validation.md), so the
#: default fifth of the wall speed classed most of the bed as flowing. Drift, displacement
#: and period run from start to start and do not depend on this tolerance beyond which
#: starts are detected.
ANALYSIS_OPTIONS = CirculationOptions(bed_tolerance_fraction=0.5, use_recorded_velocity=False)

#: The paper's standard parameters (Sec. II) for the consistency check of k_n, gamma_n.
PAPER = {"bed_diameter_m": 2e-3, "density_kg_m3": 1308.0, "collision_time_s": 1e-4,
         "restitution": 0.87, "k_n_quoted_n_m": 7.32e4, "gamma_n_quoted_kg_s": 0.206,
         "recirculation_smooth_s": 2.14, "recirculation_rough_s": 2.04}


@dataclass(frozen=True)
class ValidationSettings:
    """How the validation analyses its runs (the same for every case).

    Parameters
    ----------
    circulations : compare.CirculationOptions
        How circulations are found (:data:`ANALYSIS_OPTIONS`).
    abs_x_range_m : (float, float)
        Range [m] of the start's ``|x|`` of the near-wall and single-tracer selections
        (around the paper's x = -0.03 m).
    wall_layers : float
        Width of the near-wall band, in each case's bed diameters
        (:meth:`compare.StartSelection.near_wall`).
    spin_up_s : float
        Rotation time [s] before which circulations are discarded.
    window_end_s : float
        Rotation time [s] by which a circulation must end (compare runs of different
        lengths over one window).
    seed : int
        Seed of the analysis' generator.
    n_resamples : int
        Bootstrap resamples of every interval.
    mean_field : dict
        Settings of the mean trajectories (:data:`compare.meanpaths.MEAN_FIELD`).
    """

    circulations: CirculationOptions = ANALYSIS_OPTIONS
    abs_x_range_m: tuple = (0.025, 0.035)
    wall_layers: float = 1.5
    spin_up_s: float = 1.0
    window_end_s: float = math.inf
    seed: int = 2015
    n_resamples: int = 2000
    mean_field: dict = field(default_factory=lambda: dict(MEAN_FIELD))

    def near_wall(self, bed_diameter_m, tracer_diameter_m=None) -> StartSelection:
        """The near-wall starts in the ``|x|`` range, for beds of ``bed_diameter_m``."""
        return StartSelection.near_wall(self.wall_layers, bed_diameter_m,
                                        abs_x_range_m=self.abs_x_range_m,
                                        tracer_diameter_m=tracer_diameter_m)


class CaseInterrupted(Exception):
    """A case's run stopped before its end (Ctrl-C, SIGTERM); the same call resumes it."""


# ---------------------------------------------------------------- the manifest

def load_manifest(out_dir: Path) -> dict:
    """``out_dir/manifest.json``, or an empty one."""
    path = Path(out_dir) / "manifest.json"
    return json.loads(path.read_text()) if path.exists() else {"cases": {}}


def save_manifest(out_dir: Path, manifest: dict, case: str | None = None):
    """Write the manifest; with ``case``, only that case's entry changes on disk, so that
    cases run side by side into one folder (one process each) keep each other's records."""
    out_dir = Path(out_dir)
    if case is not None:
        entry, scale = manifest["cases"][case], manifest.get("scale")
        manifest = load_manifest(out_dir)
        manifest.setdefault("cases", {})[case] = entry
        if scale is not None:
            manifest["scale"] = scale
    tmp = out_dir / f"manifest.json.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1, default=float))
    tmp.replace(out_dir / "manifest.json")


def writer_alive(entry: dict) -> bool:
    """Whether the process the manifest names as running ``entry``'s case is still alive
    on this host (a run killed outright leaves a stale record, which does not count)."""
    running = entry.get("running")
    if not running or running.get("host") != socket.gethostname():
        return False
    try:
        os.kill(int(running["pid"]), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def case_finished(entry: dict, h5_path: Path, duration_s: float) -> bool:
    """True when the manifest records a finished session of at least ``duration_s``."""
    done = [s for s in entry.get("sessions", []) if s["status"] == "finished"]
    return Path(h5_path).exists() and bool(done) and \
        done[-1].get("duration_s", 0.0) >= duration_s * (1 - 1e-9)


# ---------------------------------------------------------------- running

def _run_one(name, scene, scene_file, h5, entry, manifest, out_dir, threads, progress):
    from sim.checkpoint import checkpoint_path
    from sim.tumbler import run_scene

    resume = checkpoint_path(h5).exists()
    print(f"{name}: {'resuming' if resume else 'starting'} {scene_file} -> {h5} "
          f"({scene.time.duration_s:g} s, {threads} thread(s))", flush=True)
    t0 = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    status = "crashed"
    entry["running"] = {"pid": os.getpid(), "host": socket.gethostname(),
                        "started_utc": started}
    save_manifest(out_dir, manifest, name)
    try:
        status = run_scene(scene, h5, threads=threads, resume=resume, progress=progress).status
    finally:
        entry.pop("running", None)
        entry["sessions"].append({"started_utc": started, "resumed": resume,
                                  "wall_s": time.perf_counter() - t0, "status": status,
                                  "threads": threads, "duration_s": scene.time.duration_s})
        entry["wall_s_total"] = sum(s["wall_s"] for s in entry["sessions"])
        save_manifest(out_dir, manifest, name)
    return status


def run_cases(cases, out_dir: Path, *, scale=None, threads=1, duration_s=None, progress=True,
              only=None, scene_root: Path | None = None) -> dict:
    """Run every case not yet finished, one after the other, into ``out_dir/<case>.h5``.

    Parameters
    ----------
    cases : sequence of (str, Path)
        Case name and scene file, the reference (smooth wall) first.
    out_dir : Path
        Output folder (created).
    scale : str, optional
        Recorded in the manifest.
    threads : int
        Engine threads per case.
    duration_s : float, optional
        Simulated rotation time [s]; default the scene's ``[time] duration_s``.
    progress : bool
        Progress bars of the runs.
    only : sequence of str, optional
        Case names to run (default all).
    scene_root : Path, optional
        Scene paths are recorded relative to it.

    Returns
    -------
    dict
        The manifest (also written to ``out_dir/manifest.json``).

    Raises
    ------
    CaseInterrupted
        A run stopped before its end; calling again resumes it.
    """
    from sim.scene import load_scene

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = load_manifest(out_dir)
    manifest["scale"] = scale
    for name, scene_path in cases:
        if only and name not in only:
            continue
        scene_path = Path(scene_path)
        scene = load_scene(scene_path)
        if duration_s is not None:
            scene.time.duration_s = float(duration_s)
        h5 = out_dir / f"{name}.h5"
        label = scene_path.relative_to(scene_root) if scene_root else scene_path
        entry = manifest["cases"].setdefault(name, {"scene": str(label), "sessions": []})
        entry["duration_s"] = scene.time.duration_s
        if case_finished(entry, h5, scene.time.duration_s):
            print(f"{name}: finished earlier ({h5})", flush=True)
            continue
        status = _run_one(name, scene, scene_path.name, h5, entry, manifest, out_dir,
                          threads, progress)
        if status != "finished":
            raise CaseInterrupted(f"{name}: {status}; run the same command again to resume")
    return manifest


def finished_runs(out_dir: Path, case_names) -> dict:
    """Case name -> run file of the cases of ``out_dir`` that finished, in the given order.

    Raises
    ------
    TumblerError
        A case is still being written by a live process.
    """
    out_dir = Path(out_dir)
    man = load_manifest(out_dir)
    busy = [n for n, e in man["cases"].items() if writer_alive(e)]
    if busy:
        raise TumblerError(
            f"{out_dir}: {', '.join(f'{n}.h5' for n in busy)} still being written by "
            f"process {', '.join(str(man['cases'][n]['running']['pid']) for n in busy)}; "
            "stop it first (SIGTERM saves a checkpoint; the same run command resumes)")
    return {n: out_dir / f"{n}.h5" for n in case_names
            if case_finished(man["cases"].get(n, {}), out_dir / f"{n}.h5", 0.0)}


# ---------------------------------------------------------------- the paper's numbers

def paper_consistency(paper: dict = PAPER) -> dict:
    """The paper's k_n and gamma_n from its own formulas, against the values it quotes.

    ``gamma_n = ln(e) / t_c`` and ``k_n = m_eff [(pi / t_c)^2 + gamma_n^2]`` (Sec. II), for a
    pair of its 2 mm beads and for bead-wall contact (``m_eff = m``); and the bead diameter
    for which the quoted numbers would hold.

    Returns
    -------
    dict
        Rates in 1/s, stiffnesses in N/m, damping coefficients in kg/s, diameters in m.
    """
    rho, tc, e = paper["density_kg_m3"], paper["collision_time_s"], paper["restitution"]
    gamma = math.log(e) / tc                       # [1/s]; negative as the paper writes it
    factor = (math.pi / tc) ** 2 + gamma ** 2      # [1/s^2]
    m2 = rho * math.pi / 6 * paper["bed_diameter_m"] ** 3
    m_eff_quoted = paper["k_n_quoted_n_m"] / factor
    d_pair = (6 * 2 * m_eff_quoted / (math.pi * rho)) ** (1 / 3)
    return {
        "gamma_n_1_s": gamma,
        "k_n_pair_2mm_n_m": m2 / 2 * factor,
        "k_n_wall_2mm_n_m": m2 * factor,
        "damping_2_gamma_meff_pair_2mm_kg_s": 2 * abs(gamma) * m2 / 2,
        "k_n_quoted_n_m": paper["k_n_quoted_n_m"],
        "gamma_n_quoted_kg_s": paper["gamma_n_quoted_kg_s"],
        "pair_diameter_matching_quoted_k_n_m": d_pair,
        "damping_2_gamma_meff_at_that_diameter_kg_s": 2 * abs(gamma) * m_eff_quoted,
    }


# ---------------------------------------------------------------- one case's run records

@dataclass
class CaseRun:
    """One analysed run: its file, scene, results and analysis window [s]."""

    name: str
    h5: Path
    scene: object
    results: dict
    spin_up_s: float = 0.0
    window_end_s: float = math.inf


def case_runs(runs: dict, spin_up_s=0.0, window_end_s=math.inf) -> dict:
    """Case name -> :class:`CaseRun` of run files written by ``sim`` (scene and results)."""
    import h5py

    from sim.output import read_results
    from sim.scene import parse_scene

    out = {}
    for name, h5 in runs.items():
        with h5py.File(h5, "r") as f:
            scene_text = f["sim"].attrs["scene_toml"]
        out[name] = CaseRun(name, Path(h5), parse_scene(scene_text, where=str(h5)),
                            read_results(h5), float(spin_up_s), float(window_end_s))
    return out


def _rotation(h5):
    from sim.output import read_diagnostics

    d = read_diagnostics(h5)
    return d[d["phase"] == 1]


def rotation_reached_s(h5) -> float:
    """Rotation time [s] a run reached (its last diagnostics sample; a resumed, extended
    run's scene still holds the duration it was started with)."""
    rot = _rotation(h5)
    return float(rot["t_s"].max()) if len(rot) else 0.0


def max_overlap(h5) -> float:
    """Largest overlap over diameter of the rotation (the run's diagnostics)."""
    rot = _rotation(h5)
    return float(rot["max_overlap_ratio"].max()) if len(rot) else float("nan")


def bed_frames(h5, scene, t0, every_s=0.5, t_end=math.inf):
    """Positions (N, 3) and radii of the whole bed at times ``t0 <= t < t_end``.

    From the run's snapshots; a run without snapshots whose tracks cover every bead
    (``bed_track_fraction = 1``, e.g. the LIGGGHTS cross-validation's) gives its track
    samples every ``every_s`` instead, with the nominal bead radius. Otherwise nothing:
    the top of a subset of the bed is not the free surface.
    """
    import h5py

    from sim.output import read_results
    from tumblerlab.trackfile import iter_tracks

    with h5py.File(h5, "r") as f:
        if "sim/snapshots" in f:
            radii = f["sim/particles/radii_m"][...]
            ts = f["sim/snapshots/t_s"][...]
            for i in np.nonzero((ts >= t0) & (ts < t_end))[0]:
                yield f["sim/snapshots/positions_m"][i], radii
            return
    if scene.output.bed_track_fraction < 1.0:
        return
    pos, t = [], None
    for tr in iter_tracks(h5):
        if t is None:
            t = tr.data["t"].to_numpy()
        if len(tr.data) == len(t):
            pos.append(tr.data[["x", "y", "z"]].to_numpy())
    if t is None or len(pos) < read_results(h5).get("n_bed", 0):
        return
    P = np.stack(pos, axis=1)
    radii = np.full(P.shape[1], scene.bed.diameter_m / 2)
    step = max(1, int(round(every_s / scene.output.bed_track_interval_s)))
    for i in np.nonzero((t >= t0) & (t < t_end))[0][::step]:
        yield P[i], radii


def case_surface(case: CaseRun, rng, n_resamples=2000):
    """Free surface at the equator and dynamic angle of repose of one run.

    The profile and the line-fit angles come from the bed's snapshots
    (:func:`compare.surface_profile` of :func:`bed_frames`), the centre-of-mass angle from
    the run's diagnostics (``surface_angle_rad``, :func:`sim.observables.surface_angle_com`)
    in 0.5 s blocks; both over the case's window.

    Returns
    -------
    profile : pandas.DataFrame
    angles : dict
        :func:`compare.angle_of_repose`.
    samples : dict
        ``com`` (block means) and ``fit`` (one per snapshot) [deg].
    """
    from compare import angle_of_repose, block_means, surface_profile

    sc, t0, t_end = case.scene, case.spin_up_s, case.window_end_s
    frames = list(bed_frames(case.h5, sc, t0, t_end=t_end))
    prof, fit = surface_profile(frames, sc.bed.diameter_m, sc.tumbler.radius_m)
    rot = _rotation(case.h5)
    rot = rot[(rot["t_s"] >= t0) & (rot["t_s"] < t_end)]
    com = block_means(rot["t_s"], rot["surface_angle_rad"], 0.5)
    ang = angle_of_repose(com, fit, rng, snapshots=len(frames), n_resamples=n_resamples)
    return prof, ang, {"com": np.degrees(com), "fit": np.degrees(fit)}


# ---------------------------------------------------------------- the analysis

def _checked_runs(runs: dict) -> list:
    names = list(runs)
    by_file = {}
    for n, p in runs.items():
        by_file.setdefault(Path(p).resolve(), []).append(n)
    twice = [ns for ns in by_file.values() if len(ns) > 1]
    if twice:   # circulations are labelled by their file: one file, one case
        raise TumblerError(f"runs {', '.join(twice[0])} are the same file "
                           f"{runs[twice[0][0]]}; give each case its own run")
    if len(names) < 2 or names[0] != "smooth":
        raise TumblerError(f"needs the smooth case (first) and a rough one; found {names}")
    return names


def _steady_circulations(info, names, settings, rng, progress):
    """Every case's complete circulations that start after the spin-up and end by the
    window's end, labelled ``case``; and the loaded data."""
    from compare import load_circulations

    data = load_circulations([info[n].h5 for n in names], settings.circulations,
                             progress=progress, rng=rng)
    circ = data.complete.copy()
    label_of = {str(info[n].h5): n for n in names}
    circ["case"] = [label_of.get(str(f), str(f)) for f in circ["file"]]
    start = circ["start_time_s"].to_numpy()
    end = start + circ["period_s"].to_numpy()
    keep = (start >= settings.spin_up_s) & (end <= settings.window_end_s)
    return data, circ[keep]


def _near_wall_tables(circ, names, near, settings, rng) -> dict:
    from compare import (fold_check, near_wall_differences, near_wall_statistics,
                         statistics_by_start_x)

    n = settings.n_resamples
    tables = {"near_wall": near_wall_statistics(circ, names, near, rng=rng, n_resamples=n),
              "differences": near_wall_differences(circ, names, near, rng=rng,
                                                   n_resamples=n),
              "by_start_x": statistics_by_start_x(circ, names, near, rng=rng, n_resamples=n)}
    near_all = pd.concat([near[c].select(circ[circ["case"] == c]) for c in names])
    tables["fold_check"] = fold_check(near_all, n_resamples=n, rng=rng) \
        if len(near_all) else pd.DataFrame()
    return tables


def _surface_and_slip_tables(info, names, settings, rng) -> dict:
    from compare import wall_slip
    from tumblerlab.trackfile import iter_tracks

    profiles, angles, slip = [], [], []
    for n in names:
        prof, ang, _ = case_surface(info[n], rng, settings.n_resamples)
        profiles.append(prof.assign(case=n))
        angles.append({"case": n, **ang})
    for n in names:
        c, sc = info[n], info[n].scene
        s = wall_slip(iter_tracks(c.h5), sc.tumbler.radius_m, sc.tumbler.omega_rad_s,
                      sc.bed.diameter_m, t_min_s=c.spin_up_s, t_max_s=c.window_end_s)
        slip += [{"case": n, **row} for row in s.to_dict("records")]
    return {"surface_profile": pd.concat(profiles, ignore_index=True),
            "angle_of_repose": pd.DataFrame(angles), "bed_slip": pd.DataFrame(slip)}


def _tracer_tables(circ, names, info, settings, rng) -> dict:
    from compare import statistics_by_start_depth, tracer_experiment, tracer_rows

    d_bed = min(info[n].scene.bed.diameter_m for n in names)
    in_x = StartSelection(abs_x_range_m=settings.abs_x_range_m)
    tables = {"by_start_depth": statistics_by_start_depth(
        circ, in_x, rng=rng, depth_bin_m=d_bed, n_resamples=settings.n_resamples)}
    if circ.loc[tracer_rows(circ), "track"].nunique() >= 2:   # several tracers: "exp"
        d_tracer = max(t.diameter_m for n in names for t in info[n].scene.tracers)
        tables.update(tracer_experiment(circ, names, settings.near_wall(d_bed, d_tracer),
                                        rng, n_resamples=settings.n_resamples,
                                        bed_diameter_m=d_bed))
    return tables


def _mean_path_tables(info, names, settings):
    from compare import (block_fields, layer_thickness_summary, layer_topography,
                         mean_trajectories, mean_trajectory_differences)
    from tumblerlab.trackfile import iter_tracks

    tables, paths, topo = [], {}, []
    for n in names:
        c, sc = info[n], info[n].scene
        R, d, omega = sc.tumbler.radius_m, sc.bed.diameter_m, sc.tumbler.omega_rad_s
        fields = block_fields(lambda: iter_tracks(c.h5), R, d, c.spin_up_s, c.window_end_s,
                              settings.mean_field)
        tolerance = settings.circulations.bed_tolerance_fraction * omega * R
        table, paths[n] = mean_trajectories(fields, d, omega, tolerance, settings.mean_field)
        tables.append(table.assign(case=n)[["case", *table.columns]])
        t = layer_topography(fields[0], fields[2], d)
        topo.append(t.assign(case=n)[["case", *t.columns]])
    mt, topo = pd.concat(tables, ignore_index=True), pd.concat(topo, ignore_index=True)
    return {"mean_trajectories": mt,
            "mean_trajectory_differences": mean_trajectory_differences(mt, names),
            "layer_topography": topo,
            "layer_thickness": layer_thickness_summary(
                topo, info[names[0]].scene.tumbler.radius_m)}, paths


def _run_facts(info, names, data, circ, near, settings, wall_s_record) -> pd.DataFrame:
    facts = []
    for n in names:
        c, r, sc = info[n], info[n].results, info[n].scene
        of_run = data.tracks["file"] == str(c.h5)
        reached_s = rotation_reached_s(c.h5)
        facts.append({"case": n, "wall": sc.wall.kind,
                      "wall_particle_diameter_m": sc.wall.particle_diameter_m,
                      "bed_diameter_m": sc.bed.diameter_m, "n_bed": r.get("n_bed"),
                      "n_wall_particles": r.get("n_wall_particles"),
                      "fill_reached": r.get("settle", {}).get("fill_fraction_reached"),
                      "duration_s": reached_s, "dt_s": sc.dt_s,
                      "steady_time_s": r.get("steady_time_s"),
                      "spin_up_discarded_s": c.spin_up_s,
                      "window_end_s": min(settings.window_end_s, reached_s),
                      "max_overlap_ratio": max_overlap(c.h5),
                      "fixed_bed_share_median": float(data.tracks.loc[
                          of_run, "fixed_bed_fraction"].median()),
                      "tracks": int(of_run.sum()),
                      "complete_circulations_steady": int((circ["case"] == n).sum()),
                      "near_wall_circulations": len(near[n].select(circ[circ["case"] == n])),
                      # the run's own record spans every session, this folder's too
                      "wall_s": r.get("wall_s") or (wall_s_record or {}).get(n)})
    return pd.DataFrame(facts)


def analyse(out_dir: Path, runs: dict, settings: ValidationSettings | None = None, *,
            wall_s_record: dict | None = None, figures=True, progress=True) -> dict:
    """Analyse finished runs: the validation's tables, summary and figures.

    Parameters
    ----------
    out_dir : Path
        Output folder: ``tables/*.csv``, ``summary.md``, ``figures/*.png``.
    runs : dict
        Case name -> run file written by ``sim`` (the first ``smooth``; one file each).
    settings : ValidationSettings, optional
    wall_s_record : dict, optional
        Case name -> wall time [s] for runs whose own record lacks it (the manifest's).
    figures, progress : bool

    Returns
    -------
    dict
        Table name -> pandas.DataFrame (also written to ``out_dir/tables``).

    Raises
    ------
    TumblerError
        Fewer than two runs, the first not ``smooth``, or one file under two names.
    """
    from compare import make_figures, single_tracer_power, summary_markdown

    settings = settings or ValidationSettings()
    names = _checked_runs(runs)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(settings.seed)
    info = case_runs(runs, settings.spin_up_s, settings.window_end_s)
    data, circ = _steady_circulations(info, names, settings, rng, progress)
    near = {n: settings.near_wall(info[n].scene.bed.diameter_m) for n in names}
    tables = _near_wall_tables(circ, names, near, settings, rng)
    tables.update(_surface_and_slip_tables(info, names, settings, rng))
    tables["single_tracer"] = single_tracer_power(
        circ, names, StartSelection(abs_x_range_m=settings.abs_x_range_m), rng)
    # last: they draw from rng after every table above, which keeps those as they were
    tables.update(_tracer_tables(circ, names, info, settings, rng))
    mean_paths, paths = _mean_path_tables(info, names, settings)
    tables.update(mean_paths)
    tables["runs"] = _run_facts(info, names, data, circ, near, settings, wall_s_record)
    tables["paper_consistency"] = pd.DataFrame([paper_consistency()])
    write_tables(out_dir, tables)
    write_circulations(out_dir, circ)
    (out_dir / "summary.md").write_text(summary_markdown(tables, names))
    if figures:
        make_figures(tables, names, out_dir / "figures", paths,
                     info[names[0]].scene.tumbler.radius_m)
    return tables


def write_tables(out_dir: Path, tables: dict):
    """Every table as ``out_dir/tables/<name>.csv`` (6 significant digits)."""
    tdir = Path(out_dir) / "tables"
    tdir.mkdir(parents=True, exist_ok=True)
    for k, v in tables.items():
        v.to_csv(tdir / f"{k}.csv", index=False, float_format="%.6g")


#: Columns of ``tables/circulations.csv.gz``: what restating an interval needs (the run,
#: the start time for the time blocks, the start for the selections, the quantities).
CIRCULATION_TABLE_COLUMNS = ("case", "run", "track", "start_time_s", "start_x_m",
                             "start_abs_x_m", "start_depth_m", "start_wall_distance_m",
                             "drift_m", "displacement_m", "period_s")


def write_circulations(out_dir: Path, circ: pd.DataFrame) -> Path:
    """The steady window's complete circulations as ``out_dir/tables/circulations.csv.gz``.

    One row per circulation (:data:`CIRCULATION_TABLE_COLUMNS`; ``run`` is the run file's
    name), gzip-compressed, 6 significant digits: small enough to commit, so that the
    block-bootstrap intervals (:func:`compare.stats.block_intervals`) and any later
    statistic can be recomputed without the runs.
    """
    tdir = Path(out_dir) / "tables"
    tdir.mkdir(parents=True, exist_ok=True)
    table = circ.assign(run=[Path(str(f)).name for f in circ["file"]])
    path = tdir / "circulations.csv.gz"
    table[list(CIRCULATION_TABLE_COLUMNS)].to_csv(path, index=False, float_format="%.6g",
                                                  compression={"method": "gzip",
                                                               "mtime": 0})
    return path


def angle_table(runs: dict, spin_up_s: float, window_end_s=math.inf, *, seed=2015,
                n_resamples=2000):
    """Dynamic angle of repose of any runs, and each run's difference to the first.

    For checks that need no circulations, e.g. the same pair of walls at two time steps:
    the centre-of-mass angle (0.5 s blocks of the diagnostics) and the line fit to the
    equatorial profile (snapshots), as in :func:`analyse`.

    Returns
    -------
    angles, differences : pandas.DataFrame
        Per run; per run after the first and per measure (``com``, ``fit``): the
        difference of means to the first run [deg] with its bootstrap interval and Welch p.
    """
    from compare import two_sample

    rng = np.random.default_rng(seed)
    info = case_runs(runs, spin_up_s, window_end_s)
    rows, samples = [], {}
    for n, case in info.items():
        _, ang, samples[n] = case_surface(case, rng, n_resamples=n_resamples)
        rows.append({"run": n, "dt_s": case.scene.dt_s,
                     "duration_s": rotation_reached_s(case.h5), **ang})
    first, diffs = next(iter(info)), []
    for n in list(info)[1:]:
        for key in ("com", "fit"):
            diffs.append({"a": n, "b": first, "measure": key,
                          **two_sample(samples[n][key], samples[first][key],
                                       n_resamples=n_resamples, rng=rng)})
    return pd.DataFrame(rows), pd.DataFrame(diffs)


# ------------------------------------------------- what the committed tables can decide

#: Circulations per wall of the table "what a lab recording of N circulations can decide".
DECIDABLE_N = (5, 7, 10, 20, 50, 100)


def _t(p, dof):
    from scipy import stats

    return float(stats.t.ppf(p, dof)) if dof >= 1 else math.nan


def decidable_by_n(std_a_m, std_b_m, inflation_a=1.0, inflation_b=1.0, *,
                   n_values=DECIDABLE_N, confidence=0.95, power=0.8) -> pd.DataFrame:
    """Half-widths and the smallest detectable difference of N circulations per wall.

    A recording of N successive circulations of one tracer with per-circulation standard
    deviation ``s`` and serial-correlation inflation ``f`` ((1 + rho) / (1 - rho),
    :func:`compare.power.serial_correlation`) holds ``N / f`` independent ones. The
    ``confidence`` half-width of its mean is ``t(n_eff - 1) s / sqrt(n_eff)``; the smallest
    difference of two walls' means that a two-sided test at ``1 - confidence`` detects
    with probability ``power`` is ``(t(1 - alpha / 2) + t(power)) se`` with ``se^2 =
    s_a^2 f_a / N + s_b^2 f_b / N`` and Welch-Satterthwaite degrees of freedom.

    Returns
    -------
    pandas.DataFrame
        Per N: ``n_per_wall, n_eff_a, n_eff_b, half_width_a_m, half_width_b_m,
        difference_se_m, dof, min_detectable_difference_m`` (NaN below 2 independent
        circulations).
    """
    rows = []
    for n in n_values:
        na, nb = n / inflation_a, n / inflation_b
        va, vb = std_a_m ** 2 / na, std_b_m ** 2 / nb
        ok = na >= 2 and nb >= 2
        dof = (va + vb) ** 2 / (va ** 2 / (na - 1) + vb ** 2 / (nb - 1)) if ok else math.nan
        se = math.sqrt(va + vb)
        half = 0.5 + confidence / 2
        rows.append({"n_per_wall": n, "n_eff_a": na, "n_eff_b": nb,
                     "half_width_a_m": _t(half, na - 1) * math.sqrt(va) if na >= 2
                     else math.nan,
                     "half_width_b_m": _t(half, nb - 1) * math.sqrt(vb) if nb >= 2
                     else math.nan,
                     "difference_se_m": se, "dof": dof,
                     "min_detectable_difference_m": (_t(half, dof) + _t(power, dof)) * se
                     if ok else math.nan})
    return pd.DataFrame(rows)


def whole_blocks(window_start_s, window_end_s, period_s, block_periods=None) -> int:
    """Whole time blocks a run's steady window gives :func:`compare.stats.block_intervals`.

    Circulations start from ``window_start_s`` and end by ``window_end_s``, so their starts
    span about ``window_end_s - window_start_s - period_s``; a block is ``block_periods``
    (:data:`compare.stats.BLOCK_PERIODS`) periods long.
    """
    from compare.stats import BLOCK_PERIODS

    block = (block_periods or BLOCK_PERIODS) * period_s
    span = max(window_end_s - window_start_s - period_s, 0.0)
    return int(math.floor(span / block + 1e-9))
