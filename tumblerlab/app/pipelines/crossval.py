"""Cross-validation of tumblerlab against LIGGGHTS on the same tumbler scene.

For each wall one scene is written; tumblerlab runs it (:func:`sim.tumbler.run_scene`) and
LIGGGHTS runs the deck that :func:`sim.peers.export.export_to_liggghts` writes for it,
from the same initial bed, for the same simulated time; LIGGGHTS' dumps are imported into
a track file (:mod:`sim.peers.dump`). Both are then measured by the same code: the
free-surface angle and the flowing layer at the equator (:func:`surface_and_layer`), the
bed's rotation at the wall (:func:`wall_rotation`, :func:`compare.wall_slip`), the
circulations' period, drift and displacement (:func:`circulation_stats`) and each
engine's wall time (:func:`engine_wall_times`); :func:`table_rows` judges each difference
against its tolerance. After a change to tumblerlab's physics,
:func:`compare_wall_to_reference` re-runs tumblerlab's half alone and sets it beside both
engines' committed numbers (:func:`reference_from_table`, :func:`before_after_rows`). An interrupted LIGGGHTS job goes on from its newest restart file
(:func:`run_liggghts`). ``bench/crossval_liggghts.py`` is the command line;
docs/peers.md the results.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from compare import CirculationOptions
from tumblerlab.errors import TumblerError

__all__ = ["CROSSVAL_OPTIONS", "PRODUCER", "ANGLE_TOLERANCE_DEG", "RELATIVE_TOLERANCE",
           "BLOCK_S", "MIN_CIRCULATIONS", "scene_text", "finished_run", "run_tumblerlab",
           "run_liggghts", "liggghts_totals", "part_logs", "track_dumps", "newest_restart",
           "mpirun", "snapshots", "block_mean_sem", "surface_and_layer", "wall_rotation",
           "circulation_stats", "engine_wall_times", "last_time", "series_rms_difference",
           "verdict", "yardstick", "yardstick_rows", "table_rows", "angle_figure", "compare_wall",
           "results_markdown", "write_results", "CIRCULATION_QUANTITIES", "reference_from_table",
           "reference_errors", "choose_reference", "circulation_samples", "measure_tumblerlab",
           "before_after_rows", "BEFORE_AFTER_HEADER", "compare_wall_to_reference",
           "write_before_after"]

#: How both engines' circulations are found: from position differences (LIGGGHTS' dump
#: and tumblerlab's output are sampled alike), otherwise compare's defaults.
CROSSVAL_OPTIONS = CirculationOptions(use_recorded_velocity=False)


def scene_text(wall: str, d_bed: float, settle_s: float, duration_s: float,
               radius_m: float = 0.07) -> str:
    """The comparison's scene for ``wall`` (``"smooth"`` or ``"rough"``, of beads of the
    bed's size) as TOML: beds of ``d_bed`` [m], settling for ``settle_s`` [s] (no early
    stop), rotating for ``duration_s`` [s], every bed tracked at 20 Hz."""
    wall_lines = 'kind = "smooth"' if wall == "smooth" else \
        f'kind = "rough"\nparticle_diameter_m = {d_bed}\nbacking_shell = false'
    return f"""seed = 11
title = "crossval {wall}"
[tumbler]
radius_m = {radius_m}
fill_fraction = 0.3
rpm = 15.0
[wall]
{wall_lines}
[bed]
diameter_m = {d_bed}
[time]
duration_s = {duration_s}
[settle]
rms_speed_m_s = 1e-9
max_duration_s = {settle_s}
[output]
tracer_interval_s = 0.05
bed_track_fraction = 1.0
bed_track_interval_s = 0.05
diagnostics_interval_s = 0.05
[[tracer]]
name = "tracer0"
diameter_m = {d_bed}
"""


def finished_run(path: Path, duration_s: float, interval_s: float) -> bool:
    """Whether tumblerlab's output holds the whole rotation (a resume would only add wall
    time: the engine's start-up)."""
    from tumblerlab.errors import TumblerError
    from tumblerlab.trackfile import read_track

    if not path.exists():
        return False
    try:
        t = read_track(path, "tracer0").data["t"].to_numpy()
    except TumblerError:
        return False
    return t.size > 0 and t[-1] >= duration_s - 0.5 * interval_s


def run_tumblerlab(scene, out: Path, threads):
    """Run (or resume) tumblerlab's half into ``out/tumblerlab.h5``; a finished run is
    reused. Returns the path and the wall time [s] of this call (None when reused)."""
    from sim.tumbler import run_scene

    path = out / "tumblerlab.h5"
    if finished_run(path, scene.time.duration_s, scene.output.tracer_interval_s):
        return path, None
    t0 = time.perf_counter()
    run_scene(scene, path, threads=threads, resume=path.exists(), progress=True)
    return path, time.perf_counter() - t0


PRODUCER = "LIGGGHTS-PUBLIC 3.8 (Debian)"


def part_logs(deck: Path) -> list[Path]:
    """The logs of a LIGGGHTS run in order: the first job's, then each continuation's."""
    parts = sorted(deck.glob("log.part*.txt"), key=lambda p: int(p.stem.split("part")[1]))
    return [deck / "log.txt", *parts] if (deck / "log.txt").exists() else parts


