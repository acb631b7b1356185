"""Cross-validate tumblerlab against LIGGGHTS on the same tumbler scene.

    python bench/crossval_liggghts.py -o bench/out/crossval [--wall smooth rough]
        [--bed-diameter-m 0.004] [--radius-m 0.07] [--settle-s 0.5] [--duration-s 4.0]
        [--np 2] [--threads 2] [--import-partial] [--yardstick WALL=RUN.h5 ...]

For each wall, one scene (the paper's law, 14 cm sphere, 30 % fill, 15 rpm; a rough wall of
particles of the bed's size) is written once; tumblerlab runs it (``sim.tumbler.run_scene``)
and LIGGGHTS runs the deck that ``sim.peers.export`` writes for it, from the *same* random
initial bed, settling for the same time (tumblerlab's early settling stop is switched off)
and rotating for the same simulated time. Every bed particle is tracked at 20 Hz by both
(LIGGGHTS: the deck's ``tracks.dump``); LIGGGHTS' dump is imported with ``sim.peers.dump``
into a track file. Both are then analysed by the same code:

- free-surface angle (plane fit of the top particles, ``sim.observables.surface_angle_fit``)
  over the second half of the rotation, mean and standard error;
- flowing-layer thickness at the equator: in the slab |x| < d, |y| < 2 d, the depth below
  the highest particle of the deepest particle moving faster than 0.3 omega R relative to
  the solid body;
- mean circulation period, drift and displacement of the complete circulations
  (``compare.load_circulations``), with the difference tumblerlab - LIGGGHTS, its 95 %
  bootstrap interval and a Welch test (``compare.two_sample``);
- each engine's wall time, from its own record (tumblerlab's output, LIGGGHTS' log).

Each difference is judged against the issue's tolerance (1 degree for the angle, 3 % for
the rest; for drift and displacement, whose means are near zero, 3 % of the
per-circulation standard deviation): "agrees" when within it, "within statistics" when
larger but inside the 95 % interval of the difference, "differs" otherwise. Standard
errors of the angle and layer come from 0.25 s block means (consecutive snapshots are
correlated); the bootstrap treats circulations as independent (neighbouring beads'
circulations are not), so its intervals are somewhat optimistic. ``--yardstick`` names a
second tumblerlab run of a wall's scene from another seed: the same statistics between the
two initial beds, over the same window, show how far two realisations of one engine differ
(the engines start from one bed but diverge within the first avalanche).

It prints a Markdown table and writes it with the raw numbers to OUT/crossval.md,
OUT/crossval.json and the angle against time to OUT/crossval_angle.png (``crossval_<wall>``
when one wall is given, so that two walls can run side by side and be tabled together by a
last call naming both). A finished run's outputs are reused (delete OUT/<wall>/ to rerun);
an interrupted tumblerlab run resumes from its checkpoint, an interrupted LIGGGHTS run goes
on from its newer restart file (``in.continue``, part 2, 3, ...: its own log and dumps, joined
on import), so a comparison longer than one sitting is run by repeating the command.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np


def scene_text(wall: str, d_bed: float, settle_s: float, duration_s: float,
               radius_m: float = 0.07) -> str:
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


def _finished_run(path: Path, duration_s: float, interval_s: float) -> bool:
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
    from sim.tumbler import run_scene

    path = out / "tumblerlab.h5"
    if _finished_run(path, scene.time.duration_s, scene.output.tracer_interval_s):
        return path, None
    t0 = time.perf_counter()
    run_scene(scene, path, threads=threads, resume=path.exists(), progress=True)
    return path, time.perf_counter() - t0


PRODUCER = "LIGGGHTS-PUBLIC 3.8 (Debian)"


def _part_logs(deck: Path) -> list[Path]:
    """The logs of a LIGGGHTS run in order: the first job's, then each continuation's."""
    parts = sorted(deck.glob("log.part*.txt"), key=lambda p: int(p.stem.split("part")[1]))
    return [deck / "log.txt", *parts] if (deck / "log.txt").exists() else parts


def _track_dumps(deck: Path) -> list[Path]:
    """The tracked beds' dumps in order (``tracks.dump``, ``tracks.2.dump``, ...)."""
    first = next((p for p in (deck / "tracks.dump", deck / "all.dump") if p.exists()), None)
    parts = sorted(deck.glob("tracks.*.dump"), key=lambda p: int(p.name.split(".")[1]))
    return ([first] if first else []) + parts


