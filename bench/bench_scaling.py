"""Cost of the DEM engine against bed size: particle-steps per second and peak memory.

Beds of about 8k, 20k, 62k and 250k particles (bed diameters 4, 2.9, 2 and 1.26 mm, 0.95-1.05
d, in the 14 cm sphere at 30 % fill: ``sim.fill.bed_particle_count``), smooth wall and a
rough wall of particles of the bed's size, and the 0.25 mm rough wall (about 1.1 million wall
particles) around the 2 mm bed; the paper's law (t_c = 1e-4 s, e = 0.87, mu = 0.7) at
dt = t_c / 50, 15 rpm, 1 and 2 threads.

How each bed is made (the same in units of d at every size): the bed particles on a jittered
FCC lattice (nearest neighbours 1.02 d_max apart) filling the sphere from the bottom
(``bench_tumbler.dense_bed``), settled in the resting smooth sphere with a soft damped law
(e = 0.3, mu = 0.3; t_c = 1e-3 s, times d / 4 mm for beds below 4 mm so that overlaps stay
a like share of d in a deeper bed, for 60.6 ms, then 4e-4 s for 4.0 ms and 2e-4 s for
2.0 ms, each at dt = t_c / 50; the same times at every size: the collapse is a share of the
bed's height): the lattice falls onto the wall and
collapses into contact under gravity; it is *nearly* settled, and the contacts
and listed pairs per particle printed beside each rate show that the state is alike at every
size. Each measurement then runs in its own child process (its max RSS is the peak memory):
the bed with the paper's law and the turning wall, ``--warmup`` steps (compilation, the
soft-to-stiff transient), then ``--repeats`` timed runs of ``steps = clip(budget / N, 300,
3000)`` steps (1-thread cases first, beds made when first needed); medians are reported, per wall-clock second and per CPU-second (the fairer
figure on a shared machine), with the profile's split into neighbour search, forces (of
which the pair pass) and integration, in ns per bed particle-step, and rebuilds per 1000
steps. A baseline child (a 500-particle engine) gives the memory every process pays.

Usage::

    python bench/bench_scaling.py -o bench/out/scaling            # everything
    python bench/bench_scaling.py --diameters-mm 4 2 --walls smooth --threads 1
    python bench/bench_scaling.py --no-fine-wall --repeats 2

Writes OUT/results.json (every number, the load average before and after each child) and
OUT/scaling.md (the table), and prints the table. Run again with the same OUT, an interrupted
call goes on: finished cases and beds (OUT/bed_*.npz) are reused.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")   # as bench_tumbler.py
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

DIAMETERS_MM = (4.0, 2.9, 2.0, 1.26)
FINE_WALL_D_M = 0.25e-3
FINE_WALL_BED_D_M = 2e-3
#: (t_c [s], duration in units of sqrt(D / g), D = 4 mm), the same at every bed size: the
#: lattice collapses by a share of the bed's height (a fixed time, not one in units of the
#: bed's own d) under the soft law, then the law is stiffened towards the paper's.
SETTLE_STAGES = ((1e-3, 3.0), (4e-4, 0.2), (2e-4, 0.1))
SETTLE_TIME_UNIT_S = math.sqrt(4e-3 / 9.81)


def scene_of(d_m: float, wall: str, wall_d_m: float | None = None):
    """The standard scene with beds of ``d_m`` and a smooth wall or a rough wall of
    particles of ``wall_d_m`` (default: the bed's size)."""
    from bench_tumbler import scene_for

    scene = scene_for(wall, d=d_m)
    if wall == "rough":
        scene.wall.particle_diameter_m = wall_d_m or d_m
    return scene


def make_bed(d_m: float, path: Path, threads: int) -> dict:
    """A nearly settled bed of ``d_m`` beads (module docstring) saved to ``path``."""
    from bench_tumbler import dense_bed
    from sim.contact import ContactLaw
    from sim.engine import Engine
    from sim.walls import SphereWall

    scene = scene_of(d_m, "smooth")
    p, r, _ = dense_bed(scene, np.random.default_rng(scene.seed))
    rho = np.full(len(r), scene.bed.density_kg_m3)
    v, w = np.zeros_like(p), np.zeros_like(p)
    t0 = time.perf_counter()
    steps = 0
    for k, (t_c, scale) in enumerate(SETTLE_STAGES):
        if k == 0:   # softest stage: overlaps grow with the bed's depth in diameters
            t_c *= min(1.0, d_m / 4e-3)
        law = ContactLaw(t_c_s=t_c, restitution=0.3, mu_particle=0.3, mu_wall=0.3)
        eng = Engine(p, v, r, rho, law, t_c / 50, walls=[SphereWall(scene.tumbler.radius_m)],
                     angular_velocities_rad_s=w, threads=threads)
        n = int(round(scale * SETTLE_TIME_UNIT_S / (t_c / 50)))
        eng.run(n)
        steps += n
        p, v, w = eng.positions_m, eng.velocities_m_s, eng.angular_velocities_rad_s
    np.savez(path, pos=p, vel=v, radii=r, spin=w)
    return {"n_bed": len(r), "settle_steps": steps, "settle_wall_s": time.perf_counter() - t0,
            "rms_speed_m_s": float(np.sqrt(np.mean(np.sum(v ** 2, axis=1)))),
            "contacts_per_particle": eng.n_contacts() / len(r),
            "max_overlap_ratio": float(eng.max_overlap_ratio())}


def steps_for(n: int, budget: float) -> int:
    """Timed steps per repeat: ``budget`` particle-steps, clipped to 300-3000 steps."""
    return int(min(3000, max(300, round(budget / n))))


def time_engine(bed_path: Path, d_m: float, wall: str, wall_d_m, threads: int, warmup: int,
                budget: float, repeats: int) -> dict:
    """Rates and the profile's split of one bed, wall and thread count (module docstring)."""
    from sim.build import engine_api, make_contact_law, make_walls, wall_centres

    scene = scene_of(d_m, wall, wall_d_m)
    api = engine_api()
    with np.load(bed_path) as f:
        p, v, r, w = f["pos"], f["vel"], f["radii"], f["spin"]
    t0 = time.perf_counter()
    centres = wall_centres(scene)
    walls = make_walls(scene, scene.tumbler.omega_rad_s, api, centres)
    eng = api.Engine(p, v, r, np.full(len(r), scene.bed.density_kg_m3),
                     make_contact_law(scene, api), scene.dt_s,
                     gravity_m_s2=(0, 0, -scene.tumbler.gravity_m_s2), walls=walls,
                     angular_velocities_rad_s=w, threads=threads, profile=True)
    build_s = time.perf_counter() - t0
    eng.run(warmup)
    n, steps = len(r), steps_for(len(r), budget)
    runs = []
    for _ in range(repeats):
        before, rebuilds = dict(eng.timings_s), eng.n_rebuilds
        t0, c0 = time.perf_counter(), time.process_time()
        eng.run(steps)
        wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        split = {k: eng.timings_s[k] - before[k] for k in
                 ("neighbour_search", "forces", "pair_forces", "integration")}
        runs.append({"wall_s": wall_s, "cpu_s": cpu_s, "rebuilds": eng.n_rebuilds - rebuilds,
                     "split_s": split})
    k = int(np.argsort([x["wall_s"] for x in runs])[len(runs) // 2])
    med = runs[k]
    per = 1e9 / (n * steps)
    return {"n_bed": n, "n_wall": 0 if centres is None else len(centres), "threads": threads,
            "steps": steps, "build_s": build_s,
            "M_steps_s": n * steps / med["wall_s"] / 1e6,
            "M_steps_s_runs": [n * steps / x["wall_s"] / 1e6 for x in runs],
            "M_steps_per_cpu_s": n * steps / statistics.median(x["cpu_s"] for x in runs) / 1e6,
            "ns_per_step": {key: per * s for key, s in med["split_s"].items()},
            "rebuilds_per_1000": 1000 * med["rebuilds"] / steps,
            "pairs_per_particle": eng._pair_j.shape[0] / n,
            "contacts_per_particle": eng.n_contacts() / n,
            "max_overlap_ratio": float(eng.max_overlap_ratio())}


def baseline() -> dict:
    """A 500-particle engine: the memory every measuring process pays."""
    from sim.contact import ContactLaw
    from sim.engine import Engine
    from sim.walls import SphereWall

    g = np.arange(8) * 1.5e-3   # 512 beads 1.5 mm apart, none touching
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)[:500]
    eng = Engine(p, np.zeros_like(p), np.full(500, 5e-4), np.full(500, 1308.0),
                 ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=0.7, mu_wall=0.7), 2e-6,
                 walls=[SphereWall(0.07)], threads=1)
    eng.run(10)
    return {}


def worker(args) -> None:
    """Child process: one job (``--job``), its JSON result and max RSS on the last line."""
    job = json.loads(args.job)
    if job["kind"] == "bed":
        out = make_bed(job["d_m"], Path(job["path"]), job["threads"])
    elif job["kind"] == "time":
        out = time_engine(Path(job["path"]), job["d_m"], job["wall"], job.get("wall_d_m"),
                          job["threads"], args.warmup, args.budget, args.repeats)
    else:
        out = baseline()
    out["max_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("RESULT " + json.dumps(out), flush=True)


def child(job: dict, args) -> dict:
    """Run ``job`` in a child process; its result with the load average around it."""
    cmd = [sys.executable, __file__, "--job", json.dumps(job), "--warmup", str(args.warmup),
           "--budget", str(args.budget), "--repeats", str(args.repeats)]
    env = dict(os.environ, NUMBA_NUM_THREADS=str(job.get("threads", 1)))
    load0 = os.getloadavg()[0]
    got = subprocess.run(cmd, capture_output=True, text=True, env=env)
    line = next((x for x in got.stdout.splitlines()[::-1] if x.startswith("RESULT ")), None)
    if line is None:
        raise SystemExit(f"bench_scaling: job {job} failed:\n{got.stdout[-2000:]}\n"
                         f"{got.stderr[-3000:]}")
    return dict(json.loads(line[7:]), load_before=load0, load_after=os.getloadavg()[0])


def table(results: dict) -> str:
    """The Markdown table of every timed case. The cost per particle-step is taken per
    CPU-second (wall-clock rates on a shared machine measure the load), relative to the
    first bed of the same wall and thread count; the split is in % of the timed wall time."""
    base = results["baseline"]["max_rss_mib"]
    lines = ["| wall | d [mm] | bed | wall particles | threads | M bed particle-steps/s, wall "
             "clock (runs) | M per CPU-s | CPU ns per particle-step | cost vs first bed | "
             "neighbour / forces (pair pass) / integration [% of wall] | rebuilds / 1000 "
             "steps | pairs, contacts per particle | peak RSS [MiB] (above baseline; B per "
             "particle) | load |", "|" + " --- |" * 14]
    first = {}
    for c in results["cases"]:
        ns_cpu = 1e3 / c["M_steps_per_cpu_s"]
        first.setdefault((c["wall_label"], c["threads"]), ns_cpu)
        split = c["ns_per_step"]
        total = 1e3 / c["M_steps_s"]
        pct = {k: 100 * v / total for k, v in split.items()}
        extra = c["max_rss_mib"] - base
        per_particle = extra * 2 ** 20 / (c["n_bed"] + c["n_wall"])
        runs = ", ".join(f"{x:.2f}" for x in c["M_steps_s_runs"])
        lines.append(
            f"| {c['wall_label']} | {c['d_mm']:g} | {c['n_bed']:,} | {c['n_wall']:,} | "
            f"{c['threads']} | {c['M_steps_s']:.2f} ({runs}) | {c['M_steps_per_cpu_s']:.2f} | "
            f"{ns_cpu:.0f} | {ns_cpu / first[(c['wall_label'], c['threads'])]:.2f} | "
            f"{pct['neighbour_search']:.1f} / {pct['forces']:.0f} ({pct['pair_forces']:.0f}) / "
            f"{pct['integration']:.0f} | {c['rebuilds_per_1000']:.1f} | "
            f"{c['pairs_per_particle']:.1f}, {c['contacts_per_particle']:.2f} | "
            f"{c['max_rss_mib']:.0f} (+{extra:.0f}; {per_particle:.0f}) | "
            f"{c['load_before']:.1f}-{c['load_after']:.1f} |")
    return "\n".join(lines)


def table_from(path) -> str:
    """:func:`table` of a results file (``--table-only``)."""
    return table(json.loads(Path(path).read_text()))


def plan_cases(args) -> list:
    """``(d [mm], wall, wall particle d [m] or None)`` in order; the 0.25 mm wall right after
    the 2 mm bed's own walls (it runs on that bed)."""
    plan = []
    for d in args.diameters_mm:
        plan += [(d, wall, None) for wall in args.walls]
        if not args.no_fine_wall and math.isclose(d, 1e3 * FINE_WALL_BED_D_M):
            plan.append((d, "rough", FINE_WALL_D_M))
    return plan


def previous_results(path: Path) -> dict | None:
    """The results of an earlier, interrupted call in the same folder (its finished cases
    and beds are reused), or None."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default=str(HERE / "out" / "scaling"))
    ap.add_argument("--diameters-mm", type=float, nargs="+", default=list(DIAMETERS_MM))
    ap.add_argument("--walls", nargs="+", default=["smooth", "rough"],
                    choices=["smooth", "rough"])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--budget", type=float, default=1e7,
                    help="particle-steps per timed run (steps clipped to 300-3000)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-fine-wall", action="store_true",
                    help="leave out the 0.25 mm rough wall around the 2 mm bed")
    ap.add_argument("--table-only", action="store_true",
                    help="print the table of OUT/results.json (what has been measured)")
    ap.add_argument("--job", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.table_only:
        print(table_from(Path(args.out) / "results.json"))
        return 0
    if args.job:
        worker(args)
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = previous_results(out / "results.json") or {
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "cpu": _cpu_name(),
        "cores": os.cpu_count(), "args": vars(args), "beds": {}, "cases": [],
        "baseline": child({"kind": "baseline"}, args)}
    done = {(c["d_mm"], c["wall_label"], c["threads"]) for c in results["cases"]}
    for threads, (d_mm, wall, wall_d) in ((t, case) for t in args.threads
                                          for case in plan_cases(args)):
        bed = out / f"bed_{d_mm:g}mm.npz"
        label = "smooth" if wall == "smooth" else \
            f"rough {1e3 * wall_d:g} mm" if wall_d else "rough (d)"
        if (d_mm, label, threads) in done:
            continue
        if f"{d_mm:g}" not in results["beds"] or not bed.exists():
            results["beds"][f"{d_mm:g}"] = child({"kind": "bed", "d_m": 1e-3 * d_mm,
                                                   "path": str(bed),
                                                   "threads": max(args.threads)}, args)
            print("bed", d_mm, results["beds"][f"{d_mm:g}"], flush=True)
        c = child({"kind": "time", "d_m": 1e-3 * d_mm, "wall": wall, "wall_d_m": wall_d,
                   "path": str(bed), "threads": threads}, args)
        c.update(d_mm=d_mm, wall_label=label)
        results["cases"].append(c)
        print(label, d_mm, threads, f"{c['M_steps_s']:.2f} M/s", flush=True)
        (out / "results.json").write_text(json.dumps(results, indent=1))
    text = table(results)
    (out / "scaling.md").write_text(text + "\n")
    print(text)
    return 0


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    sys.exit(main())