def track_dumps(deck: Path) -> list[Path]:
    """The tracked beds' dumps in order (``tracks.dump``, ``tracks.2.dump``, ...)."""
    first = next((p for p in (deck / "tracks.dump", deck / "all.dump") if p.exists()), None)
    parts = sorted(deck.glob("tracks.*.dump"), key=lambda p: int(p.name.split(".")[1]))
    return ([first] if first else []) + parts


def newest_restart(deck: Path) -> Path | None:
    """The newest restart file of a run: the deck's own (``restart.tumbler.a``/``.b``) or
    one LIGGGHTS wrote when the job was stopped by a signal (``restart_forced_*.data``,
    e.g. a cluster's time limit)."""
    files = [p for p in (deck / "restart.tumbler.a", deck / "restart.tumbler.b") if p.exists()]
    files += sorted(deck.glob("restart_forced_*.data"))
    return max(files, key=lambda p: p.stat().st_mtime) if files else None


def mpirun(deck: Path, n_proc: int, args: list[str], log_path: Path):
    """``mpirun -np n_proc liggghts ARGS`` in ``deck``, its output into ``log_path``."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    with open(log_path, "w") as log:
        subprocess.run(["mpirun", "--bind-to", "none", "-np", str(n_proc), "liggghts", *args],
                       cwd=deck, env=env, stdout=log, stderr=subprocess.STDOUT, check=True)


def run_liggghts(scene, out: Path, n_proc: int, import_partial=False, *,
                 restart_interval_s=0.25, max_sag_fraction=0.005):
    """Run (or go on with) the LIGGGHTS half of a comparison and import its dumps.

    A job that ended early (a session's end, a cluster's time limit) leaves restart files
    of its rotation (the deck's, and the one LIGGGHTS writes when a signal stops it); the
    next call goes on from the newest with the deck's
    ``in.continue`` as part 2, 3, ... (its own log and dumps), and the import joins the
    parts. A deck written without restart files starts again from the beginning.
    ``restart_interval_s`` and ``max_sag_fraction`` go to the export (defaults: 0.25 s of
    rotation between restart files; facets sagging at most 0.5 % of the smallest bead).
    """
    from sim.peers.dump import import_dumps
    from sim.peers.export import export_to_liggghts
    from sim.peers.metadata import load_metadata

    deck = out / "liggghts"
    track = out / "liggghts.h5"
    if track.exists():
        return track, None
    t0 = time.perf_counter()
    if not import_partial and not liggghts_totals(deck)["finished"]:
        restart = newest_restart(deck) if (deck / "in.continue").exists() else None
        if restart is None:
            export_to_liggghts(scene, deck, restart_interval_s=restart_interval_s,
                               max_sag_fraction=max_sag_fraction)   # tracks.dump: every bed
            mpirun(deck, n_proc, ["-in", "in.tumbler"], deck / "log.txt")
        while not liggghts_totals(deck)["finished"]:
            part = len(part_logs(deck)) + 1
            restart = newest_restart(deck)
            print(f"LIGGGHTS: continuing from {restart.name} as part {part}", flush=True)
            mpirun(deck, n_proc, ["-in", "in.continue", "-var", "restart", restart.name,
                                   "-var", "part", str(part)], deck / f"log.part{part}.txt")
    meta = load_metadata(deck / "case.toml", producer=PRODUCER)
    import_dumps(track_dumps(deck), track, meta, timestep_s=scene.dt_s, progress=False)
    return track, time.perf_counter() - t0


def liggghts_totals(deck: Path) -> dict:
    """Steps and seconds LIGGGHTS ran, from its logs (every part), and whether it finished.

    Each ``run`` prints thermo lines (step, atoms, kinetic energy, cpu seconds since the
    run began) and, when it ends or is signalled, a ``Loop time``; a job killed outright
    prints no Loop time, and its last thermo line stands for it. A run's steps are its last
    thermo step minus its first (a continuation starts at its restart's step).
    """
    import re

    totals = {"steps": 0, "seconds": 0.0, "procs": None, "finished": False, "planned": 0}
    record = deck / "deck.json"
    if not record.exists():
        return totals
    plan = json.loads(record.read_text())
    totals["planned"] = plan["n_settle_steps"] + plan["n_steps"]
    all_segments = []
    for log_path in part_logs(deck):
        log = log_path.read_text(errors="replace")
        loops = [float(w) for w in re.findall(r"Loop time of ([0-9.eE+-]+) on \d+ procs", log)]
        procs = re.findall(r"Loop time of [0-9.eE+-]+ on (\d+) procs", log)
        totals["procs"] = int(procs[-1]) if procs else totals["procs"]
        segments = []   # [first step, last step, cpu s] per run command
        for a, b in re.findall(r"^\s+(\d+)\s+\d+\s+\S+\s+([0-9.eE+-]+)\s*$", log, flags=re.M):
            step, cpu = int(a), float(b)
            if not segments or step < segments[-1][1]:
                segments.append([step, step, cpu])
            else:
                segments[-1][1:] = [step, cpu]
        totals["steps"] += sum(last - first for first, last, _ in segments)
        totals["seconds"] += sum(loops) + sum(cpu for _, _, cpu in segments[len(loops):])
        all_segments += segments
    # settling is one run command, the rotation the next (and each continuation's)
    n_before = 1 if plan["n_settle_steps"] > 0 else 0
    totals["finished"] = len(all_segments) > n_before and \
        all_segments[-1][1] >= plan["n_steps"]
    return totals


def snapshots(track_path, stride=1, t_max=math.inf):
    """Positions (T, N, 3) and velocities of the tracks sampled at common times <= t_max.

    The times are those of the longest track; a track that lacks some of them (a particle
    one part of a continued run did not dump, e.g. the tracer of an old deck's first part)
    is left out rather than cutting every track to its length.
    """
    from tumblerlab.trackfile import iter_tracks

    tracks = [(tr.data["t"].to_numpy(), tr.data[["x", "y", "z"]].to_numpy(),
               tr.data[["vx", "vy", "vz"]].to_numpy()) for tr in iter_tracks(track_path)]
    t = max((tt for tt, _, _ in tracks), key=len)
    n = int(np.searchsorted(t, t_max + 1e-9))
    whole = [(p[:n], v[:n]) for tt, p, v in tracks
             if len(tt) >= n and np.allclose(tt[:n], t[:n], rtol=0, atol=1e-9)]
    P = np.stack([p for p, _ in whole], axis=1)[::stride]
    V = np.stack([v for _, v in whole], axis=1)[::stride]
    return t[:n][::stride], P, V


#: Agreement asked for (issue 10): free-surface angle within 1 degree, the other
#: quantities within 3 % -- where the statistics can resolve that much.
ANGLE_TOLERANCE_DEG = 1.0
RELATIVE_TOLERANCE = 0.03
#: Snapshots are averaged in blocks of this length before standard errors are taken
#: (consecutive 20 Hz snapshots of the same flow are not independent).
BLOCK_S = 0.25


def block_mean_sem(t, values, block_s=BLOCK_S):
    """Mean and standard error of ``values`` from means over blocks of ``block_s``."""
    ok = np.isfinite(values)
    t, values = np.asarray(t)[ok], np.asarray(values)[ok]
    if values.size == 0:
        return math.nan, math.nan
    block = np.floor((t - t.min()) / block_s).astype(int)
    means = np.array([values[block == b].mean() for b in np.unique(block)])
    sem = float(np.std(means, ddof=1) / math.sqrt(means.size)) if means.size > 1 else math.nan
    return float(np.mean(values)), sem


def surface_and_layer(track_path, radius_m, omega, d_bed, t_max=math.inf):
    """Free-surface angle [deg] and flowing-layer thickness [m] at the equator.

    Both over the second half of the rotation (up to ``t_max``): the angle per snapshot
    from a plane fit of the top particles; the layer, in the slab |x| < d, |y| < 2 d, as
    the vertical depth below the slab's highest particle of its deepest particle moving
    faster than 0.3 omega R relative to the solid body, with heights taken relative to
    the fitted surface's slope (``z - y tan(angle)``, the depth at y = 0; without it the
    slope across the slab, 4 d tan(angle), would add up to 9 mm for 4 mm beds).
    Also returns the angle's whole time series (for the figure).
    """
    from sim.observables import surface_angle_fit
    from tumblerlab.frame import solid_body_velocity

    t, P, V = snapshots(track_path, t_max=t_max)
    radii = np.full(P.shape[1], d_bed / 2)
    angle = np.degrees([surface_angle_fit(p, radii, radius_m) for p in P])
    late = t >= t[-1] / 2
    thick = np.full(t.size, math.nan)
    for k in np.flatnonzero(late & np.isfinite(angle)):
        p, v = P[k], V[k]
        slab = (np.abs(p[:, 0]) < d_bed) & (np.abs(p[:, 1]) < 2 * d_bed)
        if slab.sum() < 5:
            continue
        dv = np.linalg.norm(v[slab] - solid_body_velocity(p[slab], omega), axis=1)
        moving = dv > 0.3 * omega * radius_m
        if moving.any():
            height = p[slab, 2] - p[slab, 1] * math.tan(math.radians(angle[k]))
            thick[k] = height.max() - height[moving].min()
    a, a_sem = block_mean_sem(t[late], angle[late])
    h, h_sem = block_mean_sem(t[late], thick[late])
    return {"angle_deg": a, "angle_sem_deg": a_sem, "layer_m": h, "layer_sem_m": h_sem,
            "window_s": [float(t[late][0]), float(t[-1])], "n_snapshots": int(late.sum()),
            "angle_series": {"t_s": t.tolist(), "angle_deg": angle.tolist()}}


def wall_rotation(track_path, radius_m, omega, d_bed, t_max) -> float:
    """The bed's rotation at the wall over the second half of the rotation (up to
    ``t_max``): the median of ``v_theta / (omega rho)`` in the layer touching the wall
    below the axis (:func:`compare.wall_slip`); 1 is solid-body rotation. A diagnostic:
    a smooth wall's grip sets how far its bed slips, and so its drift."""
    from compare import wall_slip
    from tumblerlab.trackfile import iter_tracks

    slip = wall_slip(iter_tracks(track_path), radius_m, omega, d_bed,
                     t_min_s=t_max / 2, t_max_s=t_max + 1e-9)
    return float(slip["median_ratio"].iloc[0])


def circulation_stats(paths, t_max=math.inf):
    """Period, drift and displacement of the complete circulations of both runs that
    end by ``t_max``."""
    from compare import load_circulations, two_sample

    data = load_circulations(paths, CROSSVAL_OPTIONS)
    done = data.complete
    done = done[done["start_time_s"] + done["period_s"] <= t_max + 1e-9]
    by_file = {str(p): g for p, g in done.groupby("file")}
    a, b = (by_file.get(str(p)) for p in paths)
    out = {}
    for q in ("period_s", "drift_m", "displacement_m"):
        va = a[q].to_numpy() if a is not None else np.array([])
        vb = b[q].to_numpy() if b is not None else np.array([])
        res = two_sample(va, vb, rng=0)
        out[q] = {"tumblerlab": res["mean_a"], "liggghts": res["mean_b"],
                  "sd": [float(np.std(va, ddof=1)) if va.size > 1 else math.nan,
                         float(np.std(vb, ddof=1)) if vb.size > 1 else math.nan],
                  "n": [int(va.size), int(vb.size)],
                  **{k: res[k] for k in ("difference", "ci_low", "ci_high", "welch_p")}}
    return out


def engine_wall_times(out: Path, ours: Path, scene) -> dict:
    """Wall time [s] of each engine's run, from its own record, and its speed.

    tumblerlab: ``results/wall_s`` of the output (all sessions of a resumed run);
    LIGGGHTS: the sum of the ``Loop time`` lines of its logs (settling, rotation and
    any continuation; :func:`liggghts_totals`).
    """
    from sim.output import read_results

    res = read_results(ours)
    n_bed = res["n_bed"] + res["n_tracers"]
    steps = (res["settle"]["duration_s"] + scene.time.duration_s) / res["dt_s"]
    peer = liggghts_totals(out / "liggghts")
    peer_steps, peer_s = peer["steps"], peer["seconds"]
    partial = not peer["finished"]
    ours_s = float(res["wall_s"])
    return {"tumblerlab_s": ours_s, "tumblerlab_threads": res.get("threads"),
            "liggghts_s": peer_s, "liggghts_procs": peer["procs"],
            "liggghts_stopped_early": partial, "liggghts_steps": peer_steps,
            "tumblerlab_M_steps_s": n_bed * steps / ours_s / 1e6 if steps else math.nan,
            "liggghts_M_steps_s": n_bed * peer_steps / peer_s / 1e6 if peer_s else math.nan}


def last_time(track_path) -> float:
    """The latest time any track of the file reached [s] (how far the run got)."""
    from tumblerlab.trackfile import time_spans

    return max(last for _, last, n in time_spans(track_path).values() if n)


#: Fewest circulations per engine for a verdict on their statistics.
MIN_CIRCULATIONS = 30


def series_rms_difference(a: dict, b: dict) -> float:
    """RMS difference [deg] of two angle time series at their common sample times."""
    ta, tb = np.round(a["t_s"], 9), np.round(b["t_s"], 9)
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    d = np.asarray(a["angle_deg"])[ia] - np.asarray(b["angle_deg"])[ib]
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d ** 2))) if d.size else math.nan


