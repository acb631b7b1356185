"""Benchmark of the tumbler scene: tumblerlab's engine against LAMMPS and LIGGGHTS.

The standard scene: 4 mm bed (diameters 0.95-1.05 d, about 7,700 particles) in the 0.14 m
sphere, 30 % full, 15 rpm, the paper's contact law (t_c = 1e-4 s, dt = t_c / 50), smooth
wall and 4 mm rough wall. Every engine starts from the same settled bed (settled once by
tumblerlab's engine and saved), turns for ``--warmup`` steps, and is then timed for
``--steps`` steps. Throughput counts bed particles only: particle-steps per second.

Also: the full-size paper case (2 mm, about 62,000 bed particles, smooth wall), in wall
seconds per simulated second, and the peak memory (max RSS) of a process that builds and
runs it, and of one that builds the 0.25 mm rough wall (1.1 million wall particles).

Usage::

    python bench/bench_tumbler.py                     # everything, results in bench/out/
    python bench/bench_tumbler.py --skip-peers        # tumblerlab only
    python bench/bench_tumbler.py --only full-size
    python bench/bench_tumbler.py --bed bed8k.npz --only standard --no-liggghts
        # a bed settled before (bench_engine.py --save-bed), LAMMPS as the only peer

Each rate also comes per CPU-second (tumblerlab: ``time.process_time``; LAMMPS: its loop
rate over the "% CPU use" its log reports, times the ranks), the fairer figure on a shared
machine.

Peers: ``apt-get install -y lammps liggghts`` (Debian); run as root with
OMPI_ALLOW_RUN_AS_ROOT(_CONFIRM)=1 and ``--bind-to none`` (see the deck
``bench/lammps_tumbler.in``; LIGGGHTS decks come from ``sim.peers.liggghts``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

# Numba's thread pool waits passively between parallel regions: on a shared, oversubscribed
# machine the default active wait made 2 threads 5-30x slower than 1 (measured here).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from sim.scene import parse_scene  # noqa: E402

STANDARD = """
seed = 11
title = "benchmark standard scene"
[tumbler]
radius_m = 0.07
fill_fraction = 0.3
rpm = 15.0
[bed]
diameter_m = {d}
[wall]
kind = "{wall}"
particle_diameter_m = {dw}
"""


def scene_for(wall, d=4e-3):
    dw = 4e-3 if wall == "rough" else 0.0
    return parse_scene(STANDARD.format(d=d, wall=wall, dw=dw), f"bench-{wall}")


def dense_bed(scene, rng):
    """Bed particles on a jittered FCC lattice below the fill level (settles in ~0.1 s)."""
    from sim.fill import bed_particle_count, draw_diameters
    from tumblerlab.sphere import fill_level_z

    b, t = scene.bed, scene.tumbler
    n = bed_particle_count(t.radius_m, t.fill_fraction, b.diameter_m, b.diameter_spread,
                           b.packing_fraction)
    d = draw_diameters(n, b.diameter_m, b.diameter_spread, rng)
    a = 1.02 * d.max() * math.sqrt(2)  # FCC cube edge: nearest neighbours 1.02 d_max apart
    R = t.radius_m
    g = np.arange(-R, R, a)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * a
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    p = (np.column_stack([x.ravel(), y.ravel(), z.ravel()])[:, None, :] + base).reshape(-1, 3)
    p = p[np.linalg.norm(p, axis=1) < R - d.max()]
    p = p[np.argsort(p[:, 2], kind="stable")][:n]
    if len(p) < n:
        raise SystemExit("dense_bed: lattice too small")
    level = fill_level_z(t.fill_fraction, R)
    return p, d / 2, level


def settle(scene, settle_s, threads):
    from sim.tumbler import engine_api, make_contact_law, make_walls

    api = engine_api()
    rng = np.random.default_rng(scene.seed)
    p, r, _ = dense_bed(scene, rng)
    rho = np.full(len(r), scene.bed.density_kg_m3)
    eng = api.Engine(p, np.zeros_like(p), r, rho, make_contact_law(scene, api), scene.dt_s,
                     gravity_m_s2=(0, 0, -scene.tumbler.gravity_m_s2),
                     walls=make_walls(scene, 0.0, api), threads=threads)
    t0 = time.perf_counter()
    eng.run(int(round(settle_s / scene.dt_s)))
    wall = time.perf_counter() - t0
    v = eng.velocities_m_s
    return {"positions_m": eng.positions_m, "velocities_m_s": v, "radii_m": eng.radii_m,
            "angular_velocities_rad_s": eng.angular_velocities_rad_s, "settle_wall_s": wall,
            "rms_speed_m_s": float(np.sqrt(np.mean(np.sum(v ** 2, axis=1))))}


def load_bed(path):
    """A settled bed from an .npz file (``pos``, ``vel``, ``radii`` as bench_engine.py
    --save-bed writes; ``spin`` optional) in the form :func:`settle` returns."""
    with np.load(path) as f:
        v = f["vel"]
        spin = f["spin"] if "spin" in f else np.zeros_like(v)
        return {"positions_m": f["pos"], "velocities_m_s": v, "radii_m": f["radii"],
                "angular_velocities_rad_s": spin, "settle_wall_s": 0.0,
                "rms_speed_m_s": float(np.sqrt(np.mean(np.sum(v ** 2, axis=1))))}


def time_tumblerlab(scene, bed, threads, warmup, steps, repeats):
    from sim.tumbler import engine_api, make_contact_law, make_walls

    api = engine_api()
    rho = np.full(len(bed["radii_m"]), scene.bed.density_kg_m3)
    eng = api.Engine(bed["positions_m"], bed["velocities_m_s"], bed["radii_m"], rho,
                     make_contact_law(scene, api), scene.dt_s,
                     gravity_m_s2=(0, 0, -scene.tumbler.gravity_m_s2),
                     walls=make_walls(scene, scene.tumbler.omega_rad_s, api),
                     angular_velocities_rad_s=bed["angular_velocities_rad_s"], threads=threads)
    eng.run(warmup)
    rates, cpu_rates = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        eng.run(steps)
        rates.append(len(rho) * steps / (time.perf_counter() - t0))
        cpu_rates.append(len(rho) * steps / (time.process_time() - c0))
    return {"median": statistics.median(rates), "all": rates,
            "per_cpu_second_median": statistics.median(cpu_rates),
            "max_overlap_ratio": float(eng.max_overlap_ratio()),
            "n_contacts": int(eng.n_contacts()), "timings_s": dict(eng.timings_s)}


# ---------------------------------------------------------------- peers

def _mpirun(np_, argv, cwd, timeout):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMP_NUM_THREADS="1")
    cmd = ["mpirun", "-np", str(np_), "--bind-to", "none", "--oversubscribe"] + argv
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=timeout)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
    return out.stdout


_LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
_CPU = re.compile(r"([0-9.]+)% CPU use with (\d+) MPI tasks")


def _cpu_fraction(log):
    """CPU use per task / 100 of the last run in a LAMMPS / LIGGGHTS log (1.0 if absent)."""
    found = _CPU.findall(log)
    return float(found[-1][0]) / 100 if found else 1.0


def _loop_times(log):
    return [(float(m.group(1)), int(m.group(3))) for m in _LOOP.finditer(log)]


def lammps_run(scene, bed, centres, work, np_, warmup, steps):
    work.mkdir(parents=True, exist_ok=True)
    p, r = bed["positions_m"], bed["radii_m"]
    rho = scene.bed.density_kg_m3
    rows = [(1, 2 * ri, rho, *pi) for pi, ri in zip(p, r)]
    if centres is not None:
        dw = scene.wall.particle_diameter_m
        rows += [(2, dw, rho * 1e6, *c) for c in centres]
    half = scene.tumbler.radius_m + 2 * max(scene.wall_particle_diameter_m, r.max() * 2) + 1e-3
    with open(work / "bed.data", "w") as fh:
        fh.write(f"tumblerlab bench\n\n{len(rows)} atoms\n2 atom types\n\n")
        for ax in "xyz":
            fh.write(f"{-half} {half} {ax}lo {ax}hi\n")
        fh.write("\nAtoms\n\n")
        for i, (t, dd, dens, x, y, z) in enumerate(rows):
            fh.write(f"{i + 1} {t} {dd:.9g} {dens:.9g} {x:.12g} {y:.12g} {z:.12g}\n")
        fh.write("\nVelocities\n\n")
        v, w = bed["velocities_m_s"], bed["angular_velocities_rad_s"]
        for i in range(len(rows)):
            if i < len(p):
                fh.write(f"{i + 1} {v[i, 0]:.12g} {v[i, 1]:.12g} {v[i, 2]:.12g} "
                         f"{w[i, 0]:.12g} {w[i, 1]:.12g} {w[i, 2]:.12g}\n")
            else:
                fh.write(f"{i + 1} 0 0 0 0 0 0\n")
    c = scene.contact
    m = rho * math.pi / 6 * float(np.mean((2 * r) ** 3))
    gamma = math.log(c.restitution) / c.collision_time_s
    kn = (m / 2) * ((math.pi / c.collision_time_s) ** 2 + gamma ** 2)
    deck = HERE / "lammps_tumbler.in"
    shutil.copy(deck, work / deck.name)
    var = {"data": "bed.data", "wall": scene.wall.kind, "R": scene.tumbler.radius_m,
           "omega": scene.tumbler.omega_rad_s, "kn": kn, "kt": c.ks_over_kn * kn,
           "gn": -2 * gamma, "mu": c.mu_particle, "muw": c.mu_wall, "dt": scene.dt_s,
           "g": scene.tumbler.gravity_m_s2, "skin": 0.25 * 2 * float(r.mean()),
           "nsteps": warmup}
    argv = ["lmp", "-in", deck.name, "-log", "log.lammps", "-screen", "none"]
    for k, val in var.items():
        argv += ["-var", k, str(val)]
    # one run of warmup steps then a timed run: a second 'run' via -var would need a new
    # deck, so run warmup + steps and difference the two loop times of two invocations
    _mpirun(np_, argv, work, 3600)
    t_warm = _loop_times((work / "log.lammps").read_text())[-1][0]
    argv[argv.index("nsteps") + 1] = str(warmup + steps)
    _mpirun(np_, argv, work, 3600)
    log = (work / "log.lammps").read_text()
    t_all = _loop_times(log)[-1][0]
    rate = len(p) * steps / max(t_all - t_warm, 1e-9)
    cpu = _cpu_fraction(log)
    # per CPU-second: the rate over the CPU share each rank got (LAMMPS' "% CPU use")
    return {"rate": rate, "loop_s": [t_warm, t_all], "cpu_fraction": cpu,
            "per_cpu_second": rate / (cpu * np_)}


def liggghts_run(scene, bed, centres, work, np_, warmup, steps):
    from sim.peers.liggghts import LiggghtsScene, _sag_fraction, write_liggghts_deck

    # a 5,120-facet icosphere (level 4, facets about one 4 mm bead), as in the peers' notes:
    # the default finer mesh makes the mesh wall several times slower
    sag = 1.01 * _sag_fraction(4) * scene.tumbler.radius_m / (2 * float(bed["radii_m"].min()))

    def deck(n_steps, where):
        c = scene.contact
        n = len(bed["radii_m"])
        ls = LiggghtsScene(
            tumbler_radius_m=scene.tumbler.radius_m, omega_rad_s=scene.tumbler.omega_rad_s,
            gravity_m_s2=scene.tumbler.gravity_m_s2, t_c_s=c.collision_time_s,
            restitution=c.restitution, mu_particle=c.mu_particle, mu_wall=c.mu_wall,
            ks_over_kn=c.ks_over_kn, dt_s=scene.dt_s, duration_s=n_steps * scene.dt_s,
            positions_m=bed["positions_m"], radii_m=bed["radii_m"],
            densities_kg_m3=np.full(n, scene.bed.density_kg_m3),
            is_tracer=np.zeros(n, bool), wall_kind=scene.wall.kind,
            wall_centres_m=centres,
            wall_radii_m=None if centres is None else np.full(len(centres),
                                                             scene.wall.particle_diameter_m / 2),
            tracer_dump_interval_s=1.0, label="bench", max_sag_fraction=sag)
        write_liggghts_deck(where, ls)

    times = []
    for n_steps, sub in ((warmup, "warm"), (warmup + steps, "all")):
        d = work / sub
        deck(n_steps, d)
        log = _mpirun(np_, ["liggghts", "-in", "in.tumbler"], d, 3600)
        times.append(_loop_times(log)[-1][0])
    return {"rate": len(bed["radii_m"]) * steps / max(times[1] - times[0], 1e-9),
            "loop_s": times}


# ---------------------------------------------------------------- full size / memory

def _worker(args):
    """Child process: one full-size measurement; prints JSON with max RSS."""
    from sim.tumbler import engine_api, make_contact_law, make_walls

    if args.worker == "full-size":
        scene = scene_for("smooth", d=2e-3)
        api = engine_api()
        rng = np.random.default_rng(1)
        p, r, _ = dense_bed(scene, rng)
        rho = np.full(len(r), scene.bed.density_kg_m3)
        eng = api.Engine(p, np.zeros_like(p), r, rho, make_contact_law(scene, api), scene.dt_s,
                         gravity_m_s2=(0, 0, -9.81), walls=make_walls(scene, 0.0, api),
                         threads=args.threads)
        eng.run(int(round(args.full_settle_s / scene.dt_s)))
        state = eng.get_state()
        eng = api.Engine.from_state(state, make_contact_law(scene, api),
                                    make_walls(scene, 0.0, api), threads=args.threads)
        t0 = time.perf_counter()
        eng.run(args.full_steps)
        wall = time.perf_counter() - t0
        out = {"n_bed": len(r), "threads": args.threads, "steps": args.full_steps,
               "wall_s_per_sim_s": wall / (args.full_steps * scene.dt_s),
               "particle_steps_per_s": len(r) * args.full_steps / wall,
               "n_contacts": int(eng.n_contacts())}
    else:  # rough-0.25mm: build the wall and one engine step with a small bed
        from sim.roughwall import rough_wall_centres

        t0 = time.perf_counter()
        c = rough_wall_centres(0.07, 0.25e-3)
        gen = time.perf_counter() - t0
        scene = scene_for("rough", d=2e-3)
        scene.wall.particle_diameter_m = 0.25e-3
        api = engine_api()
        rng = np.random.default_rng(1)
        p, r, _ = dense_bed(scene, rng)
        rho = np.full(len(r), scene.bed.density_kg_m3)
        t0 = time.perf_counter()
        eng = api.Engine(p, np.zeros_like(p), r, rho, make_contact_law(scene, api), scene.dt_s,
                         walls=make_walls(scene, scene.tumbler.omega_rad_s, api, c),
                         threads=args.threads)
        eng.run(10)
        out = {"n_wall": len(c), "generate_s": gen, "build_and_10_steps_s":
               time.perf_counter() - t0, "n_bed": len(r)}
    out["max_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("RESULT " + json.dumps(out))


def _child(kind, args):
    cmd = [sys.executable, __file__, "--worker", kind, "--threads", str(args.threads_full),
           "--full-steps", str(args.full_steps), "--full-settle-s", str(args.full_settle_s)]
    out = subprocess.run(cmd, capture_output=True, text=True)
    for line in out.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"{kind} worker failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE / "out"))
    ap.add_argument("--warmup", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--settle-s", type=float, default=0.15)
    ap.add_argument("--skip-peers", action="store_true")
    ap.add_argument("--only", choices=["standard", "full-size"], default=None)
    ap.add_argument("--threads-full", type=int, default=2)
    ap.add_argument("--full-steps", type=int, default=2000)
    ap.add_argument("--full-settle-s", type=float, default=0.02)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--threads", type=int, default=2, help=argparse.SUPPRESS)
    ap.add_argument("--bed", help="a settled bed (.npz: pos, vel, radii[, spin]) instead of "
                                  "settling one (e.g. bench_engine.py --save-bed)")
    ap.add_argument("--no-liggghts", action="store_true", help="LAMMPS as the only peer")
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"host_cores": os.cpu_count(), "warmup": args.warmup, "steps": args.steps,
               "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    if args.only in (None, "standard"):
        from sim.tumbler import wall_centres

        for wall in ("smooth", "rough"):
            scene = scene_for(wall)
            if args.bed:
                bed = load_bed(args.bed)
            else:
                bed = settle(scene_for("smooth"), args.settle_s, threads=1) \
                    if wall == "smooth" or "bed" not in results else results["bed"]
            results["bed"] = bed
            centres = wall_centres(scene)
            row = {"n_bed": len(bed["radii_m"]), "settle_rms_speed_m_s": bed["rms_speed_m_s"],
                   "n_wall": 0 if centres is None else len(centres)}
            for threads in (1, 2):
                key = f"tumblerlab_{threads}"
                row[key] = time_tumblerlab(scene, bed, threads, args.warmup, args.steps,
                                           args.repeats)
                print(wall, key, row[key]["median"], "per CPU-s",
                      row[key]["per_cpu_second_median"], flush=True)
            if not args.skip_peers:
                peers = (("lammps", lammps_run),) if args.no_liggghts else \
                    (("lammps", lammps_run), ("liggghts", liggghts_run))
                for np_ in (1, 2):
                    for name, fn in peers:
                        try:
                            row[f"{name}_{np_}"] = fn(scene, bed, centres,
                                                      out / f"{name}-{wall}-{np_}", np_,
                                                      args.warmup, args.steps)
                        except (RuntimeError, FileNotFoundError, subprocess.SubprocessError,
                                IndexError) as exc:
                            row[f"{name}_{np_}"] = {"error": str(exc)[-1500:]}
                        print(wall, name, np_, row[f"{name}_{np_}"].get("rate"), "per CPU-s",
                              row[f"{name}_{np_}"].get("per_cpu_second"), flush=True)
            results[wall] = row
        results.pop("bed", None)
    if args.only in (None, "full-size"):
        results["full_size"] = _child("full-size", args)
        print("full size", results["full_size"], flush=True)
        results["rough_0.25mm"] = _child("rough-0.25mm", args)
        print("0.25 mm wall", results["rough_0.25mm"], flush=True)
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    print(f"wrote {out / 'results.json'}")


if __name__ == "__main__":
    main()