def _newest_restart(deck: Path) -> Path | None:
    """The newest restart file of a run: the deck's own (``restart.tumbler.a``/``.b``) or
    one LIGGGHTS wrote when the job was stopped by a signal (``restart_forced_*.data``,
    e.g. a cluster's time limit)."""
    files = [p for p in (deck / "restart.tumbler.a", deck / "restart.tumbler.b") if p.exists()]
    files += sorted(deck.glob("restart_forced_*.data"))
    return max(files, key=lambda p: p.stat().st_mtime) if files else None


def _mpirun(deck: Path, n_proc: int, args: list[str], log_path: Path):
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
    if not import_partial and not _liggghts_totals(deck)["finished"]:
        restart = _newest_restart(deck) if (deck / "in.continue").exists() else None
        if restart is None:
            export_to_liggghts(scene, deck, restart_interval_s=restart_interval_s,
                               max_sag_fraction=max_sag_fraction)   # tracks.dump: every bed
            _mpirun(deck, n_proc, ["-in", "in.tumbler"], deck / "log.txt")
        while not _liggghts_totals(deck)["finished"]:
            part = len(_part_logs(deck)) + 1
            restart = _newest_restart(deck)
            print(f"LIGGGHTS: continuing from {restart.name} as part {part}", flush=True)
            _mpirun(deck, n_proc, ["-in", "in.continue", "-var", "restart", restart.name,
                                   "-var", "part", str(part)], deck / f"log.part{part}.txt")
    meta = load_metadata(deck / "case.toml", producer=PRODUCER)
    import_dumps(_track_dumps(deck), track, meta, timestep_s=scene.dt_s, progress=False)
    return track, time.perf_counter() - t0


def _liggghts_totals(deck: Path) -> dict:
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
    for log_path in _part_logs(deck):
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