def verdict(diff, low, high, tolerance):
    """``agrees`` (``|diff| <= tolerance``), ``within statistics`` (the 95 % interval
    ``[low, high]`` holds 0), ``differs``, or ``no data``."""
    if not math.isfinite(diff):
        return "no data"
    if abs(diff) <= tolerance:
        return "agrees"
    if math.isfinite(low) and low <= 0.0 <= high:
        return "within statistics"
    return "differs"


def yardstick(ours, other, radius_m, omega, d_bed, t_max, ours_surface=None) -> dict:
    """The statistics of the engine comparison between two tumblerlab runs of one scene
    from two initial beds, over the same window: how far two realisations differ.

    The engines start from the same bed, but a chaotic granular flow forgets its initial
    state within the first avalanche, so over a short window the engines differ like two
    realisations; the bootstrap intervals, which treat circulations as independent, do
    not show that scatter, and this does. ``ours_surface``: the first run's
    :func:`surface_and_layer`, if already measured.
    """
    reached_s = last_time(other)
    if reached_s < t_max - 1e-6:
        raise TumblerError(f"crossval: yardstick {other} reaches {reached_s:.2f} s of "
                         f"rotation, short of the {t_max:.2f} s compared")
    return {"file": str(other),
            "surface": [ours_surface or surface_and_layer(ours, radius_m, omega, d_bed, t_max),
                        surface_and_layer(other, radius_m, omega, d_bed, t_max)],
            "circulations": circulation_stats([ours, other], t_max)}


