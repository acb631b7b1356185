"""Reproduce the smooth-versus-rough findings of d'Ortona et al. (2015) with sim and compare.

The study runs one DEM case per wall (smooth, and rough walls of two bead sizes) through
:func:`sim.tumbler.run_scene`, one case at a time, and analyses the runs through the public
API of :mod:`compare` (circulations, drift, displacement, periods, bootstrap intervals,
two-sample tests). The free surface and the dynamic angle of repose, which ``compare`` does
not measure, come from the run's snapshots and diagnostics (:mod:`sim.output`).

::

    python bench/validate_paper.py --scale pilot -o OUT       # about 40 min on one core
    python bench/validate_paper.py --scale full -o OUT --threads 16   # days of CPU
    python bench/validate_paper.py --scale smoke -o OUT       # seconds: the plumbing

Resumable: a case whose output is finished is not run again; an interrupted case (Ctrl-C,
SIGTERM, a crash) resumes from its checkpoint (``OUT/<case>.h5.checkpoint``). The wall
time of every session of every case is appended to ``OUT/manifest.json``. ``--analyse``
only re-analyses what is there. Scenes: ``bench/validation_scenes/<scale>_<case>.toml``.

Outputs (``OUT/``): ``<case>.h5`` (runs), ``manifest.json`` (run times, scenes, status),
``tables/*.csv`` and ``summary.md`` (the tables of docs/validation.md), ``figures/*.png``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SCENES = HERE / "validation_scenes"

#: Cases per scale: (case name, scene file). The first case is the smooth reference.
SCALES = {
    "smoke": (("smooth", "smoke_smooth.toml"), ("rough6", "smoke_rough6.toml")),
    "pilot": (("smooth", "pilot_smooth.toml"), ("rough6", "pilot_rough6.toml"),
              ("rough4", "pilot_rough4.toml")),
    "mid": (("smooth", "mid_smooth.toml"), ("rough2", "mid_rough2.toml"),
            ("rough4", "mid_rough4.toml")),
    "exp": (("smooth", "exp_smooth.toml"), ("rough4", "exp_rough4.toml")),
    "full": (("smooth", "full_smooth.toml"), ("rough2", "full_rough2.toml"),
             ("rough4", "full_rough4.toml")),
}

#: The paper's standard parameters (Sec. II) for the consistency check of k_n, gamma_n.
PAPER = {"bed_diameter_m": 2e-3, "density_kg_m3": 1308.0, "collision_time_s": 1e-4,
         "restitution": 0.87, "k_n_quoted_n_m": 7.32e4, "gamma_n_quoted_kg_s": 0.206,
         "recirculation_smooth_s": 2.14, "recirculation_rough_s": 2.04}


@dataclass(frozen=True)
class Selection:
    """Which circulations the near-wall statistics use (the paper's Figs. 10, 11, 20).

    Attributes
    ----------
    abs_x_m : (float, float)
        Range [m] of the start's ``|x|`` (folded about the equator): around 0.03 m.
    wall_layers : float
        Largest start distance from the wall ``R - |r|``, in bed diameters (1.5: the
        layer touching the wall).
    """

    abs_x_m: tuple = (0.025, 0.035)
    wall_layers: float = 1.5


#: One colour per case in the figures, in the order the cases are given (smooth first).
CASE_COLOURS = ("tab:blue", "tab:red", "tab:orange", "tab:green", "tab:purple", "tab:brown",
                "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
#: How circulations are found, the same for every case. A fixed-bed sample moves at less
#: than half the wall speed relative to the solid body, measured from position differences
#: over neighbouring samples (0.04 s): the instantaneous DEM velocities of coarse beads rattle
#: by tenths of the wall speed, and the smooth-wall bed slips (docs/validation.md), so the
#: default fifth of the wall speed classed most of the bed as flowing. Drift, displacement
#: and period run from start to start and do not depend on this tolerance beyond which
#: starts are detected.
ANALYSIS_OPTIONS = {"bed_tolerance_fraction": 0.5, "use_recorded_velocity": False}


# ---------------------------------------------------------------- running

def _load_manifest(out_dir: Path) -> dict:
    path = out_dir / "manifest.json"
    if path.exists():
        return json.loads(path.read_text())
    return {"cases": {}}


def _save_manifest(out_dir: Path, manifest: dict, case: str | None = None):
    """Write the manifest; with ``case``, only that case's entry changes on disk, so that
    cases run side by side into one folder (one process each) keep each other's records."""
    if case is not None:
        entry, scale = manifest["cases"][case], manifest.get("scale")
        manifest = _load_manifest(out_dir)
        manifest.setdefault("cases", {})[case] = entry
        if scale is not None:
            manifest["scale"] = scale
    tmp = out_dir / f"manifest.json.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1, default=float))
    tmp.replace(out_dir / "manifest.json")


def _writer_alive(entry: dict) -> bool:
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


def _finished(entry: dict, h5_path: Path, duration_s: float) -> bool:
    """True when the manifest records a finished session of at least ``duration_s``."""
    done = [s for s in entry.get("sessions", []) if s["status"] == "finished"]
    return h5_path.exists() and bool(done) and \
        done[-1].get("duration_s", 0.0) >= duration_s * (1 - 1e-9)


def run_cases(scale: str, out_dir: Path, *, threads=1, duration_s=None, progress=True,
              only=None) -> dict:
    """Run every case of ``scale`` not yet finished, one after the other.

    Parameters
    ----------
    scale : {"smoke", "pilot", "full"}
    out_dir : Path
        Output folder (created).
    threads : int
        Engine threads per case.
    duration_s : float, optional
        Simulated rotation time [s]; default the scene's ``[time] duration_s``.
    progress : bool
        tqdm progress bars of the runs.
    only : sequence of str, optional
        Case names to run (default all).

    Returns
    -------
    dict
        The manifest (also written to ``out_dir/manifest.json``).
    """
    from sim.checkpoint import checkpoint_path
    from sim.scene import load_scene
    from sim.tumbler import run_scene

    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = _load_manifest(out_dir)
    manifest["scale"] = scale
    for name, scene_file in SCALES[scale]:
        if only and name not in only:
            continue
        scene_path = SCENES / scene_file
        scene = load_scene(scene_path)
        if duration_s is not None:
            scene.time.duration_s = float(duration_s)
        h5 = out_dir / f"{name}.h5"
        entry = manifest["cases"].setdefault(name, {"scene": str(scene_path.relative_to(
            HERE.parent)), "sessions": []})
        entry["duration_s"] = scene.time.duration_s
        if _finished(entry, h5, scene.time.duration_s):
            print(f"{name}: finished earlier ({h5})", flush=True)
            continue
        resume = checkpoint_path(h5).exists()
        print(f"{name}: {'resuming' if resume else 'starting'} {scene_file} -> {h5} "
              f"({scene.time.duration_s:g} s, {threads} thread(s))", flush=True)
        t0 = time.perf_counter()
        started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        status = "crashed"
        entry["running"] = {"pid": os.getpid(), "host": socket.gethostname(),
                            "started_utc": started}
        _save_manifest(out_dir, manifest, name)
        try:
            result = run_scene(scene, h5, threads=threads, resume=resume, progress=progress)
            status = result.status
        finally:
            entry.pop("running", None)
            entry["sessions"].append({"started_utc": started, "resumed": resume,
                                      "wall_s": time.perf_counter() - t0,
                                      "status": status, "threads": threads,
                                      "duration_s": scene.time.duration_s})
            entry["wall_s_total"] = sum(s["wall_s"] for s in entry["sessions"])
            _save_manifest(out_dir, manifest, name)
        if status != "finished":
            print(f"{name}: {status}; run the same command again to resume", flush=True)
            raise SystemExit(130)
    return manifest


# ---------------------------------------------------------------- analysis

def paper_consistency() -> dict:
    """The paper's k_n and gamma_n from its own formulas, against the values it quotes.

    ``gamma_n = ln(e) / t_c`` and ``k_n = m_eff [(pi / t_c)^2 + gamma_n^2]`` (Sec. II), for a
    pair of its 2 mm beads and for bead-wall contact (``m_eff = m``); and the bead diameter
    for which the quoted numbers would hold.
    """
    rho, tc, e = PAPER["density_kg_m3"], PAPER["collision_time_s"], PAPER["restitution"]
    gamma = math.log(e) / tc                       # [1/s]; negative as the paper writes it
    factor = (math.pi / tc) ** 2 + gamma ** 2      # [1/s^2]

    def mass(d):
        return rho * math.pi / 6 * d ** 3

    m2 = mass(PAPER["bed_diameter_m"])
    m_eff_quoted = PAPER["k_n_quoted_n_m"] / factor
    d_pair = (6 * 2 * m_eff_quoted / (math.pi * rho)) ** (1 / 3)
    return {
        "gamma_n_1_s": gamma,
        "k_n_pair_2mm_n_m": m2 / 2 * factor,
        "k_n_wall_2mm_n_m": m2 * factor,
        "damping_2_gamma_meff_pair_2mm_kg_s": 2 * abs(gamma) * m2 / 2,
        "k_n_quoted_n_m": PAPER["k_n_quoted_n_m"],
        "gamma_n_quoted_kg_s": PAPER["gamma_n_quoted_kg_s"],
        "pair_diameter_matching_quoted_k_n_m": d_pair,
        "damping_2_gamma_meff_at_that_diameter_kg_s": 2 * abs(gamma) * m_eff_quoted,
    }


def _case_info(paths: dict) -> dict:
    from sim.output import read_results
    from sim.scene import parse_scene
    import h5py

    info = {}
    for name, h5 in paths.items():
        with h5py.File(h5, "r") as f:
            scene_text = f["sim"].attrs["scene_toml"]
        scene = parse_scene(scene_text, where=str(h5))
        res = read_results(h5)
        info[name] = {"h5": h5, "scene": scene, "results": res}
    return info


def _spin_up_s(res: dict, spin_up_s: float) -> float:
    """Time [s] before which circulations are discarded: the scale's fixed spin-up, the
    same for every case (the run's own ``steady_time_s`` is reported, not used: with
    965 beads it fires at random, at 4.5 s in one pilot case and never in the others)."""
    return float(spin_up_s)


#: Rotation time [s] discarded before circulations count, per scale, for every case. The
#: pilot's surface angle reaches its plateau within 0.5-1 s (0.5 s window means of the
#: diagnostics), but its kinetic energy fluctuates by +-15 % between windows (965 beads).
SPIN_UP_S = {"smoke": 0.5, "pilot": 1.0, "mid": 1.5, "exp": 2.0, "full": 3.0}

#: Near-wall selection per scale (the smoke scene's 3 cm sphere has no |x| = 3 cm).
SELECTIONS = {"smoke": Selection(abs_x_m=(0.0, 0.02), wall_layers=3.0)}


def analyse(out_dir: Path, scale: str, *, selection: Selection | None = None, seed=2015,
            n_resamples=2000, figures=True, progress=True, runs: dict | None = None,
            spin_up_s: float | None = None, window_end_s: float = math.inf,
            mean_field: dict | None = None) -> dict:
    """Analyse the finished cases of ``out_dir``: tables, figures and a summary.

    Parameters
    ----------
    runs : dict, optional
        Case name -> output file of runs made elsewhere (another scale's scenes, a
        cluster, ``bench/crossval_liggghts.py``), analysed instead of ``out_dir``'s
        cases; the first must be ``smooth``. Results go to ``out_dir``.
    spin_up_s : float, optional
        Rotation time discarded before circulations count (default: the scale's).
    window_end_s : float, optional
        Rotation time after which nothing counts (circulations must end by then), so
        that runs of different lengths are compared over the same window.
    mean_field : dict, optional
        Settings of the mean trajectories (default :data:`MEAN_FIELD`).

    Returns
    -------
    dict
        Table name -> pandas.DataFrame (also written to ``out_dir/tables``).
    """
    import pandas as pd
    from compare import (CirculationOptions, describe_sample, fold_check, load_circulations,
                         two_sample, case_statistics)

    rng = np.random.default_rng(seed)
    selection = selection or SELECTIONS.get(scale, Selection())
    if runs:
        names = list(runs)
        by_file = {}
        for n, p in runs.items():
            by_file.setdefault(Path(p).resolve(), []).append(n)
        twice = [ns for ns in by_file.values() if len(ns) > 1]
        if twice:   # circulations are labelled by their file: one file, one case
            raise SystemExit(f"runs {', '.join(twice[0])} are the same file "
                             f"{runs[twice[0][0]]}; give each case its own run")
        info = _case_info({n: Path(p) for n, p in runs.items()})
        man = {"cases": {n: {"duration_s": info[n]["scene"].time.duration_s,
                             "wall_s_total": info[n]["results"].get("wall_s")}
                         for n in names}}
    else:
        man = _load_manifest(out_dir)
        busy = [n for n, e in man["cases"].items() if _writer_alive(e)]
        if busy:
            raise SystemExit(
                f"{out_dir}: {', '.join(f'{n}.h5' for n in busy)} still being written by "
                f"process {', '.join(str(man['cases'][n]['running']['pid']) for n in busy)}; "
                "stop it first (SIGTERM saves a checkpoint; the same run command resumes)")
        names = [n for n, _ in SCALES[scale]
                 if _finished(man["cases"].get(n, {}), out_dir / f"{n}.h5", 0.0)]
        info = _case_info({n: out_dir / f"{n}.h5" for n in names})
    if len(names) < 2 or names[0] != "smooth":
        raise SystemExit(f"{out_dir}: needs the smooth case and a rough one finished; "
                         f"found {names}")
    out_dir.mkdir(parents=True, exist_ok=True)
    spin_up = SPIN_UP_S.get(scale, 1.0) if spin_up_s is None else float(spin_up_s)
    data = load_circulations([info[n]["h5"] for n in names],
                             CirculationOptions(**ANALYSIS_OPTIONS), progress=progress, rng=rng)
    circ = data.complete.copy()
    label_of = {}
    for n in names:
        label_of[str(info[n]["h5"])] = n
    circ["wall"] = [label_of.get(str(f), str(f)) for f in circ["file"]]
    # discard the spin-up: circulations that start before the flow is steady
    keep = np.zeros(len(circ), bool)
    for n in names:
        sc = info[n]["scene"]
        t0 = _spin_up_s(info[n]["results"], spin_up)
        info[n]["spin_up_s"] = t0
        info[n]["window_end_s"] = window_end_s
        start = circ["start_time_s"].to_numpy()
        keep |= (circ["wall"].to_numpy() == n) & (start >= t0) & \
            (start + circ["period_s"].to_numpy() <= window_end_s)
    circ = circ[keep]
    circ["case"] = circ["wall"]
    tables = {}

    # 1. near-wall starts around |x| = 0.03 m, per case and smooth minus rough
    rows, diffs = [], []
    near = {}
    for n in names:
        d = info[n]["scene"].bed.diameter_m
        g = circ[circ["wall"] == n]
        sel = g[(g["start_abs_x_m"] >= selection.abs_x_m[0]) &
                (g["start_abs_x_m"] <= selection.abs_x_m[1]) &
                (g["start_wall_distance_m"] <= selection.wall_layers * d)]
        near[n] = sel
        for q in ("drift_m", "displacement_m", "period_s"):
            rows.append({"case": n, "starts": "near wall, abs(x) ~ 0.03 m", "quantity": q,
                         **describe_sample(sel[q], n_resamples=n_resamples, rng=rng)})
        near_tracks = int(sel["track"].nunique())
        rows[-3:] = [{**r, "distinct_tracks": near_tracks} for r in rows[-3:]]
        for q in ("period_s",):
            rows.append({"case": n, "starts": "all (steady flow)", "quantity": q,
                         "distinct_tracks": int(g["track"].nunique()),
                         **describe_sample(g[q], n_resamples=n_resamples, rng=rng)})
    tables["near_wall"] = pd.DataFrame(rows)
    smooth = names[0]
    for n in names[1:]:
        for q in ("drift_m", "displacement_m", "period_s"):
            diffs.append({"a": smooth, "b": n, "starts": "near wall, abs(x) ~ 0.03 m",
                          "quantity": q, **two_sample(near[smooth][q], near[n][q],
                                                      n_resamples=n_resamples, rng=rng)})
        a, b = circ[circ["wall"] == smooth], circ[circ["wall"] == n]
        diffs.append({"a": smooth, "b": n, "starts": "all (steady flow)",
                      "quantity": "period_s",
                      **two_sample(a["period_s"], b["period_s"], n_resamples=n_resamples,
                                   rng=rng)})
    tables["differences"] = pd.DataFrame(diffs)

    # 2. dependence on the start position: near-wall starts binned by |x|
    wall_near = pd.concat([circ[(circ["wall"] == n) & (
        circ["start_wall_distance_m"] <= selection.wall_layers *
        info[n]["scene"].bed.diameter_m)] for n in names])
    st = case_statistics(wall_near, x_bin_m=0.01, min_count=5, n_resamples=n_resamples,
                         rng=rng)
    tables["by_start_x"] = st[st["binning"] == "abs_x"].reset_index(drop=True) if len(st) \
        else pd.DataFrame(columns=["case", "binning", "bin_low_m", "bin_high_m", "quantity",
                                   "count", "mean", "mean_ci_low", "mean_ci_high"])
    near_all = pd.concat(near.values())
    tables["fold_check"] = fold_check(near_all, n_resamples=n_resamples, rng=rng) \
        if len(near_all) else pd.DataFrame()

    # 3. free surface at the equator and the dynamic angle of repose
    surf_rows, angle_rows = [], []
    for n in names:
        prof, ang, _ = _surface(info[n], rng)
        prof["case"] = n
        surf_rows.append(prof)
        angle_rows.append({"case": n, **ang})
    tables["surface_profile"] = pd.concat(surf_rows, ignore_index=True)
    tables["angle_of_repose"] = pd.DataFrame(angle_rows)

    # the bed's rotation below the axis (slip at the wall)
    slip = []
    for n in names:
        for row in bed_slip(info[n]["h5"], info[n]["scene"], info[n]["spin_up_s"],
                            info[n]["window_end_s"]):
            slip.append({"case": n, **row})
    tables["bed_slip"] = pd.DataFrame(slip)

    # 4. how many circulations a single tracer needs (resampling the pilot's drift)
    tables["single_tracer"] = single_tracer_power(circ, names, selection, rng)

    # dependence on the start depth, starts at |x| ~ 0.03 m (last: it draws from rng
    # after every table above, which keeps their intervals as they were without it)
    in_x = circ[(circ["start_abs_x_m"] >= selection.abs_x_m[0]) &
                (circ["start_abs_x_m"] <= selection.abs_x_m[1])]
    if len(in_x):
        d_bed = min(info[n]["scene"].bed.diameter_m for n in names)
        sd = case_statistics(in_x, depth_bin_m=d_bed, min_count=5, n_resamples=n_resamples,
                             rng=rng)
        tables["by_start_depth"] = sd[sd["binning"] == "depth"].reset_index(drop=True)
    else:
        tables["by_start_depth"] = tables["by_start_x"].iloc[:0]

    # the experiment's single tracers, where a scene has several (the "exp" scale)
    tracer = _is_tracer(circ)
    if circ.loc[tracer, "track"].nunique() >= 2:
        tables.update(tracer_experiment(
            circ, names, selection, rng, n_resamples=n_resamples,
            d_bed_m=min(info[n]["scene"].bed.diameter_m for n in names),
            d_tracer_m=max(t.diameter_m for n in names for t in info[n]["scene"].tracers)))

    # the paper's own measure: mean trajectories through the mean velocity field
    mt, mean_paths = mean_trajectory_tables(info, names, mean_field or MEAN_FIELD)
    tables.update(mt)
    tables["layer_thickness"] = layer_thickness_summary(
        tables["layer_topography"], info[names[0]]["scene"].tumbler.radius_m)

    # run facts
    facts = []
    for n in names:
        r, sc = info[n]["results"], info[n]["scene"]
        reached_s = _rotation_reached_s(info[n]["h5"])
        facts.append({"case": n, "wall": sc.wall.kind,
                      "wall_particle_diameter_m": sc.wall.particle_diameter_m,
                      "bed_diameter_m": sc.bed.diameter_m, "n_bed": r.get("n_bed"),
                      "n_wall_particles": r.get("n_wall_particles"),
                      "fill_reached": r.get("settle", {}).get("fill_fraction_reached"),
                      "duration_s": reached_s,
                      "dt_s": sc.dt_s,
                      "steady_time_s": r.get("steady_time_s"),
                      "spin_up_discarded_s": info[n]["spin_up_s"],
                      "window_end_s": min(window_end_s, reached_s),
                      "max_overlap_ratio": _max_overlap(info[n]["h5"]),
                      "fixed_bed_share_median": float(data.tracks.loc[
                          data.tracks["file"] == str(info[n]["h5"]),
                          "fixed_bed_fraction"].median()),
                      "tracks": int((data.tracks["file"] == str(info[n]["h5"])).sum()),
                      "complete_circulations_steady": int((circ["wall"] == n).sum()),
                      "near_wall_circulations": len(near[n]),
                      # the run's own record spans every session, this folder's too
                      "wall_s": info[n]["results"].get("wall_s") or
                      man.get("cases", {}).get(n, {}).get("wall_s_total")})
    tables["runs"] = pd.DataFrame(facts)
    tables["paper_consistency"] = pd.DataFrame([paper_consistency()])

    tdir = out_dir / "tables"
    tdir.mkdir(exist_ok=True)
    for k, v in tables.items():
        v.to_csv(tdir / f"{k}.csv", index=False, float_format="%.6g")
    (out_dir / "summary.md").write_text(summary_markdown(tables, names))
    if figures:
        make_figures(tables, wall_near, names, out_dir / "figures", mean_paths,
                     info[names[0]]["scene"].tumbler.radius_m)
    return tables


def bed_slip(h5, scene, spin_up_s, t_end=math.inf) -> list[dict]:
    """How well the bed below the axis turns with the tumbler (:func:`compare.wall_slip`
    on every track of ``h5`` from ``spin_up_s`` to ``t_end``), as a list of row dicts."""
    from compare import wall_slip
    from tumblerlab.trackfile import iter_tracks

    slip = wall_slip(iter_tracks(h5), scene.tumbler.radius_m, scene.tumbler.omega_rad_s,
                     scene.bed.diameter_m, t_min_s=spin_up_s, t_max_s=t_end)
    return slip.to_dict("records")


def _rotation_reached_s(h5) -> float:
    """Rotation time [s] a run reached (its last diagnostics sample; a resumed, extended
    run's scene still holds the duration it was started with)."""
    from sim.output import read_diagnostics

    d = read_diagnostics(h5)
    rot = d[d["phase"] == 1]
    return float(rot["t_s"].max()) if len(rot) else 0.0


def _max_overlap(h5):
    from sim.output import read_diagnostics

    d = read_diagnostics(h5)
    rot = d[d["phase"] == 1]
    return float(rot["max_overlap_ratio"].max()) if len(rot) else float("nan")


def _surface(case: dict, rng, n_resamples=2000):
    """Free-surface profile z(y) at the equator and the dynamic angle of repose.

    The profile is the top ``z + r`` of the highest particle in bins of ``y`` one bed
    diameter wide, among particles with ``|x| < d``, averaged over the snapshots taken in
    steady flow (mean and the standard error across snapshots). The angle of repose is
    the mean over steady flow of the diagnostics' centre-of-mass angle
    (:func:`sim.observables.surface_angle_com`) and of a straight-line fit to the profile,
    with a bootstrap interval over snapshots (profile) and over 0.5 s blocks (centre of mass).

    Returns
    -------
    profile : pandas.DataFrame
    angles : dict
        Means, intervals and counts.
    samples : dict
        ``com`` (block means) and ``fit`` (one per snapshot) [deg].
    """
    import pandas as pd
    from compare import bootstrap_ci
    from sim.output import read_diagnostics

    h5, sc = case["h5"], case["scene"]
    d, R, t0 = sc.bed.diameter_m, sc.tumbler.radius_m, case["spin_up_s"]
    edges = np.arange(-R, R + d, d)
    t_end = case.get("window_end_s", math.inf)
    frames = list(_bed_frames(h5, sc, t0, t_end=t_end))
    tops = np.full((len(frames), len(edges) - 1), np.nan)
    for k, (p, radii) in enumerate(frames):
        m = np.abs(p[:, 0]) < d
        b = np.digitize(p[m, 1], edges) - 1
        top = p[m, 2] + radii[m]
        for j in range(len(edges) - 1):
            sel = top[b == j]
            if sel.size:
                tops[k, j] = sel.max()
    idx = range(len(frames))
    import warnings

    warnings.filterwarnings("ignore", "Mean of empty slice", RuntimeWarning)
    warnings.filterwarnings("ignore", "Degrees of freedom", RuntimeWarning)
    centres = 0.5 * (edges[1:] + edges[:-1])
    count = np.sum(np.isfinite(tops), axis=0)
    ok = count >= max(1, len(idx) // 2)
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(np.where(ok, tops, np.nan), axis=0) if len(idx) else \
            np.full(len(centres), np.nan)
        se = np.nanstd(tops, axis=0, ddof=1) / np.sqrt(np.maximum(count, 1))
    prof = pd.DataFrame({"y_m": centres, "z_top_mean_m": mean, "z_top_se_m": se,
                         "snapshots": count})
    # line fit over the central part of the surface (away from the wall by 2 d)
    fit_angles = []
    inner = np.abs(centres) < (np.sqrt(max(R ** 2 - np.nanmean(mean[ok]) ** 2, 0)) - 2 * d) \
        if ok.any() else np.zeros(len(centres), bool)
    for k in range(len(idx)):
        yy, zz = centres[inner], tops[k, inner]
        g = np.isfinite(zz)
        if g.sum() >= 3:
            fit_angles.append(math.atan(np.polyfit(yy[g], zz[g], 1)[0]))
    diag = read_diagnostics(h5)
    rot = diag[(diag["phase"] == 1) & (diag["t_s"] >= t0) & (diag["t_s"] < t_end)]
    block = np.floor(rot["t_s"].to_numpy() / 0.5)
    com_blocks = rot.groupby(block)["surface_angle_rad"].mean().to_numpy()
    ang = {"angle_com_deg": float(np.degrees(com_blocks.mean())) if len(com_blocks) else np.nan,
           "angle_fit_deg": float(np.degrees(np.mean(fit_angles))) if fit_angles else np.nan,
           "snapshots": len(idx), "blocks": len(com_blocks)}
    for key, vals in (("com", com_blocks), ("fit", np.array(fit_angles))):
        if len(vals) >= 2:
            lo, hi = bootstrap_ci(np.degrees(vals), rng=rng, n_resamples=n_resamples)
        else:
            lo = hi = np.nan
        ang[f"angle_{key}_ci_low_deg"], ang[f"angle_{key}_ci_high_deg"] = lo, hi
    return prof, ang, {"com": np.degrees(com_blocks), "fit": np.degrees(np.array(fit_angles))}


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
        difference of means to the first run with its bootstrap interval and Welch p.
    """
    import pandas as pd
    from compare import two_sample

    rng = np.random.default_rng(seed)
    info = _case_info({n: Path(p) for n, p in runs.items()})
    rows, samples = [], {}
    for n, case in info.items():
        case.update(spin_up_s=float(spin_up_s), window_end_s=float(window_end_s))
        _, ang, samples[n] = _surface(case, rng, n_resamples=n_resamples)
        rows.append({"run": n, "dt_s": case["scene"].dt_s,
                     "duration_s": _rotation_reached_s(case["h5"]), **ang})
    first, diffs = next(iter(info)), []
    for n in list(info)[1:]:
        for key in ("com", "fit"):
            diffs.append({"a": n, "b": first, "measure": key,
                          **two_sample(samples[n][key], samples[first][key],
                                       n_resamples=n_resamples, rng=rng)})
    return pd.DataFrame(rows), pd.DataFrame(diffs)


def _bed_frames(h5, scene, t0, every_s=0.5, t_end=math.inf):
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
    res = read_results(h5)
    if scene.output.bed_track_fraction < 1.0:
        return
    pos, t = [], None
    for tr in iter_tracks(h5):
        if t is None:
            t = tr.data["t"].to_numpy()
        if len(tr.data) == len(t):
            pos.append(tr.data[["x", "y", "z"]].to_numpy())
    if t is None or len(pos) < res.get("n_bed", 0):
        return
    P = np.stack(pos, axis=1)
    radii = np.full(P.shape[1], scene.bed.diameter_m / 2)
    step = max(1, int(round(every_s / scene.output.bed_track_interval_s)))
    for i in np.nonzero((t >= t0) & (t < t_end))[0][::step]:
        yield P[i], radii


#: Fewest circulations per wall from which a power or a count for 80 % power is computed:
#: below it the sample's s.d. and difference are too uncertain to resample (a pool of 3
#: would "separate" the walls in 5 circulations), and the rows say so instead.
MIN_POOL = 10


def single_tracer_power(circ, names, selection: Selection, rng, *,
                        counts=(5, 10, 20, 50, 100, 200, 500, 1000), draws=2000,
                        confidence=0.95):
    """How often n circulations per wall separate smooth from rough drift.

    A single-tracer experiment (the paper's Fig. 8) keeps the circulations whose start
    lies at ``|x|`` in ``selection.abs_x_m``, at any depth. For each rough case and each
    ``n``, ``draws`` pairs of samples of n circulations are drawn with replacement from the
    pilot's smooth and rough drift distributions of such starts; the fraction whose 95 %
    Welch interval of the difference of means excludes 0 is the power. Pairs of pools
    with fewer than :data:`MIN_POOL` circulations give no rows. The column
    ``n_for_80pct_normal`` is the normal-theory count for 80 % power at the 5 % level,
    ``(1.96 + 0.84)^2 (s_a^2 + s_b^2) / (mean_a - mean_b)^2``.

    Returns
    -------
    pandas.DataFrame
        ``a, b, n_circulations, power, pool_a, pool_b, share_of_starts_in_range``.
    """
    import pandas as pd
    from scipy import stats

    def pool(n):
        g = circ[circ["wall"] == n]
        s = g[(g["start_abs_x_m"] >= selection.abs_x_m[0]) &
              (g["start_abs_x_m"] <= selection.abs_x_m[1])]
        return s["drift_m"].to_numpy(float), len(s) / max(len(g), 1)

    a, share_a = pool(names[0])
    rows = []
    for other in names[1:]:
        b, share_b = pool(other)
        for n in counts:
            if min(len(a), len(b)) < MIN_POOL:
                break
            xa = rng.choice(a, size=(draws, n))
            xb = rng.choice(b, size=(draws, n))
            va, vb = xa.var(axis=1, ddof=1) / n, xb.var(axis=1, ddof=1) / n
            se = np.sqrt(va + vb)
            dof = (va + vb) ** 2 / np.maximum(va ** 2 / (n - 1) + vb ** 2 / (n - 1), 1e-300)
            tq = stats.t.ppf(0.5 + confidence / 2, dof)
            diff = xa.mean(axis=1) - xb.mean(axis=1)
            power = float(np.mean(np.abs(diff) > tq * se))
            rows.append({"a": names[0], "b": other, "n_circulations": n, "power": power,
                         "pool_a": len(a), "pool_b": len(b),
                         "share_of_starts_in_range": 0.5 * (share_a + share_b),
                         "drift_difference_m": float(a.mean() - b.mean()),
                         "drift_std_a_m": float(a.std(ddof=1)),
                         "drift_std_b_m": float(b.std(ddof=1)),
                         "n_for_80pct_normal": float(7.85 * (a.var(ddof=1) + b.var(ddof=1))
                                                     / max((a.mean() - b.mean()) ** 2,
                                                           1e-300))})
    return pd.DataFrame(rows)


#: The paper's mean trajectories (its Sec. III B): grid cell and starts, in bed diameters.
#: Cells of one bed diameter hold about 200 samples each in the bed over 8 s of a 4 mm run
#: tracked at 20 Hz; the steady window is cut into ``blocks`` equal parts, each giving a
#: field and trajectories of its own, whose spread is the standard error (batch means).
#: Starts: 1 d from the wall at |x0| = R/7 ... 6R/7 (1-6 cm in the paper's sphere; its
#: Figs. 10, 11, 20 start at 3 cm and 2 mm = 1 d from the wall), and at |x0| = 3R/7 from
#: 2 to 5 d from the wall (its Fig. 12: 1, 3, 5, 7, 9 d; starts in the flowing layer are
#: refused, so the fixed bed's thickness there limits the series).
MEAN_FIELD = {"cell_diameters": 1.0, "min_count": 20, "blocks": 4, "dt_s": 1e-3,
              "x_series_fraction_of_r": tuple(k / 7 for k in range(1, 7)),
              "x_series_wall_diameters": 1.0,
              "depth_series_fraction_of_r": 3 / 7,
              "depth_series_wall_diameters": (2.0, 3.0, 4.0, 5.0)}


def _folded_circulation(field, abs_x, r0, settings, omega, tolerance, paths=None, key=None):
    """Drift, displacement, period of the mean paths from ``x = -|x0|`` and ``+|x0|``
    (below the axis at distance ``r0`` from the centre), averaged over the sides that
    complete a circulation; NaN when neither does."""
    from compare import mean_circulation

    got = []
    for side in (-1.0, 1.0):
        start = [side * abs_x, 0.0, -math.sqrt(r0 * r0 - abs_x * abs_x)]
        c = mean_circulation(field, start, dt_s=settings["dt_s"], omega_rad_s=omega,
                             bed_tolerance_m_s=tolerance)
        if paths is not None and side < 0 and c["complete"]:
            paths[key] = c["path_m"]
        got.append([c["drift_m"], c["displacement_m"], c["period_s"]])
    got = np.array(got)
    ok = np.isfinite(got[:, 0])
    return got[ok].mean(axis=0) if ok.any() else np.full(3, np.nan)


def _block_fields(case: dict, settings) -> tuple:
    """The beds' mean velocity fields of ``blocks`` consecutive parts of the window, their
    sum (the whole window) and the number of sample times in the window."""
    from compare import accumulate_field, empty_field, track_velocities
    from tumblerlab.trackfile import iter_tracks

    sc, h5, t0 = case["scene"], case["h5"], case["spin_up_s"]
    R, d, k = sc.tumbler.radius_m, sc.bed.diameter_m, settings["blocks"]
    cell = settings["cell_diameters"] * d
    t_end = min(float(next(iter(iter_tracks(h5))).data["t"].iloc[-1]),
                case.get("window_end_s", math.inf))
    edges = np.linspace(t0, t_end + 1e-9, k + 1)
    blocks = [empty_field(R, cell, max(1, settings["min_count"] // k)) for _ in range(k)]
    sample_times = None
    for tr in iter_tracks(h5):
        if _is_tracer_name(tr.name):          # beds only: a tracer may differ in size
            continue
        t = tr.data["t"].to_numpy(float)
        if sample_times is None:
            sample_times = int(((t >= edges[0]) & (t < edges[-1])).sum())
        which = np.searchsorted(edges, t, side="right") - 1
        pos, vel = tr.data[["x", "y", "z"]].to_numpy(float), track_velocities(tr.data)
        for b in range(k):
            m = which == b
            if m.any():
                accumulate_field(blocks[b], pos[m], vel[m])
    whole = empty_field(R, cell, settings["min_count"])
    for f in blocks:
        whole.velocity_sum += f.velocity_sum
        whole.count += f.count
    return whole, blocks, sample_times or 0


def mean_trajectories(case: dict, settings=MEAN_FIELD, fields=None) -> tuple:
    """Mean trajectories of one case from its beds' mean velocity field (the paper's way).

    The beds' samples after the spin-up give a mean velocity field on a grid of cells of
    ``cell_diameters`` bed diameters (``compare.meanfield``). From each start below the
    axis (``settings``: a series in ``|x0|`` and one in the distance from the wall), one
    circulation of the mean path gives drift, displacement and period, folded over
    ``x = +-|x0|``. The same on each of ``blocks`` consecutive parts of the window gives
    the standard errors. A start must be in the fixed bed (its mean velocity within the
    circulation analysis' tolerance of the solid body's). ``fields``: the output of
    :func:`_block_fields`, when already computed.

    Returns
    -------
    rows : list of dict
        Per start: series (``"x"`` or ``"depth"``), ``|x0|``, distance from the wall, the
        whole window's drift, displacement, period, their standard errors over the
        blocks, and how many block paths completed their circulation.
    paths : dict
        ``(|x0|, distance from the wall) -> path (k, 3)`` of the whole window's field,
        from ``x = -|x0|``.
    """
    sc = case["scene"]
    R, d, omega = sc.tumbler.radius_m, sc.bed.diameter_m, sc.tumbler.omega_rad_s
    tolerance = ANALYSIS_OPTIONS["bed_tolerance_fraction"] * omega * R   # as for circulations
    whole, blocks, _ = fields or _block_fields(case, settings)
    starts = [("x", f * R, settings["x_series_wall_diameters"])
              for f in settings["x_series_fraction_of_r"]]
    starts += [("depth", settings["depth_series_fraction_of_r"] * R, w)
               for w in settings["depth_series_wall_diameters"]]
    rows, paths = [], {}
    for series, ax, walls in starts:
        r0 = R - walls * d
        if ax >= 0.95 * r0:
            continue
        best = _folded_circulation(whole, ax, r0, settings, omega, tolerance, paths,
                                   key=(ax, R - r0))
        per_block = np.array([_folded_circulation(f, ax, r0, settings, omega, tolerance)
                              for f in blocks])
        ok = np.isfinite(per_block[:, 0])
        se = per_block[ok].std(axis=0, ddof=1) / math.sqrt(ok.sum()) if ok.sum() >= 2 \
            else np.full(3, np.nan)
        rows.append({"series": series, "start_abs_x_m": ax, "start_wall_distance_m": R - r0,
                     "drift_m": best[0], "drift_se_m": se[0],
                     "displacement_m": best[1], "displacement_se_m": se[1],
                     "period_s": best[2], "period_se_s": se[2],
                     "blocks_complete": int(ok.sum()), "blocks": len(blocks),
                     "cells_measured": int((whole.count >= whole.min_count).sum()),
                     "cell_m": whole.cell_m})
    return rows, paths


def layer_topography(field, sample_times: int, scene, planes_fraction_of_r=(0.5, 0.0, -0.5),
                     surface_compacity=0.3) -> list[dict]:
    """The flowing layer's upper and lower boundaries across the tumbler (the paper's Fig. 13).

    In the planes ``y = f R`` (upstream +R/2, the axis, downstream -R/2), per column of
    cells along ``x``: the free surface is where the time-averaged solid fraction (samples
    times a bed's volume over sample times times the cell's volume) falls through
    ``surface_compacity`` going up (the paper's 0.3 iso-compacity contour), and the
    boundary with the fixed bed is where the out-of-plane velocity ``v_y`` changes from
    the fixed bed's positive sign to the layer's negative one (the paper's ``v_y = 0``),
    both interpolated linearly between cell centres.

    Returns
    -------
    list of dict
        ``y_plane_m, x_m, surface_z_m, boundary_z_m, thickness_m`` (vertical), NaN where a
        column has no such crossing.
    """
    R, d = scene.tumbler.radius_m, scene.bed.diameter_m
    c = field.cell_centres_m()
    bead = math.pi / 6 * d ** 3
    phi = field.count * bead / (max(sample_times, 1) * field.cell_m ** 3)
    vy = field.mean_velocity_m_s[..., 1]
    rows = []
    for f in planes_fraction_of_r:
        j = int(np.argmin(np.abs(c - f * R)))   # the cells' plane nearest y = f R
        for i, x in enumerate(c):
            col_phi, col_vy = phi[i, j, :], vy[i, j, :]
            z_top = _crossing(c, col_phi - surface_compacity, downward=True, last=True)
            below = c < (z_top if np.isfinite(z_top) else -np.inf)
            z_low = _crossing(c[below], col_vy[below], downward=True, last=True) \
                if below.sum() >= 2 else math.nan
            rows.append({"y_plane_m": float(c[j]), "x_m": float(x), "surface_z_m": z_top,
                         "boundary_z_m": z_low, "thickness_m": z_top - z_low})
    return rows


def _crossing(z, values, downward=True, last=True) -> float:
    """Height where ``values`` (finite ones, ordered by ``z``) changes from > 0 to <= 0
    going up (``downward``), interpolated; the highest such (``last``) or the lowest."""
    ok = np.isfinite(values)
    z, v = np.asarray(z)[ok], np.asarray(values)[ok]
    if len(v) < 2:
        return math.nan
    idx = np.nonzero((v[:-1] > 0) & (v[1:] <= 0))[0] if downward else \
        np.nonzero((v[:-1] <= 0) & (v[1:] > 0))[0]
    if not len(idx):
        return math.nan
    k = idx[-1] if last else idx[0]
    return float(z[k] + (z[k + 1] - z[k]) * v[k] / (v[k] - v[k + 1]))


def mean_trajectory_tables(info, names, settings=MEAN_FIELD):
    """``mean_trajectories`` of every case, and smooth minus rough per start."""
    import pandas as pd

    rows, paths, topo = [], {}, []
    for n in names:
        fields = _block_fields(info[n], settings)
        r, p = mean_trajectories(info[n], settings, fields)
        rows += [{"case": n, **row} for row in r]
        paths[n] = p
        topo += [{"case": n, **row} for row in layer_topography(fields[0], fields[2],
                                                                 info[n]["scene"])]
    table = pd.DataFrame(rows)
    diffs = []
    key = ["series", "start_abs_x_m", "start_wall_distance_m"]
    a = table[table["case"] == names[0]].set_index(key)
    for n in names[1:]:
        b = table[table["case"] == n].set_index(key)
        for idx in a.index.intersection(b.index):
            row = {"a": names[0], "b": n, **dict(zip(key, idx))}
            for q in ("drift", "displacement"):
                row[f"{q}_difference_m"] = a.loc[idx, f"{q}_m"] - b.loc[idx, f"{q}_m"]
                row[f"{q}_difference_se_m"] = math.hypot(a.loc[idx, f"{q}_se_m"],
                                                         b.loc[idx, f"{q}_se_m"])
            row["displacement_ratio"] = a.loc[idx, "displacement_m"] / \
                b.loc[idx, "displacement_m"]
            diffs.append(row)
    return {"mean_trajectories": table, "mean_trajectory_differences": pd.DataFrame(diffs),
            "layer_topography": pd.DataFrame(topo)}, paths


def _is_tracer_name(name: str) -> bool:
    """Whether a track is one of the scene's tracers (``sim`` names them ``tracer...``)."""
    return str(name).startswith("tracer")


def _is_tracer(circ):
    """Rows of circulations made by the scene's tracers."""
    return circ["track"].map(_is_tracer_name).to_numpy(bool)


def serial_correlation(circ, quantity="drift_m") -> dict:
    """Correlation of successive circulations of the same track.

    A single tracer's circulations follow one another: a tracer deep in the bed tends to
    stay deep, so its successive drifts may be correlated, and n correlated circulations
    then carry less information than n independent ones. The lag-1 correlation ``rho`` of
    ``quantity`` over consecutive circulations of each track (pooled) gives the usual
    inflation ``(1 + rho) / (1 - rho)`` of the count needed (first-order autoregression).

    Returns
    -------
    dict
        ``pairs`` (number of consecutive pairs), ``rho`` (NaN below 10 pairs) and
        ``inflation`` (1 when rho <= 0 or undefined).
    """
    a, b = [], []
    for _, g in circ.sort_values("start_time_s").groupby("track", sort=False):
        v = g[quantity].to_numpy(float)
        a.extend(v[:-1])
        b.extend(v[1:])
    rho = float(np.corrcoef(a, b)[0, 1]) if len(a) >= 10 else float("nan")
    infl = (1 + rho) / (1 - rho) if np.isfinite(rho) and 0 < rho < 1 else 1.0
    return {"pairs": len(a), "rho": rho, "inflation": float(infl)}


def _in_x_range(circ, selection: Selection) -> np.ndarray:
    """Circulations whose start's ``|x|`` lies in ``selection.abs_x_m``."""
    ax = circ["start_abs_x_m"].to_numpy(float)
    return (ax >= selection.abs_x_m[0]) & (ax <= selection.abs_x_m[1])


def _near_wall(circ, selection: Selection, d_bed_m: float, d_tracer_m=None) -> np.ndarray:
    """Circulations starting within ``selection.wall_layers`` bed diameters of the wall;
    for tracers of ``d_tracer_m`` the band is wider by their extra radius,
    ``(d_tracer - d_bed) / 2``, so that it holds the same contact layer."""
    band_m = selection.wall_layers * d_bed_m + np.where(
        _is_tracer(circ), 0.5 * ((d_tracer_m or d_bed_m) - d_bed_m), 0.0)
    return circ["start_wall_distance_m"].to_numpy(float) <= band_m


def separation_counts(circ, names, selection: Selection, d_bed_m: float, rng, *,
                      d_tracer_m=None, n_resamples=2000):
    """How many circulations per wall separate smooth from rough, per kind of start.

    For tracers and beds apart, starts at ``|x|`` in ``selection.abs_x_m`` at any depth
    (the experiment's selection) and those of them within ``selection.wall_layers`` bed
    diameters of the wall (a depth selection that X-ray tracking allows; for tracers of
    ``d_tracer_m`` the band is wider by their extra radius, ``(d_tracer - d_bed) / 2``, so
    that it holds the same contact layer), drift and
    displacement: the difference of means with its bootstrap interval, the normal-theory
    count for 80 % power at the 5 % level, ``7.85 (s_a^2 + s_b^2) / diff^2``, that count
    scaled by the serial-correlation inflation of the particles' successive circulations
    (:func:`serial_correlation`), and the hours of tracking one tracer needs to collect
    it: the count over the share of all its circulations that start in the selection,
    times the mean recirculation time (the larger of the two walls'). Below
    :data:`MIN_POOL` circulations in either pool the counts are NaN: the difference and
    its interval still describe the sample.

    Returns
    -------
    pandas.DataFrame
        One row per particles, starts, rough case and quantity.
    """
    import pandas as pd
    from compare import two_sample

    tracer = _is_tracer(circ)
    in_x = _in_x_range(circ, selection)
    near = _near_wall(circ, selection, d_bed_m, d_tracer_m)
    rows = []
    for who, kind in (("tracers", tracer), ("beds", ~tracer)):
        wall = {n: kind & (circ["wall"] == n).to_numpy() for n in names}
        inflation = {(n, q): serial_correlation(circ[wall[n]], q)["inflation"]
                     for n in names for q in ("drift_m", "displacement_m")
                     if wall[n].any()}
        for starts, sel in (("abs(x) ~ 0.03 m, any depth", in_x),
                            ("abs(x) ~ 0.03 m, near wall", in_x & near)):
            for other in names[1:]:
                pair = (names[0], other)
                share = [sel[wall[n]].mean() if wall[n].any() else np.nan for n in pair]
                period = [circ.loc[wall[n], "period_s"].mean() for n in pair]
                for q in ("drift_m", "displacement_m"):
                    a, b = (circ.loc[wall[n] & sel, q].to_numpy(float) for n in pair)
                    if len(a) < 2 or len(b) < 2:
                        continue
                    diff = two_sample(a, b, n_resamples=n_resamples, rng=rng)
                    spread = a.var(ddof=1) + b.var(ddof=1)
                    n80 = 7.85 * spread / diff["difference"] ** 2 \
                        if diff["difference"] != 0 else (np.inf if spread > 0 else np.nan)
                    if min(len(a), len(b)) < MIN_POOL:
                        n80 = np.nan
                    infl = max(inflation[(n, q)] for n in pair)
                    hours = max(n80 / max(f, 1e-12) * t / 3600.0
                                for f, t in zip(share, period))
                    rows.append({"particles": who, "starts": starts, "a": pair[0],
                                 "b": other, "quantity": q, "n_a": len(a), "n_b": len(b),
                                 "difference": diff["difference"],
                                 "ci_low": diff["ci_low"], "ci_high": diff["ci_high"],
                                 "std_a": float(a.std(ddof=1)),
                                 "std_b": float(b.std(ddof=1)),
                                 "n_for_80pct": n80, "serial_inflation": infl,
                                 "n_for_80pct_correlated": n80 * infl,
                                 "share_of_circulations": float(np.nanmin(share)),
                                 "tracking_hours_for_80pct_correlated": hours * infl})
    return pd.DataFrame(rows)


def tracer_depths(circ, names, selection: Selection, d_bed_m: float, d_tracer_m=None):
    """Where tracers and beds circulate: the distance of their starts from the wall.

    A tracer larger than the beds may segregate (in a rotating drum large beads gather
    at the periphery or at the surface), and then a single-tracer experiment samples
    depths unlike a bed's. Per case and kind of particle, over all complete
    circulations: the quartiles of the start's distance from the wall ``R - |r|`` in bed
    diameters, the share starting within ``selection.wall_layers`` bed diameters of it
    (for tracers wider by their extra radius, as in :func:`separation_counts`), the
    median in the first and the second half of the circulations' start times (a trend
    is segregation still developing), and the quartiles of the start's ``|x|`` (axial
    segregation) with the share in ``selection.abs_x_m``.

    Returns
    -------
    pandas.DataFrame
        ``case, particles, circulations, wall_distance_q25_d, wall_distance_median_d,
        wall_distance_q75_d, near_wall_share, median_first_half_d, median_second_half_d,
        abs_x_q25_m, abs_x_median_m, abs_x_q75_m, abs_x_share_in_range``.
    """
    import pandas as pd

    tracer = _is_tracer(circ)
    near, in_x = _near_wall(circ, selection, d_bed_m, d_tracer_m), _in_x_range(circ, selection)
    wall_d = circ["start_wall_distance_m"].to_numpy(float) / d_bed_m
    abs_x = circ["start_abs_x_m"].to_numpy(float)
    start = circ["start_time_s"].to_numpy(float)
    rows = []
    for n in names:
        for who, kind in (("tracers", tracer), ("beds", ~tracer)):
            g = kind & (circ["wall"] == n).to_numpy()
            if not g.any():
                continue
            w, ax = wall_d[g], abs_x[g]
            early = start[g] <= np.median(start[g])
            rows.append({"case": n, "particles": who, "circulations": int(g.sum()),
                         **_quartiles("wall_distance", "d", w),
                         "near_wall_share": float(near[g].mean()),
                         "median_first_half_d": float(np.nanmedian(w[early])),
                         "median_second_half_d": float(np.nanmedian(w[~early]))
                         if (~early).any() else np.nan,
                         **_quartiles("abs_x", "m", ax),
                         "abs_x_share_in_range": float(in_x[g].mean())})
    return pd.DataFrame(rows)


def _quartiles(name: str, unit: str, values) -> dict:
    """``{name_q25_unit, name_median_unit, name_q75_unit}`` of the finite values."""
    q = np.nanquantile(values, [0.25, 0.5, 0.75])
    return {f"{name}_{k}_{unit}": float(v) for k, v in zip(("q25", "median", "q75"), q)}


def tracer_experiment(circ, names, selection: Selection, rng, *, n_resamples=2000,
                      counts=(5, 7, 10, 20, 50, 100, 200, 500), d_bed_m=None,
                      d_tracer_m=None):
    """Drift statistics of single tracers under the experiment's selection (item 4).

    The paper's experiment keeps one tracer's circulations that start at
    ``-3.5 cm <= x <= -2.5 cm``, at any depth; here both halves count (``|x|`` in
    ``selection.abs_x_m``). The scene's tracers (24 of 1.5 bed diameters) stand for
    independent single-tracer experiments; the beds' circulations under the same
    selection are shown beside them.

    Returns
    -------
    dict of pandas.DataFrame
        ``tracer_samples`` (per case and particle kind: drift, displacement, period with
        intervals), ``tracer_differences`` (smooth minus rough, tracers and beds),
        ``tracer_power`` (resampled power of n tracer circulations per wall and the
        counts and hours of X-ray tracking for 80 % power, with and without the serial
        correlation of a tracer's successive circulations) and, given ``d_bed_m`` (the
        beds' diameter [m]) and optionally ``d_tracer_m``, ``tracer_separation``
        (:func:`separation_counts`) and ``tracer_depths`` (:func:`tracer_depths`).
    """
    import pandas as pd
    from compare import describe_sample, two_sample

    tracer = _is_tracer(circ)
    in_x = _in_x_range(circ, selection)
    rows, diffs, pools = [], [], {}
    for who, mask in (("tracers", tracer), ("beds", ~tracer)):
        for n in names:
            of_case = mask & (circ["wall"] == n).to_numpy()
            g = circ[of_case & in_x]
            pools[(who, n)] = g
            for q in ("drift_m", "displacement_m", "period_s"):
                rows.append({"case": n, "particles": who, "quantity": q,
                             "distinct_tracks": int(g["track"].nunique()),
                             "share_of_starts_in_range": float(of_case[in_x].sum()
                                                               / max(of_case.sum(), 1)),
                             **describe_sample(g[q], n_resamples=n_resamples, rng=rng)})
        for n in names[1:]:
            for q in ("drift_m", "displacement_m"):
                a, b = pools[(who, names[0])][q], pools[(who, n)][q]
                if len(a) >= 2 and len(b) >= 2:
                    diffs.append({"particles": who, "a": names[0], "b": n, "quantity": q,
                                  **two_sample(a, b, n_resamples=n_resamples, rng=rng)})
    power = single_tracer_power(circ[tracer], names, selection, rng, counts=counts)
    if len(power):
        extra = []
        for _, r in power.drop_duplicates("b").iterrows():
            per_wall = []
            for n in (r["a"], r["b"]):
                g = circ[tracer & (circ["wall"] == n).to_numpy()]
                sc = serial_correlation(g)
                per_wall.append((sc, float(g["period_s"].mean()),
                                 float(in_x[tracer & (circ["wall"] == n).to_numpy()].mean())))
            infl = max(w[0]["inflation"] for w in per_wall)
            n80 = r["n_for_80pct_normal"]
            hours = max(n80 / max(share, 1e-12) * period / 3600.0
                        for _, period, share in per_wall)
            extra.append({"b": r["b"], "serial_pairs": sum(w[0]["pairs"] for w in per_wall),
                          "serial_rho_a": per_wall[0][0]["rho"],
                          "serial_rho_b": per_wall[1][0]["rho"],
                          "n_for_80pct_correlated": n80 * infl,
                          "tracking_hours_for_80pct": hours,
                          "tracking_hours_for_80pct_correlated": hours * infl})
        power = power.merge(pd.DataFrame(extra), on="b", how="left")
    out = {"tracer_samples": pd.DataFrame(rows), "tracer_differences": pd.DataFrame(diffs),
           "tracer_power": power}
    if d_bed_m is not None:
        out["tracer_depths"] = tracer_depths(circ, names, selection, d_bed_m, d_tracer_m)
        out["tracer_separation"] = separation_counts(circ, names, selection, d_bed_m, rng,
                                                     d_tracer_m=d_tracer_m,
                                                     n_resamples=n_resamples)
    return out


# ---------------------------------------------------------------- reporting

def _ci_text(row, scale=1.0) -> str:
    """A sample row's interval of the mean as ``[low, high]``, scaled."""
    return f"[{_fmt(row['mean_ci_low'], scale)}, {_fmt(row['mean_ci_high'], scale)}]"


def _fmt(v, scale=1.0, digits=3):
    return "nan" if v is None or not np.isfinite(v) else f"{v * scale:.{digits}g}"


def _md(df, digits=4, index=False) -> str:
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


def summary_markdown(tables, names) -> str:
    """The tables of docs/validation.md as Markdown."""
    units = {"drift_m": ("mm", 1e3), "displacement_m": ("mm", 1e3), "period_s": ("s", 1.0)}
    out = ["# Validation study: tables", "", "## Runs", "",
           _md(tables["runs"]), "",
           "## Per case (mean [95 % CI], n)", "",
           "| case | starts | quantity | n | mean | 95 % CI | median | std |",
           "|---|---|---|---|---|---|---|---|"]
    for _, r in tables["near_wall"].iterrows():
        u, s = units[r["quantity"]]
        out.append(f"| {r['case']} | {r['starts']} | {r['quantity'][:-2]} [{u}] | "
                   f"{int(r['count'])} | {_fmt(r['mean'], s)} | {_ci_text(r, s)} | "
                   f"{_fmt(r['median'], s)} | {_fmt(r['std'], s)} |")
    out += ["", "## Smooth minus rough (bootstrap 95 % CI, Welch p)", "",
            "| a - b | starts | quantity | difference | 95 % CI | Welch p | ratio a / b |",
            "|---|---|---|---|---|---|---|"]
    for _, r in tables["differences"].iterrows():
        u, s = units[r["quantity"]]
        ratio = r["mean_a"] / r["mean_b"] if r["mean_b"] else np.nan
        out.append(f"| {r['a']} - {r['b']} | {r['starts']} | {r['quantity'][:-2]} [{u}] | "
                   f"{_fmt(r['difference'], s)} | [{_fmt(r['ci_low'], s)}, "
                   f"{_fmt(r['ci_high'], s)}] | {_fmt(r['welch_p'], 1, 2)} | "
                   f"{_fmt(ratio, 1, 3)} |")
    out += ["", "## Bed rotation below the axis, v_theta / (omega rho) (1 = solid body)", "",
            _md(tables["bed_slip"]), "", "## Dynamic angle of repose", "",
            _md(tables["angle_of_repose"]), "",
            "## Near-wall drift and displacement by start |x|", ""]
    depth = tables.get("by_start_depth")
    bx = tables["by_start_x"]
    if len(bx):
        bx = bx[bx["quantity"] != "period_s"]
        cols = ["case", "bin_low_m", "bin_high_m", "quantity", "count", "mean",
                "mean_ci_low", "mean_ci_high"]
        out.append(_md(bx[cols]))
    if depth is not None and len(depth):
        dd = depth[depth["quantity"] != "period_s"]
        out += ["", "## Drift and displacement by start depth (starts at |x| ~ 0.03 m)", "",
                _md(dd[["case", "bin_low_m", "bin_high_m", "quantity", "count", "mean",
                        "mean_ci_low", "mean_ci_high"]])]
    out += ["", "## Single-tracer power (resampled drift, starts at |x| ~ 0.03 m)", "",
            _md(tables["single_tracer"], 3), "",
            "## Folding check (x < 0 minus x > 0, near-wall starts)", ""]
    if len(tables["fold_check"]):
        fc = tables["fold_check"][["case", "quantity", "n_a", "n_b", "difference", "ci_low",
                                   "ci_high", "welch_p"]]
        out.append(_md(fc, 3))
    if "mean_trajectories" in tables:
        mt = tables["mean_trajectories"][["case", "series", "start_abs_x_m",
                                           "start_wall_distance_m", "drift_m", "drift_se_m",
                                           "displacement_m", "displacement_se_m", "period_s",
                                           "blocks_complete"]]
        out += ["", "## Mean trajectories through the mean velocity field (the paper's "
                "measure; starts below the axis, folded; s.e. over time blocks)", "",
                _md(mt, 3), "", _md(tables["mean_trajectory_differences"], 3), "",
                "## Flowing-layer thickness (v_y = 0 to the 0.3 solid-fraction surface, "
                "vertical; the paper's Fig. 13)", "", _md(tables["layer_thickness"], 4)]
    if "tracer_samples" in tables:
        out += ["", "## Single tracers of 1.5 d, starts at |x| ~ 0.03 m at any depth", ""]
        for _, r in tables["tracer_samples"].iterrows():
            u, sc = units[r["quantity"]]
            out.append(f"- {r['case']}, {r['particles']}: {r['quantity'][:-2]} "
                       f"{_fmt(r['mean'], sc)} {_ci_text(r, sc)} {u}, std {_fmt(r['std'], sc)}, "
                       f"n = {int(r['count'])} from {r['distinct_tracks']} tracks")
        out += ["", "### Smooth minus rough", "", _md(tables["tracer_differences"], 3), "",
                "### Power and tracking time of a single-tracer experiment", "",
                _md(tables["tracer_power"], 3)
                if len(tables["tracer_power"])
                else f"(none: fewer than {MIN_POOL} tracer circulations per wall start in "
                     "the range)"]
        if "tracer_depths" in tables:
            out += ["", "### Where tracers and beds circulate (start's distance from the "
                    "wall, in bed diameters)", "", _md(tables["tracer_depths"], 3)]
        if "tracer_separation" in tables:
            out += ["", "### Circulations per wall for 80 % power, by kind of start", "",
                    _md(tables["tracer_separation"], 3)]
    out += ["", "## The paper's k_n and gamma_n from its own formulas", "",
            _md(tables["paper_consistency"].T.rename(columns={0: "value"}), index=True), ""]
    return "\n".join(out)


def make_figures(tables, wall_near, names, fig_dir: Path, mean_paths=None, radius_m=0.07):
    """Small PNGs: near-wall drift/displacement vs |x|, free surface, power, mean paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    colours = dict(zip(names, itertools.cycle(CASE_COLOURS)))
    bx = tables["by_start_x"]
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
    fig.savefig(fig_dir / "drift_displacement_vs_x.png")
    plt.close(fig)

    sp = tables["surface_profile"]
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
    fig.savefig(fig_dir / "surface_profile.png")
    plt.close(fig)

    if mean_paths:
        mean_trajectory_figure(tables["mean_trajectories"], mean_paths, names, colours,
                               fig_dir / "mean_trajectories.png")
    if "layer_topography" in tables and len(tables["layer_topography"]):
        topography_figure(tables["layer_topography"], names, colours, radius_m,
                          fig_dir / "layer_topography.png")

    if "tracer_separation" in tables and len(tables["tracer_separation"]):
        separation_figure(tables["tracer_separation"], fig_dir / "tracer_separation.png")

    pw = tables["single_tracer"]
    if len(pw):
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
        fig.savefig(fig_dir / "single_tracer_power.png")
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


def layer_thickness_summary(topo, radius_m):
    """Layer thickness per case and plane at the equator and near the wall (|x| = 5R/7)."""
    import pandas as pd

    rows = []
    for (n, y), g in topo.groupby(["case", "y_plane_m"], sort=False):
        g = g[np.isfinite(g["thickness_m"])]
        if len(g) < 2:
            continue
        x, th = g["x_m"].to_numpy(), g["thickness_m"].to_numpy()
        near = 5 / 7 * radius_m
        side = [np.interp(sgn * near, x, th, left=np.nan, right=np.nan) for sgn in (-1, 1)]
        rows.append({"case": n, "y_plane_m": y,
                     "thickness_equator_m": float(np.interp(0.0, x, th)),
                     "thickness_abs_x_5R7_m": float(np.nanmean(side)) if np.isfinite(side).any()
                     else np.nan})
    return pd.DataFrame(rows)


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
            r = table[(table["case"] == n) & (table["series"] == "x")]
            ax.errorbar(r["start_abs_x_m"] * 100, r[f"{q}_m"] * 1e3,
                        yerr=2 * r[f"{q}_se_m"] * 1e3, fmt="o-", ms=3, capsize=2,
                        color=colours[n], label=n)
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_xlabel("start |x0| [cm]")
        ax.set_ylabel(f"{q} [mm] (poleward +)")
        ax.set_title(f"mean-path {q}, +- 2 s.e. (blocks)", fontsize=9)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------- command line

def _angles_only(runs: dict, args) -> int:
    spin_up = SPIN_UP_S.get(args.scale, 1.0) if args.spin_up_s is None else args.spin_up_s
    angles, diffs = angle_table(runs, spin_up, args.window_end_s)
    (args.out / "tables").mkdir(parents=True, exist_ok=True)
    angles.to_csv(args.out / "tables" / "angles.csv", index=False)
    diffs.to_csv(args.out / "tables" / "angle_differences.csv", index=False)
    text = "\n".join([f"# Dynamic angle of repose (spin-up {spin_up:g} s discarded)", "",
                      _md(angles, 4), "", "## Each run minus the first [deg]", "",
                      _md(diffs[["a", "b", "measure", "n_a", "n_b", "difference", "ci_low",
                                 "ci_high", "welch_p"]], 3), ""])
    (args.out / "angles.md").write_text(text)
    print(text, flush=True)
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", choices=sorted(SCALES), default="pilot")
    ap.add_argument("--smoke", action="store_const", const="smoke", dest="scale",
                    help="same as --scale smoke: a tiny scene, seconds")
    ap.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    ap.add_argument("--threads", type=int, default=1, help="engine threads per case (1)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated rotation time per case [s] (default: the scene's)")
    ap.add_argument("--cases", nargs="*", default=None, help="case names to run")
    ap.add_argument("--analyse", action="store_true", help="only analyse what is there")
    ap.add_argument("--run-only", action="store_true", help="run the cases, do not analyse")
    ap.add_argument("--runs", nargs="+", metavar="NAME=RUN.h5", default=None,
                    help="analyse these finished runs (smooth first) instead of running "
                         "the scale's cases")
    ap.add_argument("--spin-up-s", type=float, default=None,
                    help="rotation time discarded before circulations count [s] "
                         "(default: the scale's)")
    ap.add_argument("--window-end-s", type=float, default=math.inf,
                    help="rotation time after which nothing counts [s] (default: the end "
                         "of each run); compares runs of different lengths over one window")
    ap.add_argument("--mean-field-cell-d", type=float, default=MEAN_FIELD["cell_diameters"],
                    help="cell edge of the mean velocity field, in bed diameters (%(default)s)")
    ap.add_argument("--angles-only", action="store_true",
                    help="with --runs: only the dynamic angle of repose of each run and its "
                         "difference to the first (e.g. one wall at two time steps)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from tumblerlab.errors import TumblerError

    runs = None
    if args.runs:
        bad = [r for r in args.runs if "=" not in r]
        if bad:
            ap.error(f"--runs expects NAME=RUN.h5, got {bad[0]!r}")
        runs = dict(r.split("=", 1) for r in args.runs)
        missing = [p for p in runs.values() if not Path(p).exists()]
        if missing:
            ap.error(f"--runs: {missing[0]}: no such file")
    if args.angles_only and runs is None:
        ap.error("--angles-only needs --runs")
    try:
        if args.angles_only:
            return _angles_only(runs, args)
        if not args.analyse and runs is None:
            run_cases(args.scale, args.out, threads=args.threads, duration_s=args.duration,
                      progress=not args.no_progress, only=args.cases)
            if args.run_only:
                return 0
        t0 = time.perf_counter()
        analyse(args.out, args.scale, figures=not args.no_figures,
                progress=not args.no_progress, runs=runs, spin_up_s=args.spin_up_s,
                window_end_s=args.window_end_s,
                mean_field=dict(MEAN_FIELD, cell_diameters=args.mean_field_cell_d,
                                min_count=round(MEAN_FIELD["min_count"]
                                                * args.mean_field_cell_d ** 3)))
        print(f"analysis: {time.perf_counter() - t0:.1f} s; tables in {args.out / 'tables'}, "
              f"summary {args.out / 'summary.md'}", flush=True)
    except TumblerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
