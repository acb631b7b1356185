"""Cost per particle-step and peak memory against size, smooth and rough walls (issue 20 item 3).

One packing at every size, with its walls: the unit is a real turning bed, a run's checkpoint
(``--smooth`` / ``--rough``: the standard 4 mm scene in steady flow, 7,698 beds, each with the
wall it turned in), and a size of ``k`` units is ``k`` copies of that tumbler side by side
along the rotation axis ``x``, ``--spacing-m`` apart (default 1, 3, 8 and 32 copies: 7.7k, 23k,
62k and 246k beds). Because the rough wall turns about ``x``, each copy gets its own wall
exactly: the rough-wall centres of the scene (``sim.build.wall_centres``, particles of the
bed's size built by ``sim.roughwall`` for that sphere) shifted by the copy's ``x``, so every
copy is a tumbler with its own wall, and the wall's grid and pair lists hold ``k`` walls.
The engine's smooth wall is a sphere centred at the origin, so only the single tumbler can have
it; copies of the smooth-wall bed get a sphere that encloses them all and touches none (every
particle still pays the wall's test, but the single tumbler's wall contacts (0.06 per particle)
are missing at every size above one: the row "1 copy, no wall contacts" gives the
like-for-like reference, the row with the real wall what those contacts cost).

Three measurements, each in child processes of this command:

* **interleaved cost** (one child per thread count, ``--threads``): every engine of both walls
  is built in one process and the three passes of a step (drift at dt = 0, pair pass, gather
  and kick: ``bench_kernels.pass_calls``; frozen state, no rebuild) are called in turn, engine
  after engine, ``--rounds`` times; each round's CPU time (``time.process_time``) and wall time
  per particle-step is divided by the single tumbler's of the same round (each round calls
  the engines in its own random order), and medians with quartiles are printed, with listed
  pairs, bed-bed and wall contacts per particle;
* **peak memory** (one child per size and wall): the engine built from the checkpoint's
  state and stepped ``--mem-steps`` real steps (``Engine.run``, the paper's law, 15 rpm), then
  the child's ``VmHWM`` (peak resident set) from ``/proc/self/status``, against a baseline
  child (imports, kernels loaded, a 500-particle engine stepped);
* **the 0.25 mm rough wall** (``--fine``, one child): ``sim.roughwall``'s 1.1-million-particle
  wall of the 14 cm sphere, a small bed (``--fine-bed`` beds of the smooth unit nearest the
  sphere's lowest point) stepped against it (peak memory, cost per step); then, in one
  process, that engine against one whose wall
  is only the patch of the same wall particles within ``--patch-m`` of the bed, interleaved:
  rebuilds (``Engine._rebuild``, i.e. the wall grid's cell lookup) and frozen steps, per bed
  particle. If the lookup scaled with the wall's particle count, the full wall would cost more
  than its patch.

Usage::

    NUMBA_NUM_THREADS=2 nice -n 5 python bench/bench_size_walls.py \\
        --smooth bench/out/crossval_v2/smooth/tumblerlab.h5.checkpoint \\
        --rough bench/out/crossval_v2/rough/tumblerlab.h5.checkpoint --threads 1 2 --fine

(``--smooth-scene`` / ``--rough-scene`` default to the ``scene.toml`` beside each checkpoint.)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")   # as tumbler sim
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

FINE_WALL_D_M = 0.25e-3


def read_state(path):
    """Bed state of a checkpoint: dict of pos, vel, angv, rad, rho and its time [s]."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            e = f["engine"]
            out = {k: e[k][()] for k in ("pos", "vel", "angv", "rad", "rho")}
            out["time_s"] = (float(e["time0_s"][()])
                             + int(e["step_count"][()]) * float(e["dt_s"][()]))
    except (OSError, KeyError) as exc:
        raise SystemExit(f"{path}: expected a tumbler sim checkpoint with engine/pos, vel, angv, "
                         f"rad, rho, time0_s, step_count and dt_s ({exc})") from None
    return out


