"""Make the bundled sample recordings, from the repository root.

    python data_samples/make_samples.py [--work DIR] [--reuse] [NAME ...]

For each recording (:data:`RECORDINGS`; default all, or the ``NAME``\ s given) it

1. runs the demo's own scene (``sim_<wall>.toml``) with another seed than the
   demo's 7 (:data:`RUNS`), recording its tracers every 4 ms and snapshots of
   every particle (into ``--work``, default ``data_samples/_work``, git-ignored;
   ``--reuse`` keeps a finished run; one run serves several recordings);
2. renders one tracer's simulated path as a top-view X-ray recording with the
   independent renderer ``tests/xray_truth.py`` (imported by path: it shares
   no code with ``tracking``): a cone beam through every bead of the run
   (centres and radii as simulated, the free surface as the simulation left
   it), the container's shell and the tracer (a glass shell and a lead core,
   exact chords), the exposure lasting the whole frame and integrated in
   intensity over 12 sub-samples of the path, 10 % scatter, a flat-field gain
   gradient and pixel gain scatter, Poisson noise, 8 bit, zlib-compressed
   multi-page TIFF with its flat and dark frames;
3. writes the truth beside it: the simulated path at every frame's
   mid-exposure (``truth_<name>.h5``, the track format) and its circulations
   (``truth_<name>_circulations.csv``: that path split with the demo's options for a
   tracked recording, as the demo splits the tracked path; ``--circulations-only``
   rewrites just these tables).

The bed: ``rough`` (session 8) is one snapshot, static during the recording; the
smooth recordings (session 9) use every snapshot of their run, one per 1/60 s
(:class:`xray_truth.MovingBed`): the bed moves as simulated, its texture turning
with the fixed bed and streaming down the flowing layer, smeared over each
exposure, and the run's other tracers are drawn as ordinary beads.

Everything is seeded: the renders are identical for a given run; the run
itself is deterministic for a given seed and thread count (one thread here).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: The simulation runs behind the recordings: the demo scene ``sim_<wall>.toml`` with
#: another seed than the demo's 7, its tracers (bed-sized, density-matched), the time
#: step (0: t_c / 50; "auto": the collision probe's, t_c / 30 here), the rotation time
#: [s] and the snapshot interval [s]. ``rough`` is session 8's run; ``smooth_b``
#: (session 9) replaced session 8's one-tracer smooth run (seed 101, 25 s, 10 complete
#: circulations, too few): several tracers of one run, recorded one at a time, are
#: several tracer runs of one case, as a lab records them.
RUNS = {
    "rough": dict(wall="rough", seed=102, time_step_s=0.0, duration_s=25.0,
                  tracers=("tracer0",), snapshot_interval_s=6.0),
    "smooth_b": dict(wall="smooth", seed=103, time_step_s="auto", duration_s=19.0,
                     tracers=("tracer0", "tracer1", "tracer2", "tracer3"),
                     snapshot_interval_s=1.0 / 60.0),
}

#: The recordings: name -> (run, tracer, seed of the render, moving bed, start [s]). The
#: start is on the run's clock (time since rotation began); the recording's own clock
#: (its frame times, its truth) starts at 0 there. The smooth recordings start once the
#: bed has spun up from rest (it turns at 0.5-0.8 of the wall's rate from 0.3 s on).
RECORDINGS = {
    "rough": ("rough", "tracer0", 12, False, 0.0),
    "smooth": ("smooth_b", "tracer0", 21, True, 1.0),
    "smooth2": ("smooth_b", "tracer1", 22, True, 1.0),
    "smooth3": ("smooth_b", "tracer2", 23, True, 1.0),
}

#: Track sampling of the run [s] (the renderer interpolates between samples).
PATH_INTERVAL_S = 0.004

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


def _finished(out: Path, spec: dict) -> bool:
    """Whether ``out`` holds a run whose tracers reach the spec's rotation time."""
    from tumblerlab.trackfile import read_track

    if not out.is_file():
        return False
    try:
        t_end = float(read_track(out, spec["tracers"][0]).data["t"].max())
    except Exception:                                   # unreadable or another run
        return False
    return t_end >= spec["duration_s"] - 1e-6


