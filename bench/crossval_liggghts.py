"""Cross-validate tumblerlab against LIGGGHTS on the same tumbler scene.

    python bench/crossval_liggghts.py -o bench/out/crossval [--wall smooth rough]
        [--bed-diameter-m 0.004] [--radius-m 0.07] [--settle-s 0.5] [--duration-s 3.0]
        [--np 2] [--threads 2]

For each wall, one scene (the paper's law, 14 cm sphere, 30 % fill, 15 rpm; a rough wall of
particles of the bed's size) is written once; tumblerlab runs it (``sim.tumbler.run_scene``)
and LIGGGHTS runs the deck that ``sim.peers.export`` writes for it, from the *same* random
initial bed, settling for the same time (tumblerlab's early settling stop is switched off)
and rotating for the same simulated time. Every bed particle is dumped at 20 Hz by both and
LIGGGHTS' dump is imported with ``sim.peers.dump`` into a track file. Both are then analysed
by the same code:

- free-surface angle (plane fit of the top particles, ``sim.observables.surface_angle_fit``)
  over the second half of the rotation, mean and standard error over snapshots;
- flowing-layer thickness at the equator: in the slab |x| < d, |y| < 2 d, the depth below
  the highest particle of the deepest particle moving faster than 0.3 omega R relative to
  the solid body;
- mean circulation period, drift and displacement of the complete circulations
  (``compare.load_circulations``), with the difference tumblerlab - LIGGGHTS, its 95 %
  bootstrap interval and a Welch test (``compare.two_sample``).

It prints a Markdown table and writes it with the raw numbers to OUT/crossval.md and
OUT/crossval.json. Both engines are resumable only as whole runs (a finished run's outputs
are reused when present: delete OUT/<wall>/ to rerun).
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


def run_tumblerlab(scene, out: Path, threads):
    from sim.tumbler import run_scene

    path = out / "tumblerlab.h5"
    if path.exists() and not Path(str(path) + ".checkpoint").exists():
        return path, None
    t0 = time.perf_counter()
    run_scene(scene, path, threads=threads, resume=path.exists(), progress=True)
    return path, time.perf_counter() - t0


def run_liggghts(scene, out: Path, n_proc: int):
    from sim.peers.dump import import_dumps
    from sim.peers.export import export_to_liggghts
    from sim.peers.metadata import load_metadata

    deck = out / "liggghts"
    track = out / "liggghts.h5"
    if track.exists():
        return track, None
    record = export_to_liggghts(scene, deck)
    # every mobile particle at the bed-track rate
    text = (deck / "in.tumbler").read_text()
    every = max(1, int(round(scene.output.bed_track_interval_s / scene.dt_s)))
    dump = (f"dump dall mobile custom {every} all.dump id type x y z vx vy vz radius\n"
            f'dump_modify dall format "%d %d' + " %.12g" * 7 + '"\n')
    text = text.replace(f"run {record['n_steps']}\n", dump + f"run {record['n_steps']}\n")
    (deck / "in.tumbler").write_text(text)
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    t0 = time.perf_counter()
    with open(deck / "log.txt", "w") as log:
        subprocess.run(["mpirun", "--bind-to", "none", "-np", str(n_proc), "liggghts", "-in",
                        "in.tumbler"], cwd=deck, env=env, stdout=log, stderr=subprocess.STDOUT,
                       check=True)
    wall_s = time.perf_counter() - t0
    meta = load_metadata(deck / "case.toml", producer="LIGGGHTS-PUBLIC 3.8 (Debian)")
    import_dumps([deck / "all.dump"], track, meta, timestep_s=scene.dt_s, progress=False)
    return track, wall_s


def snapshots(track_path, stride=1):
    """Positions (T, N, 3) and velocities of all tracks sampled at common times."""
    from tumblerlab.trackfile import iter_tracks

    pos, vel, t = [], [], None
    for tr in iter_tracks(track_path):
        if t is None:
            t = tr.data["t"].to_numpy()
        n = min(len(t), len(tr.data))
        pos.append(tr.data[["x", "y", "z"]].to_numpy()[:n])
        vel.append(tr.data[["vx", "vy", "vz"]].to_numpy()[:n])
    n = min(len(p) for p in pos)
    P = np.stack([p[:n] for p in pos], axis=1)[::stride]
    V = np.stack([v[:n] for v in vel], axis=1)[::stride]
    return t[:n][::stride], P, V


def surface_and_layer(track_path, radius_m, omega, d_bed):
    from sim.observables import surface_angle_fit
    from tumblerlab.frame import solid_body_velocity

    t, P, V = snapshots(track_path)
    late = t >= t[-1] / 2
    radii = np.full(P.shape[1], d_bed / 2)
    angles, thick = [], []
    for p, v in zip(P[late], V[late]):
        angles.append(surface_angle_fit(p, radii, radius_m))
        slab = (np.abs(p[:, 0]) < d_bed) & (np.abs(p[:, 1]) < 2 * d_bed)
        if slab.sum() < 5:
            continue
        dv = np.linalg.norm(v[slab] - solid_body_velocity(p[slab], omega), axis=1)
        z = p[slab, 2]
        moving = dv > 0.3 * omega * radius_m
        if moving.any():
            thick.append(z.max() - z[moving].min())
    a, h = np.degrees(np.array(angles, float)), np.array(thick, float)
    return {"angle_deg": float(np.nanmean(a)),
            "angle_sem_deg": float(np.nanstd(a) / math.sqrt(max(1, np.isfinite(a).sum()))),
            "layer_m": float(np.mean(h)) if h.size else math.nan,
            "layer_sem_m": float(np.std(h) / math.sqrt(max(1, h.size))) if h.size else math.nan}


def circulation_stats(paths):
    from compare import CirculationOptions, load_circulations, two_sample

    data = load_circulations(paths, CirculationOptions(use_recorded_velocity=False))
    by_file = {str(p): g for p, g in data.complete.groupby("file")}
    a, b = (by_file.get(str(p)) for p in paths)
    out = {}
    for q in ("period_s", "drift_m", "displacement_m"):
        va = a[q].to_numpy() if a is not None else np.array([])
        vb = b[q].to_numpy() if b is not None else np.array([])
        res = two_sample(va, vb, rng=0) if va.size > 1 and vb.size > 1 else {}
        out[q] = {"tumblerlab": float(np.mean(va)) if va.size else math.nan,
                  "liggghts": float(np.mean(vb)) if vb.size else math.nan,
                  "n": [int(va.size), int(vb.size)], **{k: res[k] for k in res
                                                        if isinstance(res[k], (int, float))}}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--out", default="bench/out/crossval")
    ap.add_argument("--wall", nargs="+", default=["smooth", "rough"])
    ap.add_argument("--bed-diameter-m", type=float, default=0.004)
    ap.add_argument("--radius-m", type=float, default=0.07,
                    help="tumbler radius [m] (0.07: the standard scene; smaller for a pilot)")
    ap.add_argument("--settle-s", type=float, default=0.5)
    ap.add_argument("--duration-s", type=float, default=3.0)
    ap.add_argument("--np", type=int, default=2, dest="n_proc")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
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
        ours, ours_s = run_tumblerlab(scene, out, args.threads)
        peer, peer_s = run_liggghts(scene, out, args.n_proc)
        R, om, d = scene.tumbler.radius_m, scene.tumbler.omega_rad_s, scene.bed.diameter_m
        results[wall] = {"wall_s": {"tumblerlab": ours_s, "liggghts": peer_s},
                         "tumblerlab": surface_and_layer(ours, R, om, d),
                         "liggghts": surface_and_layer(peer, R, om, d),
                         "circulations": circulation_stats([ours, peer])}
    lines = ["| wall | quantity | tumblerlab | LIGGGHTS | difference (95 % CI) |",
             "| --- | --- | --- | --- | --- |"]
    for wall, r in results.items():
        a, b = r["tumblerlab"], r["liggghts"]
        lines.append(f"| {wall} | free-surface angle [deg] | {a['angle_deg']:.2f} +- "
                     f"{a['angle_sem_deg']:.2f} | {b['angle_deg']:.2f} +- {b['angle_sem_deg']:.2f}"
                     f" | {a['angle_deg'] - b['angle_deg']:+.2f} |")
        lines.append(f"| {wall} | flowing layer at the equator [mm] | {1e3 * a['layer_m']:.1f} "
                     f"+- {1e3 * a['layer_sem_m']:.1f} | {1e3 * b['layer_m']:.1f} +- "
                     f"{1e3 * b['layer_sem_m']:.1f} | {1e3 * (a['layer_m'] - b['layer_m']):+.1f} |")
        for q, c in r["circulations"].items():
            scale = 1e3 if q.endswith("_m") else 1.0
            ci = (f" ({scale * c['ci_low']:+.3g}, {scale * c['ci_high']:+.3g})"
                  if "ci_low" in c else "")
            lines.append(f"| {wall} | {q} {'[mm]' if scale != 1 else '[s]'} (n = "
                         f"{c['n'][0]}, {c['n'][1]}) | {scale * c['tumblerlab']:.3g} | "
                         f"{scale * c['liggghts']:.3g} | "
                         f"{scale * (c['tumblerlab'] - c['liggghts']):+.3g}{ci} |")
    table = "\n".join(lines)
    print(table)
    (out_root / "crossval.md").write_text(table + "\n")
    (out_root / "crossval.json").write_text(json.dumps(results, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
