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

Each variant runs ``--repeats`` times (median reported) for ``--duration`` s of
rotation after a settling phase capped at 0.3 s; the time reported is the wall
time of the whole run and the engine's steps/s during rotation (median of the
diagnostics rows). The machine may be shared: repeat and quote medians.

Usage::

    python bench/bench_leave_out.py [--duration 1.0] [--repeats 2] [--threads 2]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from sim.scene import parse_scene  # noqa: E402
from tumblerlab.workflows.study import study_scene_text  # noqa: E402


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
        t0 = time.perf_counter()
        res = run_scene(scene, path, threads=threads, progress=False)
        wall = time.perf_counter() - t0
        diag = read_diagnostics(path)
        rot = diag[(diag["phase"] == 1) & (diag["steps_per_s"] > 0)]
        size = path.stat().st_size
    return {"wall_s": wall, "steps_per_s": float(rot["steps_per_s"].median()),
            "n_bed": res.results["n_bed"], "file_bytes": size}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="rotation per run [s]")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", type=Path, default=HERE / "out" / "leave_out.json")
    args = ap.parse_args(argv)
    base = parse_scene(study_scene_text(n_tracers=1), "<study scene>")
    base.time.duration_s = args.duration
    base.settle.max_duration_s = 0.3
    rows = {}
    for name, scene in variants(base).items():
        runs = [run_once(scene, args.threads) for _ in range(args.repeats)]
        rows[name] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        rows[name]["wall_s_all"] = [round(r["wall_s"], 2) for r in runs]
        print(f"{name:13s} wall {rows[name]['wall_s']:7.2f} s  "
              f"({rows[name]['wall_s_all']})  {rows[name]['steps_per_s']:9.0f} steps/s  "
              f"file {rows[name]['file_bytes'] / 1e6:7.2f} MB", flush=True)
    ref = rows["base"]
    print("\n| variant | wall [s] (median) | vs base | rotation steps/s | vs base | file [MB] |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, r in rows.items():
        print(f"| {name} | {r['wall_s']:.2f} | {r['wall_s'] / ref['wall_s']:.2f}x | "
              f"{r['steps_per_s']:.0f} | {r['steps_per_s'] / ref['steps_per_s']:.2f}x | "
              f"{r['file_bytes'] / 1e6:.2f} |")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