def scene_of(path):
    from sim.scene import load_scene

    return load_scene(path)


def copies(arr, k, spacing_m, shift=False):
    """``k`` copies of ``arr`` stacked; with ``shift``, copy ``c`` moved ``c * spacing_m`` in x."""
    out = np.concatenate([arr] * k)
    if shift:
        out = out.copy()
        m = arr.shape[0]
        for c in range(k):
            out[c * m:(c + 1) * m, 0] += c * spacing_m
    return out


def build(state, scene, wall, k, spacing_m, threads, wall_contacts=True):
    """Engine of ``k`` copies of the checkpoint's tumbler (module docstring)."""
    from sim.build import engine_api, make_contact_law, wall_centres

    api = engine_api()
    omega = scene.tumbler.omega_rad_s
    radius = scene.tumbler.radius_m
    if wall == "rough":
        centres = wall_centres(scene)
        walls = [api.ParticleWall(copies(centres, k, spacing_m, shift=True),
                                  scene.wall.particle_diameter_m / 2, omega)]
    elif k == 1 and wall_contacts:
        walls = [api.SphereWall(radius, omega)]
    else:   # encloses every copy, touches none
        walls = [api.SphereWall(float(np.hypot(k * spacing_m, 2 * radius)), omega)]
    return api.Engine(copies(state["pos"], k, spacing_m, shift=True),
                      copies(state["vel"], k, spacing_m), copies(state["rad"], k, spacing_m),
                      copies(state["rho"], k, spacing_m), make_contact_law(scene, api),
                      scene.dt_s, walls=walls,
                      angular_velocities_rad_s=copies(state["angv"], k, spacing_m),
                      threads=threads, time_s=state["time_s"], profile=False)


def contact_split(eng):
    """(listed pairs, bed-bed contacts, wall contacts) per bed particle."""
    from sim import _kernels as kern

    n = eng.n_particles
    total = eng.n_contacts()
    angle = eng._angle(eng._step)
    none = np.zeros(0, dtype=eng._sw_kind.dtype)
    beds = kern.count_contacts(eng._pos, eng._rad, eng._row_ptr, eng._pair_j, none,
                               np.zeros((0, 6)), np.zeros(n + 1, dtype=np.int64),
                               eng._wall_idx, eng._wpos, eng._wrad, np.cos(angle), np.sin(angle))
    return eng._pair_j.shape[0] / n, beds / n, (total - beds) / n


def vm_hwm_mib():
    """Peak resident set of this process [MiB] (``VmHWM``)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    raise SystemExit("bench_size_walls: no VmHWM in /proc/self/status (Linux only)")


# ------------------------------------------------------------------ children
def job_memory(args, job):
    """Build one system, step it, report peak memory and the real steps' CPU rate."""
    if job["wall"] == "baseline":
        from sim.contact import ContactLaw
        from sim.engine import Engine
        from sim.walls import SphereWall

        g = np.arange(8) * 1.5e-3
        p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)[:500]
        eng = Engine(p, np.zeros_like(p), np.full(500, 5e-4), np.full(500, 1308.0),
                     ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=0.7, mu_wall=0.7),
                     2e-6, walls=[SphereWall(0.07)], threads=1)
        eng.run(10)
        return {"peak_mib": vm_hwm_mib()}
    path = args.rough if job["wall"] == "rough" else args.smooth
    state = read_state(path)
    scene = scene_of(scene_path(args, job["wall"]))
    t0 = time.perf_counter()
    eng = build(state, scene, job["wall"], job["k"], args.spacing_m, 1)
    build_s = time.perf_counter() - t0
    eng.run(2)   # kernels loaded
    c0 = time.process_time()
    eng.run(args.mem_steps)
    cpu = time.process_time() - c0
    return {"peak_mib": vm_hwm_mib(), "n_bed": eng.n_particles,
            "n_wall": int(eng._wall_centres.shape[0]), "build_s": build_s,
            "steps": args.mem_steps, "rebuilds": eng.n_rebuilds,
            "M_per_cpu_s": eng.n_particles * args.mem_steps / cpu / 1e6}


