"""Make the bundled sample recordings: run once, from the repository root.

    python data_samples/make_samples.py [--work DIR] [--reuse]

For each wall (smooth, rough) it

1. runs the demo's own scene (``sim_<wall>.toml``) with another seed than the
   demo's (:data:`CASES`) for :data:`DURATION_S` of rotation, long enough for
   at least 12 complete circulations of its one tracer, recording the tracer
   every 4 ms and a snapshot of every particle every 6 s (into ``--work``,
   default ``data_samples/_work``, git-ignored; ``--reuse`` keeps a finished run);
2. renders the tracer's simulated path as a top-view X-ray recording with the
   independent renderer ``tests/xray_truth.py`` (imported by path: it shares
   no code with ``tracking``): a cone beam through every bead of the run's
   middle snapshot (centres and radii as simulated, the free surface as the
   simulation left it), the container's shell and the tracer (a glass shell
   and a lead core, exact chords), the exposure lasting the whole frame and
   integrated in intensity over 12 sub-samples of the path, 10 % scatter, a
   flat-field gain gradient and pixel gain scatter, Poisson noise, 8 bit,
   zlib-compressed multi-page TIFF with its flat and dark frames;
3. writes the truth beside it: the simulated path at every frame's
   mid-exposure (``truth_<wall>.h5``, the track format) and its circulations
   (``truth_<wall>_circulations.csv``, from the 4 ms path, split with the demo's
   options for simulated tracks).

The bed is static during a recording (one snapshot): its texture does not
move with the tumbler as a real bed's does, which makes background
subtraction easier than in a lab; the tracer moves exactly as simulated.

Everything is seeded: the renders are identical for a given run; the run
itself is deterministic for a given seed and thread count (one thread here).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: wall -> (seed of the experiment's run: not the demo scenes' 7, seed of the render)
CASES = {"smooth": (101, 11), "rough": (102, 12)}
#: Rotation simulated for each recording [s]: about 2 s per circulation at 30 rpm.
DURATION_S = 19.0
#: Track sampling of the run [s] (the renderer interpolates between samples).
PATH_INTERVAL_S = 0.004
#: Snapshot interval [s]: the render uses the middle snapshot's bed.
SNAPSHOT_INTERVAL_S = 6.0

#: The recording: 30 frames/s, exposure one frame period (a bed bead moves 5 mm during
#: one exposure at the wall, a flowing one 10-20 mm); 96 x 96 px of 3.2 mm on the
#: detector (1.6 mm at the axis: the 5.3 mm core spans 3.3 px) so that the folder stays
#: under 12 MB; source 0.55 m from the axis and 1.1 m from the detector (magnification 2).
FRAME_RATE_HZ = 30.0
N_SUB = 12
SHAPE_PX = (96, 96)
PIXEL_M = 3.2e-3
#: The tracer: an 8 mm glass bead (the bed's size) with a 5.3 mm lead core (the paper's
#: 2 mm core in a 3 mm tracer, scaled to 8 mm).
CORE_D_M = 5.3e-3


def _xray_truth():
    """``tests/xray_truth.py``, imported by path (``tests`` is not a package)."""
    path = ROOT / "tests" / "xray_truth.py"
    spec = importlib.util.spec_from_file_location("xray_truth", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["xray_truth"] = mod
    spec.loader.exec_module(mod)
    return mod


def simulate(wall: str, work: Path, reuse: bool) -> Path:
    """Run the demo's scene for ``wall`` with the experiment's seed; return the output."""
    from sim.scene import load_scene
    from sim.tumbler import run_scene

    out = work / f"experiment_run_{wall}.h5"
    if reuse and out.is_file() and not Path(str(out) + ".checkpoint").exists():
        return out
    scene = load_scene(HERE / f"sim_{wall}.toml")
    scene.seed = CASES[wall][0]
    scene.output.tracer_interval_s = PATH_INTERVAL_S
    scene.output.bed_track_fraction = 0.0
    scene.output.snapshot_interval_s = SNAPSHOT_INTERVAL_S
    for stale in (out, Path(str(out) + ".checkpoint")):
        stale.unlink(missing_ok=True)
    run_scene(scene, out, duration_s=DURATION_S, threads=1, progress=True)
    return out


def camera(xt):
    rows, cols = SHAPE_PX
    return xt.Camera(view="top", sod_m=0.55, sdd_m=1.10, pixel_m=PIXEL_M, shape=SHAPE_PX,
                     source_shift_m=(1.0e-3, -0.6e-3),
                     principal_px=((cols - 1) / 2 + 1.2, (rows - 1) / 2 - 0.8))


def render(wall: str, run: Path):
    """Render the run's tracer path into ``xray_<wall>.tif``; write geometry and truth."""
    import h5py

    from compare import track_circulations
    from tumblerlab.app.pipelines.demo import DEMO_CIRCULATION
    from tumblerlab.app.pipelines.options import circulation_options
    from tumblerlab.trackfile import read_track, write_track

    xt = _xray_truth()
    sim_track = read_track(run, "tracer0")
    meta = sim_track.meta
    data = sim_track.data
    with h5py.File(run, "r") as f:
        n_snap = len(f["sim"]["snapshots"]["t_s"])
    bed, snap_t = xt.Bed.from_snapshot(run, index=n_snap // 2)
    scene = xt.TruthScene(radius_m=meta.tumbler_radius_m, fill=meta.fill_fraction,
                          bead_d_m=meta.bed_particle_diameter_m,
                          tracer_d_m=meta.tracer_diameter_m, core_d_m=CORE_D_M,
                          omega_rad_s=meta.omega_rad_s)
    t = data["t"].to_numpy()
    p = data[["x", "y", "z"]].to_numpy()
    path = xt.sampled_path(t, p, omega_rad_s=meta.omega_rad_s)
    rec = xt.render_recording(HERE, camera=camera(xt), scene=scene, rate_hz=FRAME_RATE_HZ,
                              n_sub=N_SUB, rng=CASES[wall][1], bed=bed, path=path,
                              bit_depth=8, name=f"xray_{wall}", compression="zlib")
    case = {"wall_particle_diameter_m": meta.wall_particle_diameter_m,
            "bed_particle_density_kg_m3": meta.bed_particle_density_kg_m3,
            "tracer_density_kg_m3": meta.tracer_density_kg_m3,
            "label": f"{wall} wall, sample recording"}
    (HERE / f"geometry_{wall}.toml").write_text(xt.geometry_toml(rec, wall_kind=wall,
                                                                 case=case))
    # the truth: the simulated path at every frame's mid-exposure (the tracker's sample times)
    t_mid = rec.t_s + 0.5 * rec.exposure_s
    truth_meta = dataclasses.replace(meta, label=f"{wall} wall, sample recording (truth: simulated path)",
                              producer=f"data_samples/make_samples.py (tumbler sim seed "
                                       f"{CASES[wall][0]}, bed of the snapshot at "
                                       f"{snap_t:g} s)") \

    cols = {"t": t_mid, "x": rec.mid_positions_m[:, 0], "y": rec.mid_positions_m[:, 1],
            "z": rec.mid_positions_m[:, 2]}
    write_track(HERE / f"truth_{wall}.h5", "tracer", cols, truth_meta)
    # the demo's options for simulated tracks (the bed slips against the smooth wall)
    options, _ = circulation_options(DEMO_CIRCULATION, "demo options")
    circ = track_circulations(sim_track, options).table
    circ.to_csv(HERE / f"truth_{wall}_circulations.csv", index=False, float_format="%.9g")
    complete = int((circ["status"] == "complete").sum())
    return len(rec.t_s), complete, rec.extra["n_beads"], snap_t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=HERE / "_work",
                    help="folder for the simulation runs (default data_samples/_work)")
    ap.add_argument("--reuse", action="store_true", help="keep finished runs in --work")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    for wall in CASES:
        run = simulate(wall, args.work, args.reuse)
        n, complete, beads, snap_t = render(wall, run)
        print(f"{wall}: {n} frames, {complete} complete circulations in the truth, "
              f"{beads} beads (snapshot at {snap_t:g} s)")
    total = sum(p.stat().st_size for p in HERE.iterdir() if p.is_file())
    print(f"data_samples/: {total / 1e6:.2f} MB in all")


if __name__ == "__main__":
    main()