def _block_mean_sem(t, values, block_s=BLOCK_S):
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
    a, a_sem = _block_mean_sem(t[late], angle[late])
    h, h_sem = _block_mean_sem(t[late], thick[late])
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
    from compare import CirculationOptions, load_circulations, two_sample

    data = load_circulations(paths, CirculationOptions(use_recorded_velocity=False))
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
    any continuation; :func:`_liggghts_totals`).
    """
    from sim.output import read_results

    res = read_results(ours)
    n_bed = res["n_bed"] + res["n_tracers"]
    steps = (res["settle"]["duration_s"] + scene.time.duration_s) / res["dt_s"]
    peer = _liggghts_totals(out / "liggghts")
    peer_steps, peer_s = peer["steps"], peer["seconds"]
    partial = not peer["finished"]
    ours_s = float(res["wall_s"])
    return {"tumblerlab_s": ours_s, "tumblerlab_threads": res.get("threads"),
            "liggghts_s": peer_s, "liggghts_procs": peer["procs"],
            "liggghts_stopped_early": partial, "liggghts_steps": peer_steps,
            "tumblerlab_M_steps_s": n_bed * steps / ours_s / 1e6 if steps else math.nan,
            "liggghts_M_steps_s": n_bed * peer_steps / peer_s / 1e6 if peer_s else math.nan}


def _last_time(track_path) -> float:
    """The latest time any track of the file reached [s] (how far the run got)."""
    from tumblerlab.trackfile import time_spans

    return max(last for _, last, n in time_spans(track_path).values() if n)


#: Fewest circulations per engine for a verdict on their statistics.
MIN_CIRCULATIONS = 30


def _series_rms_difference(a: dict, b: dict) -> float:
    """RMS difference [deg] of two angle time series at their common sample times."""
    ta, tb = np.round(a["t_s"], 9), np.round(b["t_s"], 9)
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    d = np.asarray(a["angle_deg"])[ia] - np.asarray(b["angle_deg"])[ib]
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d ** 2))) if d.size else math.nan


def _verdict(diff, low, high, tolerance):
    if not math.isfinite(diff):
        return "no data"
    if abs(diff) <= tolerance:
        return "agrees"
    if math.isfinite(low) and low <= 0.0 <= high:
        return "within statistics"
    return "differs"


def _parse_yardsticks(items, walls, ap) -> dict:
    """``WALL=RUN.h5`` items as ``{wall: Path}``; a malformed item is a usage error."""
    out = {}
    for item in items:
        wall, sep, path = item.partition("=")
        if not sep or wall not in walls or not path:
            ap.error(f"--yardstick {item!r}: expected WALL=RUN.h5 with WALL one of "
                     f"{', '.join(walls)}")
        if not Path(path).is_file():
            ap.error(f"--yardstick {item!r}: {path} is not a file")
        out[wall] = Path(path)
    return out


def yardstick(ours, other, radius_m, omega, d_bed, t_max, ours_surface=None) -> dict:
    """The statistics of the engine comparison between two tumblerlab runs of one scene
    from two initial beds, over the same window: how far two realisations differ.

    The engines start from the same bed, but a chaotic granular flow forgets its initial
    state within the first avalanche, so over a short window the engines differ like two
    realisations; the bootstrap intervals, which treat circulations as independent, do
    not show that scatter, and this does. ``ours_surface``: the first run's
    :func:`surface_and_layer`, if already measured.
    """
    reached_s = _last_time(other)
    if reached_s < t_max - 1e-6:
        raise SystemExit(f"crossval: yardstick {other} reaches {reached_s:.2f} s of "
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
                f"{_verdict(d, d - half, d + half, ANGLE_TOLERANCE_DEG)} |")
    d = a["layer_m"] - b["layer_m"]
    half = 1.96 * math.hypot(a["layer_sem_m"], b["layer_sem_m"])
    rows.append(f"| {wall} | flowing layer at the equator [mm] | {1e3 * a['layer_m']:.1f} +- "
                f"{1e3 * a['layer_sem_m']:.1f} | {1e3 * b['layer_m']:.1f} +- "
                f"{1e3 * b['layer_sem_m']:.1f} | {1e3 * d:+.1f} ({1e3 * (d - half):+.1f}, "
                f"{1e3 * (d + half):+.1f}) | 3 % | "
                f"{_verdict(d, d - half, d + half, RELATIVE_TOLERANCE * b['layer_m'])} |")
    rms = _series_rms_difference(a["angle_series"], b["angle_series"])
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
                    + (f"{_verdict(c['difference'], c['ci_low'], c['ci_high'], tol)} |"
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--out", default="bench/out/crossval")
    ap.add_argument("--wall", nargs="+", default=["smooth", "rough"])
    ap.add_argument("--bed-diameter-m", type=float, default=0.004)
    ap.add_argument("--radius-m", type=float, default=0.07,
                    help="tumbler radius [m] (0.07: the standard scene; smaller for a pilot)")
    ap.add_argument("--settle-s", type=float, default=0.5)
    ap.add_argument("--duration-s", type=float, default=4.0)
    ap.add_argument("--np", type=int, default=2, dest="n_proc")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--import-partial", action="store_true",
                    help="a LIGGGHTS run was stopped early: import its dump so far and "
                         "compare both engines over the time both reached")
    ap.add_argument("--yardstick", nargs="+", default=[], metavar="WALL=RUN.h5",
                    help="a second tumblerlab run of the wall's scene from another initial "
                         "bed (another seed): the same statistics between the two beds "
                         "measure how far two realisations differ over the same window")
    args = ap.parse_args()
    yardsticks = _parse_yardsticks(args.yardstick, args.wall, ap)
    if shutil.which("liggghts") is None:
        raise SystemExit("crossval: LIGGGHTS is not installed (apt-get install liggghts)")
    from sim.scene import parse_scene

    out_root = Path(args.out)
    results = {}
    for wall in args.wall:
        out = out_root / wall
        out.mkdir(parents=True, exist_ok=True)
        text = scene_text(wall, args.bed_diameter_m, args.settle_s, args.duration_s,
                          args.radius_m)
        (out / "scene.toml").write_text(text)
        scene = parse_scene(text, str(out / "scene.toml"))
        ours, _ = run_tumblerlab(scene, out, args.threads)
        peer, _ = run_liggghts(scene, out, args.n_proc, args.import_partial)
        R, om, d = scene.tumbler.radius_m, scene.tumbler.omega_rad_s, scene.bed.diameter_m
        t_max = min(_last_time(ours), _last_time(peer))   # the window both engines ran
        results[wall] = {"wall_s": engine_wall_times(out, ours, scene),
                         "rotation_compared_s": t_max,
                         "tumblerlab": surface_and_layer(ours, R, om, d, t_max),
                         "liggghts": surface_and_layer(peer, R, om, d, t_max),
                         "circulations": circulation_stats([ours, peer], t_max),
                         "wall_rotation": [wall_rotation(p, R, om, d, t_max)
                                           for p in (ours, peer)]}
        if wall in yardsticks:
            results[wall]["yardstick"] = yardstick(ours, yardsticks[wall], R, om, d, t_max,
                                                   results[wall]["tumblerlab"])
    lines = ["| wall | quantity | tumblerlab | LIGGGHTS | difference (95 % CI) | tolerance "
             "| verdict |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for wall, r in results.items():
        lines += table_rows(wall, r)
    table = "\n".join(lines)
    print(table)
    name = "crossval" if len(args.wall) > 1 else f"crossval_{args.wall[0]}"
    (out_root / f"{name}.md").write_text(table + "\n")
    (out_root / f"{name}.json").write_text(json.dumps(results, indent=1, default=float) + "\n")
    angle_figure(results, out_root / f"{name}_angle.png")


if __name__ == "__main__":
    main()