def interleave(calls_of, rounds, budget):
    """CPU and wall ns per particle-step of each engine, round after round."""
    steps = [max(2, int(round(budget / n))) for n, _ in calls_of]
    cpu = np.empty((rounds, len(calls_of)))
    wall = np.empty_like(cpu)
    rng = np.random.default_rng(0)
    for r in range(rounds):   # each round in its own order: no engine always first
        for e in rng.permutation(len(calls_of)):
            n, calls = calls_of[e]
            c0, w0 = time.process_time(), time.perf_counter()
            for _ in range(steps[e]):
                for call in calls:
                    call()
            cpu[r, e] = (time.process_time() - c0) / (steps[e] * n) * 1e9
            wall[r, e] = (time.perf_counter() - w0) / (steps[e] * n) * 1e9
    return cpu, wall


def job_timing(args, job):
    """All engines of both walls in one process, interleaved (module docstring)."""
    from bench_kernels import pass_calls

    rows = []
    calls_of = []
    for wall in ("smooth", "rough"):
        state = read_state(args.rough if wall == "rough" else args.smooth)
        scene = scene_of(scene_path(args, wall))
        cases = [(k, True) for k in args.copies]
        if wall == "smooth":
            cases.insert(1, (1, False))
        for k, contacts in cases:
            eng = build(state, scene, wall, k, args.spacing_m, job["threads"], contacts)
            calls = [pass_calls(eng, kernel) for kernel in ("drift", "pairs", "gather")]
            for call in calls:
                call()
            label = (f"{k} cop{'y' if k == 1 else 'ies'}"
                     + ("" if contacts else ", no wall contacts"))
            rows.append({"wall": wall, "label": label, "k": k, "n_bed": eng.n_particles,
                         "n_wall": int(eng._wall_centres.shape[0]),
                         "per_particle": contact_split(eng)})
            calls_of.append((eng.n_particles, calls))
    cpu, wall_ns = interleave(calls_of, args.rounds, args.particle_steps)
    for e, row in enumerate(rows):
        ref = 0 if row["wall"] == "smooth" else next(
            i for i, x in enumerate(rows) if x["wall"] == "rough")
        ref_nc = 1 if row["wall"] == "smooth" else ref   # smooth: the no-wall-contact single
        row["cpu_ns"] = float(np.median(cpu[:, e]))
        row["wall_ns"] = float(np.median(wall_ns[:, e]))
        row["ratio"] = [float(x) for x in np.percentile(cpu[:, e] / cpu[:, ref], [25, 50, 75])]
        row["ratio_like"] = [float(x) for x in
                             np.percentile(cpu[:, e] / cpu[:, ref_nc], [25, 50, 75])]
    return {"threads": job["threads"], "rounds": args.rounds, "rows": rows}