def simulate(run_name: str, work: Path, reuse: bool) -> Path:
    """Run the demo's scene for one entry of :data:`RUNS`; return the output."""
    from sim.scene import resolve_scene
    from sim.tumbler import run_scene
    from tumblerlab import config

    spec = RUNS[run_name]
    out = work / f"experiment_run_{run_name}.h5"
    if reuse and _finished(out, spec):
        return out
    path = HERE / f"sim_{spec['wall']}.toml"
    _, data = config.read_toml(path, "scene file")
    data["seed"] = spec["seed"]
    data.setdefault("time", {})["time_step_s"] = spec["time_step_s"]
    data["tracer"] = [dict(data["tracer"][0], name=name) for name in spec["tracers"]]
    out_spec = data.setdefault("output", {})
    out_spec.update(tracer_interval_s=PATH_INTERVAL_S, bed_track_fraction=0.0,
                    snapshot_interval_s=spec["snapshot_interval_s"])
    scene = resolve_scene(data, f"{path} (run {run_name})")
    for stale in (out, Path(str(out) + ".checkpoint")):
        stale.unlink(missing_ok=True)
    run_scene(scene, out, duration_s=spec["duration_s"], threads=1, progress=True)
    return out


def camera(xt):
    rows, cols = SHAPE_PX
    return xt.Camera(view="top", sod_m=0.55, sdd_m=1.10, pixel_m=PIXEL_M, shape=SHAPE_PX,
                     source_shift_m=(1.0e-3, -0.6e-3),
                     principal_px=((cols - 1) / 2 + 1.2, (rows - 1) / 2 - 0.8))