def yardstick_rows(wall: str, y: dict) -> list[str]:
    """Markdown rows of :func:`yardstick`: first run minus second, with 95 % intervals."""
    a, b = y["surface"]
    d = a["angle_deg"] - b["angle_deg"]
    half = 1.96 * math.hypot(a["angle_sem_deg"], b["angle_sem_deg"])
    rows = [f"| {wall} | yardstick, two initial beds of tumblerlab: free-surface angle [deg] "
            f"| {a['angle_deg']:.2f} | {b['angle_deg']:.2f} | {d:+.2f} ({d - half:+.2f}, "
            f"{d + half:+.2f}) | | |"]
    for q, c in y["circulations"].items():
        unit, scale = ("s", 1.0) if q == "period_s" else ("mm", 1e3)
        rows.append(f"| {wall} | yardstick, two initial beds of tumblerlab: "
                    f"{q.rsplit('_', 1)[0]} [{unit}] (n = {c['n'][0]}, {c['n'][1]}) | "
                    f"{scale * c['tumblerlab']:.3f} | {scale * c['liggghts']:.3f} | "
                    f"{scale * c['difference']:+.3f} ({scale * c['ci_low']:+.3f}, "
                    f"{scale * c['ci_high']:+.3f}) | | |")
    return rows


def table_rows(wall: str, r: dict) -> list[str]:
    """Markdown rows: value per engine, difference with its 95 % interval, verdict."""
    a, b = r["tumblerlab"], r["liggghts"]
    rows = []
    d = a["angle_deg"] - b["angle_deg"]
    half = 1.96 * math.hypot(a["angle_sem_deg"], b["angle_sem_deg"])
    rows.append(f"| {wall} | free-surface angle [deg] | {a['angle_deg']:.2f} +- "
                f"{a['angle_sem_deg']:.2f} | {b['angle_deg']:.2f} +- {b['angle_sem_deg']:.2f} | "
                f"{d:+.2f} ({d - half:+.2f}, {d + half:+.2f}) | 1 deg | "
                f"{verdict(d, d - half, d + half, ANGLE_TOLERANCE_DEG)} |")
    d = a["layer_m"] - b["layer_m"]
    half = 1.96 * math.hypot(a["layer_sem_m"], b["layer_sem_m"])
    rows.append(f"| {wall} | flowing layer at the equator [mm] | {1e3 * a['layer_m']:.1f} +- "
                f"{1e3 * a['layer_sem_m']:.1f} | {1e3 * b['layer_m']:.1f} +- "
                f"{1e3 * b['layer_sem_m']:.1f} | {1e3 * d:+.1f} ({1e3 * (d - half):+.1f}, "
                f"{1e3 * (d + half):+.1f}) | 3 % | "
                f"{verdict(d, d - half, d + half, RELATIVE_TOLERANCE * b['layer_m'])} |")
    rms = series_rms_difference(a["angle_series"], b["angle_series"])
    rows.append(f"| {wall} | free-surface angle against time, RMS difference [deg] | | | "
                f"{rms:.2f} | 1 deg | {'agrees' if rms <= ANGLE_TOLERANCE_DEG else 'differs'} |")
    for q, c in r["circulations"].items():
        unit, scale = ("s", 1.0) if q == "period_s" else ("mm", 1e3)
        # drift and displacement average near zero: 3 % of the per-circulation scatter
        sd = [v for v in c["sd"] if math.isfinite(v)]
        ref = abs(c["liggghts"]) if q == "period_s" else (np.mean(sd) if sd else math.nan)
        tol = RELATIVE_TOLERANCE * ref
        rows.append(f"| {wall} | {q.rsplit('_', 1)[0]} [{unit}] (n = {c['n'][0]}, {c['n'][1]}) "
                    f"| {scale * c['tumblerlab']:.3f} | {scale * c['liggghts']:.3f} | "
                    f"{scale * c['difference']:+.3f} ({scale * c['ci_low']:+.3f}, "
                    f"{scale * c['ci_high']:+.3f}) | "
                    f"{'3 %' if q == 'period_s' else f'3 % of s.d. ({scale * tol:.2f})'} | "
                    + (f"{verdict(c['difference'], c['ci_low'], c['ci_high'], tol)} |"
                       if min(c["n"]) >= MIN_CIRCULATIONS else "too few circulations |"))
    if "wall_rotation" in r:
        ra, rb = r["wall_rotation"]
        rows.append(f"| {wall} | bed rotation at the wall, median v_theta / (omega rho) "
                    f"(diagnostic) | {ra:.3f} | {rb:.3f} | {ra - rb:+.3f} | | |")
    w = r["wall_s"]
    rows.append(f"| {wall} | wall time [s] (M bed particle-steps/s) | "
                f"{w['tumblerlab_s']:.0f} ({w['tumblerlab_M_steps_s']:.2f}; "
                f"{w['tumblerlab_threads']} thread) | {w['liggghts_s']:.0f} "
                f"({w['liggghts_M_steps_s']:.2f}; {w['liggghts_procs']} proc"
                f"{'; stopped early' if w['liggghts_stopped_early'] else ''}) | | | |")
    rows.insert(0, f"| {wall} | rotation compared [s] | {r['rotation_compared_s']:.2f} | "
                   f"{r['rotation_compared_s']:.2f} | | | |")
    if "yardstick" in r:
        rows += yardstick_rows(wall, r["yardstick"])
    return rows