def job_fine(args, job):
    """The 0.25 mm wall: memory and cost of the 4 mm bed against it and against its patch."""
    from scipy.spatial import cKDTree

    from bench_kernels import pass_calls
    from sim.build import engine_api, make_contact_law
    from sim.roughwall import rough_wall_centres

    api = engine_api()
    state = read_state(args.smooth)
    scene = scene_of(scene_path(args, "smooth"))
    omega, radius = scene.tumbler.omega_rad_s, scene.tumbler.radius_m
    if args.fine_bed:   # the beds nearest the sphere's lowest point: a small patch of wall
        low = np.argsort(np.sum((state["pos"] - [0.0, 0.0, -radius]) ** 2, axis=1))
        keep = np.sort(low[:args.fine_bed])
        state = dict(state, **{k: state[k][keep] for k in ("pos", "vel", "angv", "rad", "rho")})
    t0 = time.perf_counter()
    centres = rough_wall_centres(radius, FINE_WALL_D_M, bed_radius_m=float(state["rad"].min()))
    gen_s = time.perf_counter() - t0
    law = make_contact_law(scene, api)

    def engine(wall_centres_m):
        return api.Engine(state["pos"], state["vel"], state["rad"], state["rho"], law,
                          scene.dt_s, walls=[api.ParticleWall(wall_centres_m,
                                                              FINE_WALL_D_M / 2, omega)],
                          angular_velocities_rad_s=state["angv"], threads=1,
                          time_s=state["time_s"], profile=True)

    t0 = time.perf_counter()
    full = engine(centres)
    build_s = time.perf_counter() - t0
    full.run(2)
    c0 = time.process_time()
    full.run(args.mem_steps)
    step_cpu = (time.process_time() - c0) / args.mem_steps
    peak = vm_hwm_mib()
    # the patch: wall particles within patch_m of a bed particle, in the rotating frame
    a = full._angle(full._step)
    c, s = np.cos(a), np.sin(a)
    bed = full._pos
    rot = np.column_stack([bed[:, 0], c * bed[:, 1] + s * bed[:, 2],
                           -s * bed[:, 1] + c * bed[:, 2]])
    near = cKDTree(rot).query(centres, distance_upper_bound=args.patch_m)[0] < np.inf
    patch = engine(centres[near])
    patch.run(2 + args.mem_steps)   # the full engine's state, step for step
    engines = (full, patch)
    calls_of = [(e.n_particles, [pass_calls(e, kk) for kk in ("drift", "pairs", "gather")])
                for e in engines]
    for _, calls in calls_of:
        for call in calls:
            call()
    cpu, _ = interleave(calls_of, args.rounds, args.particle_steps)
    rebuild = np.empty((args.rounds, 2))
    for r in range(args.rounds):
        for e, eng in enumerate(engines):
            c0 = time.process_time()
            for _ in range(3):
                eng._rebuild()
            rebuild[r, e] = (time.process_time() - c0) / 3 / eng.n_particles * 1e9
    n = full.n_particles
    return {"n_bed": n, "n_wall": int(centres.shape[0]), "n_patch": int(near.sum()),
            "wall_generated_s": gen_s, "build_s": build_s, "peak_mib": peak,
            "step_cpu_ms": step_cpu * 1e3, "steps": args.mem_steps,
            "wall_pairs_per_bed": [float(e._wall_idx.shape[0] / n) for e in engines],
            "wall_contacts_per_bed": [float(contact_split(e)[2]) for e in engines],
            "frozen_step_cpu_ns": [float(np.median(cpu[:, e])) for e in range(2)],
            "frozen_ratio_full_patch": [float(x) for x in
                                        np.percentile(cpu[:, 0] / cpu[:, 1], [25, 50, 75])],
            "rebuild_cpu_ns": [float(np.median(rebuild[:, e])) for e in range(2)],
            "rebuild_ratio_full_patch": [float(x) for x in
                                         np.percentile(rebuild[:, 0] / rebuild[:, 1],
                                                       [25, 50, 75])]}


def scene_path(args, wall):
    given = args.rough_scene if wall == "rough" else args.smooth_scene
    return given or str(Path(args.rough if wall == "rough" else args.smooth).parent / "scene.toml")


JOBS = {"memory": job_memory, "timing": job_timing, "fine": job_fine}


# -------------------------------------------------------------------- parent
def child(argv, job, threads):
    """Run ``job`` in a child process at ``threads`` Numba threads; its result and the load."""
    cmd = [sys.executable, __file__, *argv, "--job", json.dumps(job)]
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    load0 = os.getloadavg()[0]
    got = subprocess.run(cmd, capture_output=True, text=True, env=env)
    line = next((x for x in got.stdout.splitlines()[::-1] if x.startswith("RESULT ")), None)
    if line is None:
        raise SystemExit(f"bench_size_walls: job {job} failed:\n{got.stdout[-2000:]}\n"
                         f"{got.stderr[-3000:]}")
    return dict(json.loads(line[7:]), load=[load0, os.getloadavg()[0]])