def render(name: str, run: Path):
    """Render recording ``name`` into ``xray_<name>.tif``; write its geometry and truth."""
    import h5py

    from tumblerlab.trackfile import read_track, write_track

    run_name, tracer, render_seed, moving, start_s = RECORDINGS[name]
    wall = RUNS[run_name]["wall"]
    xt = _xray_truth()
    sim_track = read_track(run, tracer)
    meta = sim_track.meta
    data = sim_track.data
    t = data["t"].to_numpy()
    p = data[["x", "y", "z"]].to_numpy()
    if moving:
        bed = xt.MovingBed.from_run(run, skip_tracer_at_m=(t[0], p[0]))
        bed_text = (f"the bed moving as simulated ({len(bed.t_s)} snapshots, "
                    f"{bed.t_s[0]:g}-{bed.t_s[-1]:g} s)")
    else:
        with h5py.File(run, "r") as f:
            n_snap = len(f["sim"]["snapshots"]["t_s"])
        bed, snap_t = xt.Bed.from_snapshot(run, index=n_snap // 2)
        bed_text = f"bed of the snapshot at {snap_t:g} s"
    scene = xt.TruthScene(radius_m=meta.tumbler_radius_m, fill=meta.fill_fraction,
                          bead_d_m=meta.bed_particle_diameter_m,
                          tracer_d_m=meta.tracer_diameter_m, core_d_m=CORE_D_M,
                          omega_rad_s=meta.omega_rad_s)
    path = xt.sampled_path(t, p, omega_rad_s=meta.omega_rad_s)
    rec = xt.render_recording(HERE, camera=camera(xt), scene=scene, rate_hz=FRAME_RATE_HZ,
                              n_sub=N_SUB, rng=render_seed, bed=bed, path=path,
                              t0_s=start_s, bit_depth=8, name=f"xray_{name}",
                              compression="zlib")
    case = {"wall_particle_diameter_m": meta.wall_particle_diameter_m,
            "bed_particle_density_kg_m3": meta.bed_particle_density_kg_m3,
            "tracer_density_kg_m3": meta.tracer_density_kg_m3,
            "label": f"{wall} wall, sample recording"}
    (HERE / f"geometry_{name}.toml").write_text(xt.geometry_toml(rec, wall_kind=wall,
                                                                 case=case))
    # the truth: the simulated path at every frame's mid-exposure (the tracker's sample
    # times), on the recording's clock
    t_mid = rec.t_s - start_s + 0.5 * rec.exposure_s
    truth_meta = dataclasses.replace(
        meta, label=f"{wall} wall, sample recording (truth: simulated path)",
        producer=f"data_samples/make_samples.py (tumbler sim seed {RUNS[run_name]['seed']}, "
                 f"track '{tracer}' from {start_s:g} s, {bed_text})")
    cols = {"t": t_mid, "x": rec.mid_positions_m[:, 0], "y": rec.mid_positions_m[:, 1],
            "z": rec.mid_positions_m[:, 2]}
    write_track(HERE / f"truth_{name}.h5", "tracer", cols, truth_meta)
    complete = truth_circulations(name)
    return len(rec.t_s), complete, rec.extra["n_beads"], bed_text


def truth_circulations(name: str) -> int:
    """Write ``truth_<name>_circulations.csv``; return its number of complete circulations.

    The truth path at the frames' mid-exposure (``truth_<name>.h5``: what a perfect
    tracker would give) split with the demo's options for a tracked recording, as the demo
    splits the tracked path. (Split at the run's 4 ms samples with the simulated tracks'
    options, as until session 11, the rattle at the fixed bed's edge gave "complete"
    circulations of 0.07-0.24 s, 2 in ``smooth3`` and 1 in ``rough``.)
    """
    from compare import track_circulations
    from tumblerlab.app.pipelines.demo import DEMO_CIRCULATION
    from tumblerlab.app.pipelines.options import circulation_options
    from tumblerlab.trackfile import read_track

    _, recorded_options = circulation_options(DEMO_CIRCULATION, "demo options")
    circ = track_circulations(read_track(HERE / f"truth_{name}.h5"), recorded_options).table
    circ.to_csv(HERE / f"truth_{name}_circulations.csv", index=False, float_format="%.9g")
    return int((circ["status"] == "complete").sum())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("names", nargs="*", metavar="NAME",
                    help=f"recordings to make (default all: {', '.join(RECORDINGS)})")
    ap.add_argument("--work", type=Path, default=HERE / "_work",
                    help="folder for the simulation runs (default data_samples/_work)")
    ap.add_argument("--reuse", action="store_true", help="keep finished runs in --work")
    ap.add_argument("--circulations-only", action="store_true",
                    help="only rewrite truth_<name>_circulations.csv from truth_<name>.h5 "
                         "(no runs, no renders)")
    args = ap.parse_args(argv)
    unknown = sorted(set(args.names) - set(RECORDINGS))
    if unknown:
        ap.error(f"unknown recording {unknown[0]!r}: expected one of {', '.join(RECORDINGS)}")
    if args.circulations_only:
        for name in args.names or RECORDINGS:
            print(f"{name}: {truth_circulations(name)} complete circulations in the truth")
        return
    args.work.mkdir(parents=True, exist_ok=True)
    runs = {}
    for name in args.names or RECORDINGS:
        run_name = RECORDINGS[name][0]
        if run_name not in runs:
            runs[run_name] = simulate(run_name, args.work, args.reuse or run_name in runs)
        n, complete, beads, bed_text = render(name, runs[run_name])
        print(f"{name}: {n} frames, {complete} complete circulations in the truth, "
              f"{beads} beads ({bed_text})", flush=True)
    total = sum(p.stat().st_size for p in HERE.iterdir() if p.is_file())
    print(f"data_samples/: {total / 1e6:.2f} MB in all")


if __name__ == "__main__":
    main()