def compare_wall(wall: str, out: Path, *, bed_diameter_m=0.004, radius_m=0.07, settle_s=0.5,
                 duration_s=4.0, n_proc=2, threads=2, import_partial=False,
                 yardstick_run: Path | None = None) -> dict:
    """Run (or reuse) both engines on ``wall``'s scene in ``out`` and measure them alike.

    Writes ``out/scene.toml``; runs :func:`run_tumblerlab` and :func:`run_liggghts`; over
    the rotation both reached: :func:`engine_wall_times`, :func:`surface_and_layer` of
    each, :func:`circulation_stats`, :func:`wall_rotation` of each and, with
    ``yardstick_run``, :func:`yardstick`.

    Returns
    -------
    dict
        The results :func:`table_rows` renders.
    """
    from sim.scene import parse_scene

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = scene_text(wall, bed_diameter_m, settle_s, duration_s, radius_m)
    (out / "scene.toml").write_text(text)
    scene = parse_scene(text, str(out / "scene.toml"))
    ours, _ = run_tumblerlab(scene, out, threads)
    peer, _ = run_liggghts(scene, out, n_proc, import_partial)
    R, om, d = scene.tumbler.radius_m, scene.tumbler.omega_rad_s, scene.bed.diameter_m
    t_max = min(last_time(ours), last_time(peer))   # the window both engines ran
    result = {"wall_s": engine_wall_times(out, ours, scene), "rotation_compared_s": t_max,
              "tumblerlab": surface_and_layer(ours, R, om, d, t_max),
              "liggghts": surface_and_layer(peer, R, om, d, t_max),
              "circulations": circulation_stats([ours, peer], t_max),
              "wall_rotation": [wall_rotation(p, R, om, d, t_max) for p in (ours, peer)]}
    if yardstick_run is not None:
        result["yardstick"] = yardstick(ours, yardstick_run, R, om, d, t_max,
                                        result["tumblerlab"])
    return result