def q(r):
    return f"{r[1]:.2f} ({r[0]:.2f}-{r[2]:.2f})"


def print_timing(res, memory):
    t = res["threads"]
    print(f"\n### Interleaved, {t} thread{'s' if t > 1 else ''}, {res['rounds']} rounds "
          f"(load average {res['load'][0]:.2f} -> {res['load'][1]:.2f})\n")
    print("| wall | system | beds | wall particles | listed pairs, bed-bed contacts, wall "
          "contacts per bed | M particle-steps per CPU-s (per wall-s) | CPU ns per particle-step | "
          "cost / 1 copy's, same round | cost / 1 copy's without wall contacts | "
          "peak memory [MiB] (above baseline) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    base = memory.get("baseline", {}).get("peak_mib", 0.0)
    for row in res["rows"]:
        pp = row["per_particle"]
        mem = memory.get(f"{row['wall']}:{row['k']}") if "no wall" not in row["label"] else None
        mem_s = f"{mem['peak_mib']:.0f} (+{mem['peak_mib'] - base:.0f})" if mem else ""
        print(f"| {row['wall']} | {row['label']} | {row['n_bed']:,} | {row['n_wall']:,} | "
              f"{pp[0]:.2f}, {pp[1]:.2f}, {pp[2]:.3f} | {1e3 / row['cpu_ns']:.2f} "
              f"({1e3 / row['wall_ns']:.2f}) | "
              f"{row['cpu_ns']:.0f} | {q(row['ratio'])} | {q(row['ratio_like'])} | {mem_s} |")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smooth", required=True, help="checkpoint of a smooth-wall run")
    parser.add_argument("--rough", required=True, help="checkpoint of a rough-wall run")
    parser.add_argument("--smooth-scene")
    parser.add_argument("--rough-scene")
    parser.add_argument("--copies", type=int, nargs="+", default=[1, 3, 8, 32])
    parser.add_argument("--spacing-m", type=float, default=0.2)
    parser.add_argument("--threads", type=int, nargs="*", default=[1])
    parser.add_argument("--rounds", type=int, default=21)
    parser.add_argument("--particle-steps", type=float, default=7e5,
                        help="particle-steps per engine and round")
    parser.add_argument("--mem-steps", type=int, default=20)
    parser.add_argument("--fine", action="store_true", help="also the 0.25 mm wall")
    parser.add_argument("--patch-m", type=float, default=0.004,
                        help="the patch: wall particles this close to a bed centre [m]")
    parser.add_argument("--fine-bed", type=int, default=2000,
                        help="beds against the 0.25 mm wall: those nearest its lowest point "
                             "(0: the whole bed)")
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--json", help="write every result here")
    parser.add_argument("--job", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.copies[0] != 1:
        raise SystemExit("--copies: the first size must be 1 (the reference of the ratios)")
    if args.job:
        job = json.loads(args.job)
        print("RESULT " + json.dumps(JOBS[job["kind"]](args, job)), flush=True)
        return
    passed = [a for a in argv]
    memory = {}
    if not args.no_memory:
        memory["baseline"] = child(passed, {"kind": "memory", "wall": "baseline"}, 1)
        for wall in ("smooth", "rough"):
            for k in args.copies:
                memory[f"{wall}:{k}"] = child(passed, {"kind": "memory", "wall": wall, "k": k}, 1)
    results = {"memory": memory, "timing": []}
    for t in args.threads:
        res = child(passed, {"kind": "timing", "threads": t}, t)
        results["timing"].append(res)
        print_timing(res, memory)
    if args.fine:
        fine = child(passed, {"kind": "fine"}, 1)
        results["fine"] = fine
        base = memory.get("baseline", {}).get("peak_mib", 0.0)
        print(f"\n### 0.25 mm wall (load {fine['load'][0]:.2f} -> {fine['load'][1]:.2f})\n")
        print(json.dumps(dict(fine, baseline_mib=base), indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
