"""What leaving out what a scene does not need saves (issue 8, item 5).

One small scene (the ``tumbler study`` scene: R = 0.02 m, about 420 beads of
3 mm, 30 rpm, t_c = 1 ms, dt = t_c/50) is run through ``sim.tumbler.run_scene``
in five variants that differ in one thing each:

* ``base``: rough wall of 3 mm beads, mu = 0.7, tracer paths and diagnostics;
* ``frictionless``: mu_particle = mu_wall = 0 (the engine skips rotation and
  the tangential history);
* ``smooth``: the smooth sphere instead of the rough wall (no wall particles);
* ``output_off``: output thinned to one tracer sample and one diagnostics row
  per 0.5 s;
* ``output_full``: every bed particle's path at 100 Hz and a snapshot of all
  particles every 0.05 s.

Each variant runs ``--repeats`` times (median reported; the repeats are
interleaved, variant after variant, so a change of machine load hits all
variants alike) for ``--duration`` s of rotation after a settling phase capped
at 0.3 s, on one engine thread by default. Reported: the CPU time of the
process (``time.process_time``: what the run costs, little affected by other
jobs on a shared machine), its wall time, and the file size.

Usage::

    python bench/bench_leave_out.py [--duration 1.0] [--repeats 2] [--threads 2]
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from sim.scene import parse_scene  # noqa: E402
from tumblerlab.app.pipelines.timestep_study import study_scene_text  # noqa: E402


def variants(base):
    """The scene variants, each differing from ``base`` in one thing."""
    out = {"base": base}
    v = copy.deepcopy(base)
    v.contact.mu_particle = v.contact.mu_wall = 0.0
    out["frictionless"] = v
    v = copy.deepcopy(base)
    v.wall.kind, v.wall.particle_diameter_m = "smooth", 0.0
    out["smooth"] = v
    v = copy.deepcopy(base)
    v.output.tracer_interval_s = v.output.diagnostics_interval_s = 0.5
    out["output_off"] = v
    v = copy.deepcopy(base)
    v.output.bed_track_fraction = 1.0
    v.output.bed_track_interval_s = 0.01
    v.output.snapshot_interval_s = 0.05
    out["output_full"] = v
    return out


def run_once(scene, threads):
    from sim.output import read_diagnostics
    from sim.tumbler import run_scene

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.h5"
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_scene(scene, path, threads=threads, progress=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        diag = read_diagnostics(path)
        rot = diag[(diag["phase"] == 1) & (diag["steps_per_s"] > 0)]
        size = path.stat().st_size
    return {"cpu_s": cpu, "wall_s": wall, "steps_per_s": float(rot["steps_per_s"].median()),
            "n_bed": res.results["n_bed"], "file_bytes": size}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="rotation per run [s]")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=HERE / "out" / "leave_out.json")
    args = ap.parse_args(argv)
    base = parse_scene(study_scene_text(n_tracers=1), "<study scene>")
    base.time.duration_s = args.duration
    base.settle.max_duration_s = 0.3
    scenes = variants(base)
    runs = {name: [] for name in scenes}
    for k in range(args.repeats):
        for name, scene in scenes.items():
            r = run_once(scene, args.threads)
            runs[name].append(r)
            print(f"repeat {k} {name:13s} cpu {r['cpu_s']:7.2f} s  wall {r['wall_s']:7.2f} s  "
                  f"file {r['file_bytes'] / 1e6:7.2f} MB", flush=True)
    rows = {}
    for name, rs in runs.items():
        rows[name] = {key: statistics.median(r[key] for r in rs) for key in rs[0]}
        rows[name]["cpu_s_all"] = [round(r["cpu_s"], 2) for r in rs]
    ref = rows["base"]
    print("\n| variant | CPU [s] (median; repeats) | vs base | wall [s] | file [MB] |")
    print("| --- | --- | --- | --- | --- |")
    for name, r in rows.items():
        print(f"| {name} | {r['cpu_s']:.2f} ({', '.join(map(str, r['cpu_s_all']))}) | "
              f"{r['cpu_s'] / ref['cpu_s']:.2f}x | {r['wall_s']:.2f} | "
              f"{r['file_bytes'] / 1e6:.2f} |")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