def results_markdown(results: dict) -> str:
    """The comparison of every wall as one Markdown table (:func:`table_rows`)."""
    lines = ["| wall | quantity | tumblerlab | LIGGGHTS | difference (95 % CI) | tolerance "
             "| verdict |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for wall, r in results.items():
        lines += table_rows(wall, r)
    return "\n".join(lines)


def write_results(results: dict, out_root: Path, name: str) -> str:
    """``out_root/<name>.md``, ``.json`` and ``_angle.png`` of the results; the table."""
    table = results_markdown(results)
    (out_root / f"{name}.md").write_text(table + "\n")
    (out_root / f"{name}.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    angle_figure(results, out_root / f"{name}_angle.png")
    return table


def angle_figure(results: dict, path: Path):
    """Free-surface angle against time, both engines, one panel per wall."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 3.4), squeeze=False)
    for ax, (wall, r) in zip(axes[0], results.items()):
        for engine, style in (("tumblerlab", "-"), ("liggghts", "--")):
            s = r[engine]["angle_series"]
            ax.plot(s["t_s"], s["angle_deg"], style, label=engine)
        ax.axvspan(*r["tumblerlab"]["window_s"], color="0.9", zorder=0)
        ax.set(title=f"{wall} wall", xlabel="time since the rotation started [s]",
               ylabel="free-surface angle [deg]")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------- tumblerlab against committed numbers
#
# After a change to tumblerlab's physics the comparison can be re-run on tumblerlab's side
# alone: LIGGGHTS is unchanged, so its committed statistics stand (its smooth run took five
# hours). The committed table (docs/figures/peers/crossval.md, as ``table_rows`` wrote it)
# is parsed into a small JSON record (:func:`reference_from_table`); the new run is then
# set beside LIGGGHTS' numbers and tumblerlab's own from before the change
# (:func:`before_after_rows`).

CIRCULATION_QUANTITIES = ("period_s", "drift_m", "displacement_m")
_NUMBER = r"[-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?"


def _numbers(cell: str) -> list[float]:
    import re

    return [float(x) for x in re.findall(_NUMBER, cell)]


def _parse_row(entry: dict, quantity: str, cells: list[str]):
    """One row of a committed table into ``entry`` (SI units)."""
    ours, peer, diff = cells[0], cells[1], cells[2]
    if quantity.startswith("rotation compared"):
        entry["window_s"] = _numbers(ours)[0]
    elif quantity.startswith("free-surface angle [deg]"):
        for key, cell in (("tumblerlab_before", ours), ("liggghts", peer)):
            entry[key]["angle_deg"], entry[key]["angle_sem_deg"] = _numbers(cell)[:2]
    elif quantity.startswith("flowing layer"):
        for key, cell in (("tumblerlab_before", ours), ("liggghts", peer)):
            m, s = _numbers(cell)[:2]
            entry[key]["layer_m"], entry[key]["layer_sem_m"] = 1e-3 * m, 1e-3 * s
    elif quantity.startswith("free-surface angle against time"):
        entry["angle_rms_difference_deg"] = _numbers(diff)[0]
    elif quantity.startswith("bed rotation at the wall"):
        entry["tumblerlab_before"]["wall_rotation"] = _numbers(ours)[0]
        entry["liggghts"]["wall_rotation"] = _numbers(peer)[0]
    elif quantity.startswith("wall time"):
        for key, cell in (("tumblerlab_before", ours), ("liggghts", peer)):
            s, rate, units = _numbers(cell)[:3]
            entry[key].update(wall_s=s, M_steps_s=rate, cores=int(units))
    else:
        for q in CIRCULATION_QUANTITIES:
            if quantity.startswith(q.rsplit("_", 1)[0] + " ["):
                scale = 1.0 if q == "period_s" else 1e-3
                n_a, n_b = (int(v) for v in _numbers(quantity.split("(n =")[1])[:2])
                d, lo, hi = (scale * v for v in _numbers(diff)[:3])
                entry["circulations"][q] = {
                    "tumblerlab_before": scale * _numbers(ours)[0],
                    "liggghts": scale * _numbers(peer)[0], "n": [n_a, n_b],
                    "difference": d, "ci_low": lo, "ci_high": hi}


def reference_from_table(text: str) -> dict:
    """The engine comparison of a committed cross-validation table (``table_rows``' Markdown)
    as ``{wall: {"window_s", "liggghts", "tumblerlab_before", "circulations", ...}}``, in SI
    units; yardstick rows are left out."""
    out = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 7 or cells[0] in ("wall", "---") or "yardstick" in cells[1]:
            continue
        entry = out.setdefault(cells[0], {"tumblerlab_before": {}, "liggghts": {},
                                          "circulations": {}})
        _parse_row(entry, cells[1], cells[2:])
    return out


def reference_errors(c: dict) -> dict:
    """Standard errors and standard deviations of each engine's mean of one committed
    circulation quantity, recovered from the committed 95 % interval of their difference.

    The per-circulation samples are not committed, only the difference's bootstrap interval
    (half-width ~ 1.96 se of the difference); it is split between the engines assuming one
    per-circulation standard deviation for both (the committed tables show the engines'
    scatter alike): ``se_k = se_diff sqrt((1/n_k) / (1/n_a + 1/n_b))``, ``sd = se_k sqrt(n_k)``.
    """
    n_a, n_b = c["n"]
    se_diff = (c["ci_high"] - c["ci_low"]) / (2 * 1.96)
    share = 1.0 / n_a + 1.0 / n_b
    se_a, se_b = (se_diff * math.sqrt((1.0 / n) / share) for n in (n_a, n_b))
    return {"se": [se_a, se_b], "sd": se_diff / math.sqrt(share)}


def choose_reference(windows: list[dict], reached_s: float) -> dict | None:
    """The committed window of longest rotation that the new run reached, or None."""
    fit = [w for w in windows if w["window_s"] <= reached_s + 1e-6]
    return max(fit, key=lambda w: w["window_s"]) if fit else None


def circulation_samples(path, t_max=math.inf) -> dict:
    """Mean, standard deviation, standard error and count of the period [s], drift [m] and
    displacement [m] of one run's complete circulations ending by ``t_max``."""
    from compare import load_circulations

    done = load_circulations([path], CROSSVAL_OPTIONS).complete
    done = done[done["start_time_s"] + done["period_s"] <= t_max + 1e-9]
    out = {}
    for q in CIRCULATION_QUANTITIES:
        v = done[q].to_numpy(dtype=float)
        sd = float(np.std(v, ddof=1)) if v.size > 1 else math.nan
        out[q] = {"mean": float(np.mean(v)) if v.size else math.nan, "sd": sd, "n": int(v.size),
                  "se": sd / math.sqrt(v.size) if v.size > 1 else math.nan}
    return out


def measure_tumblerlab(path, scene, t_max: float) -> dict:
    """The comparison's statistics of one tumblerlab run over ``[0, t_max]`` of rotation."""
    from sim.output import read_results

    R, om, d = scene.tumbler.radius_m, scene.tumbler.omega_rad_s, scene.bed.diameter_m
    res = read_results(path)
    n_bed = res["n_bed"] + res["n_tracers"]
    steps = (res["settle"]["duration_s"] + last_time(path)) / res["dt_s"]
    return {"window_s": t_max, "surface": surface_and_layer(path, R, om, d, t_max),
            "circulations": circulation_samples(path, t_max),
            "wall_rotation": wall_rotation(path, R, om, d, t_max),
            "wall_s": float(res["wall_s"]), "threads": res.get("threads"),
            "M_steps_s": n_bed * steps / float(res["wall_s"]) / 1e6,
            "reached_s": last_time(path)}


def _interval_cell(d, se, scale, digits):
    half = 1.96 * se
    return f"{scale * d:+.{digits}f} ({scale * (d - half):+.{digits}f}, " \
           f"{scale * (d + half):+.{digits}f})"


def _judged(d, se, tol):
    return verdict(d, d - 1.96 * se, d + 1.96 * se, tol)


def _surface_rows(wall, new, ref):
    a, old, lig = new["surface"], ref["tumblerlab_before"], ref["liggghts"]
    rows = []
    for key, sem, label, scale, digits, tol in (
            ("angle_deg", "angle_sem_deg", "free-surface angle [deg]", 1.0, 2,
             ANGLE_TOLERANCE_DEG),
            ("layer_m", "layer_sem_m", "flowing layer at the equator [mm]", 1e3, 1,
             RELATIVE_TOLERANCE * lig["layer_m"])):
        d_old = a[key] - old[key]
        se_old = math.hypot(a[sem], old[sem])
        d_lig = a[key] - lig[key]
        se_lig = math.hypot(a[sem], lig[sem])
        tol_text = "1 deg" if key == "angle_deg" else "3 %"
        rows.append(f"| {wall} | {label} | {scale * old[key]:.{digits}f} +- "
                    f"{scale * old[sem]:.{digits}f} | {scale * a[key]:.{digits}f} +- "
                    f"{scale * a[sem]:.{digits}f} | {_interval_cell(d_old, se_old, scale, digits)}"
                    f" {_judged(d_old, se_old, tol)} | {scale * lig[key]:.{digits}f} +- "
                    f"{scale * lig[sem]:.{digits}f} | "
                    f"{_interval_cell(d_lig, se_lig, scale, digits)} | {tol_text} | "
                    f"{_judged(d_lig, se_lig, tol)} |")
    return rows


def _circulation_rows(wall, new, ref):
    rows = []
    for q in CIRCULATION_QUANTITIES:
        c, a = ref["circulations"][q], new["circulations"][q]
        err = reference_errors(c)
        se_old, se_lig = err["se"]
        unit, scale = ("s", 1.0) if q == "period_s" else ("mm", 1e3)
        tol = RELATIVE_TOLERANCE * (abs(c["liggghts"]) if q == "period_s" else
                                    np.nanmean([a["sd"], err["sd"]]))
        d_old, s_old = a["mean"] - c["tumblerlab_before"], math.hypot(a["se"], se_old)
        d_lig, s_lig = a["mean"] - c["liggghts"], math.hypot(a["se"], se_lig)
        few = min(a["n"], *c["n"]) < MIN_CIRCULATIONS
        judge = (lambda d, s: "too few circulations") if few else \
            (lambda d, s: _judged(d, s, tol))
        tol_text = "3 %" if q == "period_s" else f"3 % of s.d. ({scale * tol:.2f})"
        rows.append(f"| {wall} | {q.rsplit('_', 1)[0]} [{unit}] (n = {c['n'][0]}, {a['n']}, "
                    f"{c['n'][1]}) | {scale * c['tumblerlab_before']:.3f} | "
                    f"{scale * a['mean']:.3f} | {_interval_cell(d_old, s_old, scale, 3)} "
                    f"{judge(d_old, s_old)} | {scale * c['liggghts']:.3f} | "
                    f"{_interval_cell(d_lig, s_lig, scale, 3)} | {tol_text} | "
                    f"{judge(d_lig, s_lig)} |")
    return rows


def before_after_rows(wall: str, new: dict, ref: dict | None) -> list[str]:
    """Markdown rows: tumblerlab before the change, after it, their difference (95 % interval,
    verdict), LIGGGHTS, after minus LIGGGHTS (95 % interval), tolerance, verdict.

    Intervals are normal (+-1.96 standard errors): the committed runs' per-circulation
    samples are gone, so their standard errors come from :func:`reference_errors`. Without
    a committed window the new run reached (``ref`` None) only its own numbers are given.
    """
    if ref is None:
        a = new["surface"]
        return [f"| {wall} | rotation reached [s] (no committed window this short) | | "
                f"{new['reached_s']:.2f} | | | | | |",
                f"| {wall} | free-surface angle [deg] | | {a['angle_deg']:.2f} +- "
                f"{a['angle_sem_deg']:.2f} | | | | | |"]
    old, lig = ref["tumblerlab_before"], ref["liggghts"]
    rows = [f"| {wall} | rotation compared [s] (new run reached {new['reached_s']:.2f}) | "
            f"{ref['window_s']:.2f} | {new['window_s']:.2f} | | {ref['window_s']:.2f} | | | |"]
    rows += _surface_rows(wall, new, ref) + _circulation_rows(wall, new, ref)
    w_old, w_new = old.get("wall_rotation", math.nan), new["wall_rotation"]
    w_lig = lig.get("wall_rotation", math.nan)
    rows.append(f"| {wall} | bed rotation at the wall, median v_theta / (omega rho) "
                f"(diagnostic) | {w_old:.3f} | {w_new:.3f} | {w_new - w_old:+.3f} | "
                f"{w_lig:.3f} | {w_new - w_lig:+.3f} | | |")
    rows.append(f"| {wall} | wall time [s] (M bed particle-steps/s; cores) | {old['wall_s']:.0f} "
                f"({old['M_steps_s']:.2f}; {old['cores']}) | {new['wall_s']:.0f} "
                f"({new['M_steps_s']:.2f}; {new['threads']}) | | {lig['wall_s']:.0f} "
                f"({lig['M_steps_s']:.2f}; {lig['cores']}) | | | |")
    return rows


BEFORE_AFTER_HEADER = (
    "| wall | quantity | tumblerlab before | tumblerlab after | after - before (95 % CI) "
    "verdict | LIGGGHTS | after - LIGGGHTS (95 % CI) | tolerance | verdict |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def compare_wall_to_reference(wall: str, out: Path, reference: dict, *, bed_diameter_m=0.004,
                              radius_m=0.07, settle_s=0.5, duration_s=4.0, threads=1,
                              run=True) -> dict:
    """Run (or resume, or with ``run=False`` only read) tumblerlab's half of ``wall``'s
    comparison in ``out`` and measure it over the longest committed window it reached
    (``reference``: ``{"walls": {wall: [window, ...]}}``, :func:`reference_from_table`'s
    entries). Returns ``{"new": ..., "reference": window or None}``."""
    from sim.scene import parse_scene

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = scene_text(wall, bed_diameter_m, settle_s, duration_s, radius_m)
    (out / "scene.toml").write_text(text)
    scene = parse_scene(text, str(out / "scene.toml"))
    path = run_tumblerlab(scene, out, threads)[0] if run else out / "tumblerlab.h5"
    if not path.exists():
        raise TumblerError(f"crossval: {path} does not exist: run without --analyse-only")
    reached = last_time(path)
    ref = choose_reference(reference["walls"].get(wall, []), reached)
    t_max = ref["window_s"] if ref is not None else reached
    return {"new": measure_tumblerlab(path, scene, t_max), "reference": ref}


def write_before_after(results: dict, out_root: Path, name: str) -> str:
    """``out_root/<name>.md`` and ``.json`` of :func:`compare_wall_to_reference` results."""
    lines = [BEFORE_AFTER_HEADER]
    for wall, r in results.items():
        lines += before_after_rows(wall, r["new"], r["reference"])
    table = "\n".join(lines)
    (out_root / f"{name}.md").write_text(table + "\n")
    (out_root / f"{name}.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    return table
