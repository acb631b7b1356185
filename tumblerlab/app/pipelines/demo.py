"""``tumbler demo``: the whole validation, end to end, on the bundled samples.

1. Track every sample X-ray recording (:func:`recordings`: three smooth-wall tracer
   runs and one rough-wall run) with :func:`tracking.track`, and measure the tracking
   error against the truth stored beside each (positions, and per-circulation drift
   and displacement). A wall's recordings are pooled into one case.
   The recordings are rendered by an independent renderer from simulated
   paths of the demo's own two scenes, run with other seeds
   (``data_samples/make_samples.py``).
2. Run the two simulations (the sample scene files, scaled down so that the
   demo finishes in minutes; see ``data_samples/README.md``) with
   :func:`sim.tumbler.run_scene`.
3. Split every path into circulations and write the comparison report with
   :func:`compare.load_circulations` and :func:`compare.build_report`, with a
   section that states the scale-down and its cost in accuracy, and the
   verdicts next to what the truth says they should be
   (:data:`EXPECTATIONS_FILE`, made by ``data_samples/make_expectations.py``):
   experiment against simulation should agree (the same scene); smooth against rough
   should differ where the truth resolves the difference at the demo's n, and cannot
   be decided where it does not.

The comparison takes its options through the same builders as ``tumbler compare``
(:mod:`tumblerlab.app.pipelines.options`, from :data:`DEMO_CIRCULATION` and
:data:`DEMO_REPORT`), and reads the track folder as the command does, so
``tumbler compare OUT/tracks -o REPORT`` with the flags of :func:`cli_equivalent`
writes the same numbers. The console's headline is the report's summary (one draw).

Tracking and simulation run as one queue of jobs (a recording to track, a scene to
simulate) in :attr:`DemoSettings.jobs` processes, two on a two-core machine, in the order
of :func:`job_queue`: on a cold Numba cache most of a recording's tracking time is the
tracker's compilation (45 of 51 CPU s for one 540-frame recording, 2026-12-18), so one
process compiles the engine and runs the longest simulation while the other compiles the
tracker once, tracks every recording and then runs the other simulation with the engine
from the cache. Every job is independent and single-threaded, so the results do not
depend on the order. Each job's wall and CPU time and each stage's wall time are printed.

The packages are used only through their public entry points and the track
files they write.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from tumblerlab.errors import TumblerError

__all__ = ["DemoSettings", "DemoResult", "find_samples", "recordings", "run_demo",
           "tracking_error", "read_expectations", "job_queue",
           "demo_report", "expected_verdicts", "expected_lines", "EXPECTATIONS_FILE",
           "EXPECTATIONS",
           "DEMO_CIRCULATION", "DEMO_REPORT", "cli_equivalent", "PAPER_COLLISION_TIME_S"]

#: The circulation options of the demo, keyed as ``tumbler compare``'s flags
#: (:data:`tumblerlab.app.pipelines.options.CIRCULATION`). X-ray tracks at 30 frames/s are
#: smoothed over 0.1 s (3 samples); the simulated beds of soft 8 mm beads rattle, so
#: fixed bed and flowing layer are told from position differences (over the 0.05 s
#: samples), not from the recorded velocities; and at 30 rpm the bed slips against the
#: smooth wall (its fixed bed turns slower than the wall, in stick-slip, and rattles), so a
#: fixed-bed sample may move up to 0.12 m/s (0.55 omega R) relative to the solid body, not
#: 0.2 omega R (with 0.09 m/s session 8's smooth recording's truth split into 4 complete
#: circulations and 2 with a missed start, with 0.12 m/s into 9).
DEMO_CIRCULATION = {"experiment_smoothing_s": 0.1, "use_recorded_velocity": False,
                    "bed_tolerance_m_s": 0.12}

#: What each comparison should say, derived from the truth by
#: ``data_samples/make_expectations.py`` (the truth paths behind the recordings and a
#: truth run per wall, through compare's block intervals): one row per comparison kind,
#: source and quantity, ``expected`` one of :data:`EXPECTATIONS`.
EXPECTATIONS_FILE = "expected_verdicts.csv"
#: The expectations, and the summary outcome that meets each: experiment against
#: simulation should agree; smooth against rough should differ where the truth resolves
#: the difference at the demo's n, and "cannot decide" (the interval holds 0: no
#: difference) where it does not; a difference with the truth's sign also meets "cannot
#: decide" where the truth's own interval excludes zero (:func:`_as_expected`).
EXPECTATIONS = {"agree": "agree", "differ": "differ", "cannot decide": "agree"}

#: The report options of the demo, keyed as ``tumbler compare``'s flags.
DEMO_REPORT = {"title": "tumblerlab demo: smooth and rough walls, X-ray samples and "
                        "scaled-down DEM"}

#: The reference paper's collision time [s] (d'Ortona et al. 2015).
PAPER_COLLISION_TIME_S = 1e-4


def cli_equivalent(tracks_dir, report_dir, report=None) -> str:
    """The ``tumbler compare`` command that writes the demo's comparison.

    ``report`` overrides entries of :data:`DEMO_REPORT` (as :func:`demo_report` takes them).
    """
    import shlex

    from tumblerlab.app.pipelines.options import CIRCULATION, REPORT, option_argv

    argv = ["tumbler", "compare", str(tracks_dir), "-o", str(report_dir),
            *option_argv(CIRCULATION, DEMO_CIRCULATION),
            *option_argv(REPORT, {**DEMO_REPORT, **(report or {})})]
    return shlex.join(argv)

WALLS = ("smooth", "rough")
#: The files of one recording ``n`` (``geometry_<n>.toml`` names it; its ``[case]`` table's
#: ``wall_kind`` says which wall): a wall may have several recordings (several tracer runs
#: of one case), pooled into one case by the comparison.
RECORDING_FILES = ("xray_{n}.tif", "xray_{n}_flat.tif", "xray_{n}_dark.tif", "geometry_{n}.toml",
                   "truth_{n}.h5", "truth_{n}_circulations.csv")
SCENE_FILE = "sim_{w}.toml"


@dataclass
class DemoSettings:
    """What the demo runs.

    Parameters
    ----------
    samples_dir : Path
        The bundled samples (``data_samples/``).
    sim_duration_s : float, optional
        Simulated rotation time [s] of each simulation (default: the scene's).
    settle_max_s : float, optional
        Upper bound on the settling time [s] (default: the scene's).
    threads : int, optional
        Engine threads.
    progress : bool
        Show progress bars.
    max_frames : int, optional
        Track only the first frames of each recording (a quick run; the whole
        recording by default).
    jobs : int, optional
        Processes for the queue of jobs (:func:`job_queue`): each recording, and each
        simulation, is one job (default: 2, or 1 on a one-core machine). With more than
        one, each simulation runs on one engine thread unless ``threads`` says
        otherwise, and the jobs show no progress bars.
    bed_track_fraction : float, optional
        Share of the bed whose paths the simulations write (default: the scenes').
    qa : bool
        Write the QA figure and movie of each wall's first recording.
    """

    samples_dir: Path
    sim_duration_s: float | None = None
    settle_max_s: float | None = None
    threads: int | None = None
    progress: bool = True
    max_frames: int | None = None
    jobs: int | None = None
    bed_track_fraction: float | None = None
    qa: bool = True

    def workers(self) -> int:
        """Processes per stage (see ``jobs``)."""
        import os

        if self.jobs is not None:
            return max(1, int(self.jobs))
        return min(2, os.cpu_count() or 1)


@dataclass
class DemoResult:
    """Paths and headline numbers of a demo run."""

    out_dir: Path
    report_html: Path
    tracking: pd.DataFrame
    headline: pd.DataFrame
    timings_s: dict = field(default_factory=dict)
    jobs_s: pd.DataFrame | None = None
    summary: object = None
    command: str = ""
    expected: pd.DataFrame | None = None

    def summary_lines(self) -> list[str]:
        lines = [f"report: {self.report_html}", "", "tracking error against the stored truth:"]
        for _, r in self.tracking.iterrows():
            lines.append(f"  {r['recording']:>8}: found {r['found']}/{r['frames']} frames; RMS "
                         f"x {r['rms_x_mm']:.2f} mm, y {r['rms_y_mm']:.2f} mm, z (depth) "
                         f"{r['rms_z_mm']:.2f} mm; {r['circulations_found']} complete "
                         f"circulations (truth {r['circulations_true']}); drift error "
                         f"{r['drift_rmse_mm']:.2f} mm over {r['circulations_matched']} matched")
        lines.append("")
        if self.summary is not None:                  # the report's own table, one draw
            lines += self.summary.console_lines()
        lines.append("")
        if self.expected is not None and len(self.expected):
            lines += expected_lines(self.expected) + [""]
        if self.command:
            lines += ["the same comparison from the command line:", f"  {self.command}", ""]
        if self.jobs_s is not None and len(self.jobs_s):
            lines.append("jobs, in the order they started: " + "; ".join(
                f"{r['job']} {r['wall_s']:.1f} s (CPU {r['cpu_s']:.1f} s, process "
                f"{r['process']})" for r in self.jobs_s.to_dict("records")))
        total = sum(self.timings_s.values())
        lines.append("time [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings_s.items())
                     + f"; total {total:.1f}")
        return lines


def recordings(samples_dir) -> dict:
    """The sample recordings of a folder: name -> wall kind, in name order.

    A recording ``n`` is a ``geometry_<n>.toml`` whose ``[case]`` table names
    ``wall_kind``; its other files are :data:`RECORDING_FILES`.
    """
    from tumblerlab.config import read_toml

    out = {}
    for geo in sorted(Path(samples_dir).glob("geometry_*.toml")):
        wall = read_toml(geo, "sample geometry")[1].get("case", {}).get("wall_kind")
        if wall in WALLS:
            out[geo.stem[len("geometry_"):]] = wall
    return out


def _missing(folder: Path) -> list:
    """The sample files ``folder`` lacks (every recording's, a scene and a recording per wall)."""
    if not folder.is_dir():
        return [str(folder / SCENE_FILE.format(w=WALLS[0]))]
    recs = recordings(folder)
    missing = [str(folder / f.format(n=n)) for n in recs for f in RECORDING_FILES
               if not (folder / f.format(n=n)).is_file()]
    missing += [str(folder / SCENE_FILE.format(w=w)) for w in WALLS
                if not (folder / SCENE_FILE.format(w=w)).is_file()]
    if not (folder / EXPECTATIONS_FILE).is_file():
        missing.append(str(folder / EXPECTATIONS_FILE))
    missing += [str(folder / f"geometry_<name>.toml with wall_kind = \"{w}\"") for w in WALLS
                if w not in recs.values()]
    return missing


def find_samples(samples_dir=None) -> Path:
    """The samples folder: the one given, else ``./data_samples``, else the source tree's."""
    candidates = [Path(samples_dir)] if samples_dir else [
        Path.cwd() / "data_samples", Path(__file__).resolve().parents[2] / "data_samples"]
    for cand in candidates:
        if not _missing(cand):
            return cand
    missing = _missing(candidates[0])
    raise TumblerError(f"sample files not found (looked in {', '.join(map(str, candidates))}; "
                       f"missing e.g. {missing[0]}); run from the repository root or give "
                       f"--samples DIR")


def tracking_error(tracked, truth, tracked_circ=None, truth_circ=None) -> dict:
    """RMS error [m] of a tracked path against the truth, matched by sample time.

    Parameters
    ----------
    tracked, truth : pandas.DataFrame
        Track samples (``t``, ``x``, ``y``, ``z``); lost samples (NaN) are skipped.
    tracked_circ, truth_circ : pandas.DataFrame, optional
        Complete circulations (``start_time_s``, ``drift_m``, ``displacement_m``);
        each truth circulation is matched to the tracked one starting nearest in
        time (within a quarter period).
    """
    t_true = truth["t"].to_numpy()
    idx = np.clip(np.searchsorted(t_true, tracked["t"].to_numpy()), 0, len(t_true) - 1)
    dt = np.abs(t_true[idx] - tracked["t"].to_numpy())
    ok = np.isfinite(tracked["x"].to_numpy()) & (dt < 1e-6)
    out = {"found": int(np.isfinite(tracked["x"].to_numpy()).sum()), "frames": len(tracked)}
    for c in "xyz":
        d = tracked[c].to_numpy()[ok] - truth[c].to_numpy()[idx[ok]]
        out[f"rms_{c}_m"] = float(np.sqrt(np.mean(d ** 2))) if d.size else math.nan
        out[f"bias_{c}_m"] = float(np.mean(d)) if d.size else math.nan
    out.update(drift_rmse_m=math.nan, displacement_rmse_m=math.nan, circulations_matched=0)
    if tracked_circ is not None and truth_circ is not None and len(tracked_circ) and len(truth_circ):
        period = float(np.median(truth_circ["period_s"]))
        starts = tracked_circ["start_time_s"].to_numpy()
        d_drift, d_disp = [], []
        for _, row in truth_circ.iterrows():
            k = int(np.argmin(np.abs(starts - row["start_time_s"])))
            if abs(starts[k] - row["start_time_s"]) < 0.25 * period:
                d_drift.append(tracked_circ["drift_m"].iloc[k] - row["drift_m"])
                d_disp.append(tracked_circ["displacement_m"].iloc[k] - row["displacement_m"])
        if d_drift:
            out["drift_rmse_m"] = float(np.sqrt(np.mean(np.square(d_drift))))
            out["displacement_rmse_m"] = float(np.sqrt(np.mean(np.square(d_disp))))
            out["circulations_matched"] = len(d_drift)
    return out


def _first_frames(stack: Path, n: int, out: Path) -> Path:
    """The first ``n`` frames of ``stack`` as a TIFF ``out`` (description kept)."""
    import tifffile

    with tifffile.TiffFile(stack) as tif:
        frames = np.stack([p.asarray() for p in tif.pages[:n]])
        rate = (tif.shaped_metadata or [{}])[0].get("frame_rate_hz")
    tifffile.imwrite(out, frames, metadata={"frame_rate_hz": rate} if rate else None,
                     photometric="minisblack")
    return out


def _map(fn, jobs: list, workers: int) -> list:
    """``[fn(j) for j in jobs]``, in ``workers`` processes (spawned) when more than one."""
    workers = min(workers, len(jobs))
    if workers <= 1:
        return [fn(j) for j in jobs]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(pool.map(fn, jobs))


def _track_one(job: dict) -> dict:
    """Track one recording (a ``track`` job of :func:`job_queue`)."""
    from tracking import track

    res = track(job["stack"], job["geometry"], job["out"], qa_dir=job["qa_dir"],
                flat=job["flat"], dark=job["dark"], progress=job["progress"])
    return {"path": Path(res.path), "frames_per_s": res.frames_per_s}


def _track_jobs(samples: Path, tracks_dir: Path, settings: DemoSettings, log) -> list:
    """One ``track`` job per recording of ``samples``, in name order."""
    jobs, with_qa = [], set()
    for name, wall in recordings(samples).items():
        stack = samples / f"xray_{name}.tif"
        if settings.max_frames:
            work = tracks_dir.parent / "recordings"
            work.mkdir(exist_ok=True)
            stack = _first_frames(stack, settings.max_frames, work / stack.name)
        log(f"[track] {name} ({wall} wall): {stack.name}" + (
            f" (first {settings.max_frames} frames)" if settings.max_frames else ""))
        jobs.append({"kind": "track", "name": name, "wall": wall, "stack": stack,
                     "geometry": samples / f"geometry_{name}.toml",
                     "out": tracks_dir / f"experiment_{name}.h5",
                     # QA figure and movie of each wall's first recording (a movie costs
                     # as much as tracking 60 frames)
                     "qa_dir": None if wall in with_qa or not settings.qa
                     else tracks_dir / f"qa_{name}",
                     "flat": samples / f"xray_{name}_flat.tif",
                     "dark": samples / f"xray_{name}_dark.tif",
                     "progress": settings.progress and settings.workers() == 1})
        with_qa.add(wall)
    return jobs


def _simulate_one(job: dict):
    """Run one of the demo's simulations (a ``sim`` job of :func:`job_queue`)."""
    from types import SimpleNamespace

    from sim.tumbler import run_scene

    scene = _job_scene(job)
    path = job["out"]
    for stale in (path, Path(str(path) + ".checkpoint")):
        stale.unlink(missing_ok=True)
    res = run_scene(scene, path, duration_s=job["rotation_s"], threads=job["threads"],
                    progress=job["progress"])
    return scene, SimpleNamespace(results=dict(res.results), time_s=res.time_s)


def _job_scene(job: dict):
    """The scene of a ``sim`` job, with the settings' settling bound and tagged share."""
    from sim.scene import load_scene

    scene = load_scene(job["scene"])
    if job["settle_max_s"] is not None:
        scene.settle.max_duration_s = min(scene.settle.max_duration_s, job["settle_max_s"])
    if job["bed_track_fraction"] is not None:
        scene.output.bed_track_fraction = float(job["bed_track_fraction"])
    return scene


def _sim_jobs(samples: Path, tracks_dir: Path, settings: DemoSettings, log) -> list:
    """One ``sim`` job per wall's scene, with its rotation time [s] (``rotation_s``)."""
    from tumblerlab.config import read_toml

    workers = settings.workers()
    threads = settings.threads if settings.threads is not None else (1 if workers > 1
                                                                      else None)
    jobs = []
    for wall in WALLS:
        job = {"kind": "sim", "name": wall, "wall": wall,
               "scene": samples / SCENE_FILE.format(w=wall),
               "settle_max_s": settings.settle_max_s,
               "bed_track_fraction": settings.bed_track_fraction,
               "out": tracks_dir / f"simulation_{wall}.h5", "threads": threads,
               "progress": settings.progress and workers == 1}
        # from the file, not load_scene: resolving "auto" runs the collision probe, which
        # would compile the engine here, before the queue starts
        given = read_toml(job["scene"], "scene file")[1].get("time", {}).get("duration_s")
        job["rotation_s"] = settings.sim_duration_s or (
            float(given) if given is not None else _job_scene(job).time.duration_s)
        log(f"[sim] {wall}: {SCENE_FILE.format(w=wall)}, {job['rotation_s']:g} s of rotation")
        jobs.append(job)
    return jobs


def job_queue(track_jobs: list, sim_jobs: list) -> list:
    """The order in which the demo's processes take their jobs.

    The simulation of the longest rotation first, then every recording but the last (in
    the order given), then the other simulations, then the last recording. With two
    processes on a cold Numba cache, one compiles the engine (about 6 CPU s) and runs the
    long simulation while the other compiles the tracker once (about 44 CPU s), tracks
    the recordings and runs the other simulation with the engine from the cache the first
    wrote; the last recording (about 5 CPU s once compiled) goes to whichever process is
    free first. No kernel is compiled twice, and every job is independent of the others.
    """
    sims = sorted(sim_jobs, key=lambda j: -j["rotation_s"])    # stable: WALLS order on ties
    tracks = list(track_jobs)
    if not sims:
        return tracks
    return sims[:1] + tracks[:-1] + sims[1:] + tracks[-1:]


def _run_job(job: dict) -> dict:
    """Run one job of :func:`job_queue`; its result, wall and CPU time [s] and process id."""
    import os

    wall0, cpu0 = time.perf_counter(), time.process_time()
    result = (_track_one if job["kind"] == "track" else _simulate_one)(job)
    return {"result": result, "wall_s": time.perf_counter() - wall0,
            "cpu_s": time.process_time() - cpu0, "pid": os.getpid()}


def _run_queue(samples: Path, tracks_dir: Path, settings: DemoSettings, log) -> tuple:
    """Track every recording and run both scenes in one queue (:func:`job_queue`).

    Returns ``(tracked, sims, jobs)``: recording -> (wall, :func:`_track_one`'s result),
    wall -> (scene, run summary), and a table of the jobs (``job``, ``wall_s``,
    ``cpu_s``, ``process``: 1, 2, ... in the order the processes first appear).
    """
    queue = job_queue(_track_jobs(samples, tracks_dir, settings, log),
                      _sim_jobs(samples, tracks_dir, settings, log))
    done = _map(_run_job, queue, settings.workers())
    pids = {}
    for d in done:
        pids.setdefault(d["pid"], len(pids) + 1)
    jobs = pd.DataFrame([{"job": f"{j['kind']} {j['name']}", "wall_s": d["wall_s"],
                          "cpu_s": d["cpu_s"], "process": pids[d["pid"]]}
                         for j, d in zip(queue, done)])
    tracked = {j["name"]: (j["wall"], d["result"]) for j, d in zip(queue, done)
               if j["kind"] == "track"}
    tracked = {name: tracked[name] for name in recordings(samples) if name in tracked}
    sims = {j["wall"]: d["result"] for j, d in zip(queue, done) if j["kind"] == "sim"}
    return tracked, {w: sims[w] for w in WALLS}, jobs


def _scale_down_section(samples: Path, sims) -> tuple:
    """The report section (title, text, table) that states the scale-down and its cost."""
    rows = []
    for wall, (scene, res) in sims.items():
        rows.append({"wall": wall, "tumbler radius (mm)": f"{scene.tumbler.radius_m * 1e3:g}",
                     "bed bead d (mm)": f"{scene.bed.diameter_m * 1e3:g}",
                     "wall bead d (mm)": f"{scene.wall_particle_diameter_m * 1e3:g}",
                     "bed particles": res.results.get("n_bed", "?"),
                     "collision time (s)": f"{scene.contact.collision_time_s:g}",
                     "time step (s)": f"{scene.dt_s:.3g}",
                     "omega (rad/s)": f"{scene.tumbler.omega_rad_s:.3g}",
                     "omega (rpm)": f"{scene.tumbler.omega_rad_s * 60 / (2 * math.pi):.3g}",
                     "Froude number": f"{scene.tumbler.omega_rad_s ** 2 * scene.tumbler.radius_m / 9.81:.2g}",
                     "rotation simulated (s)": f"{res.time_s:g}"})
    t_c = {scene.contact.collision_time_s for scene, _ in sims.values()}
    ratio = " or ".join(f"{t / PAPER_COLLISION_TIME_S:.3g}" for t in sorted(t_c))
    scene = next(iter(sims.values()))[0]
    d_ratio = scene.tumbler.radius_m * 2 / scene.bed.diameter_m
    rotation = " and ".join(f"{res.time_s:g} s ({wall})" for wall, (_, res) in sims.items())
    tagged = scene.output.bed_track_fraction
    text = (
        "The paper's experiment (d'Ortona et al. 2015) turns a 14 cm sphere 30 % full of 2 mm "
        "glass beads at 6.5 rpm. To finish in minutes on two cores, the demo's two scenes "
        "keep the tumbler and the fill but use 8 mm beads, 30 rpm (a circulation in about "
        "2 s instead of 5) and softer contacts (table); the sample recordings are rendered "
        "from runs of these same scenes with other seeds, so experiment and simulation are "
        "at one scale here. Costs in accuracy against the paper: (1) D/d = "
        f"{d_ratio:.3g} instead of 70, and the paper's Fig. 22 shows that smooth-minus-rough "
        "differences grow with particle size; (2) a Froude number of 0.07 instead of 0.003: "
        "a faster, more curved flowing layer; (3) a collision time "
        f"{ratio} times the paper's {PAPER_COLLISION_TIME_S:g} s makes overlaps about "
        f"{ratio} times larger (still a few per cent of d) and changes the free-surface "
        "angle and circulation period by amounts that `tumbler study` measures; (4) the "
        f"demo's simulations rotate {rotation} from a freshly settled bed, the spin-up "
        f"included, with {tagged:g} of the bed tagged, so their intervals rest on few time "
        "blocks of two periods (the smooth wall's, with its longer periods, rotates longer; "
        "the table of cases gives how many blocks), where the "
        "recordings' runs rotate for 19 s (smooth, three tracers) and 25 s (rough); (5) "
        "the rough wall's particles are at the scene's "
        "bound of 6 mm. The demo therefore shows that the tool chain recovers a known flow "
        "from X-ray recordings, not that the simulation reproduces the paper's experiment; "
        "that validation is bench/validate_paper.py.")
    return ("Scale-down of the demo simulations", text, pd.DataFrame(rows))


#: The demo's own caveat, first in the report's list.
DEMO_CAVEAT = (
    "This is not a validation against a laboratory. The sample recordings are rendered by "
    "an independent renderer (tests/xray_truth.py: every bead of a simulated bed, "
    "frame-long exposures, scatter, noise) from simulated tracer paths of the demo's own two "
    "scenes, run with other seeds (data_samples/README.md). So experiment against "
    "simulation should agree, and smooth against rough should differ where the truth "
    "behind the samples resolves the difference at the demo's number of circulations "
    "(see 'Verdicts against the truth': at this scale the walls' drifts hardly differ, "
    "and the demo's few time blocks cannot decide most differences); a verdict against "
    "that expectation points at the tool chain (tracking, circulation splitting, "
    "statistics), not at the physics. Both are scaled down from the paper's experiment "
    "(8 mm beads, 30 rpm).")


def read_expectations(samples_dir) -> pd.DataFrame:
    """The expectations table of a samples folder (:data:`EXPECTATIONS_FILE`).

    One row per ``kind`` ("smooth - rough", "experiment - simulation"), ``source``
    ("experiment", "simulation"; "both" for experiment against simulation) and
    ``quantity``: ``expected`` (a key of :data:`EXPECTATIONS`), ``truth_difference``
    (SI), ``decides_at`` (the n that would decide) and ``why`` (the evidence).
    """
    path = Path(samples_dir) / EXPECTATIONS_FILE
    try:
        table = pd.read_csv(path, comment="#")
    except (OSError, pd.errors.ParserError) as exc:
        raise TumblerError(f"{path}: cannot read the expected verdicts ({exc})") from None
    need = {"kind", "source", "quantity", "expected", "truth_difference", "decides_at", "why"}
    if not need <= set(table.columns):
        raise TumblerError(f"{path}: expected columns {', '.join(sorted(need))}; missing "
                           f"{', '.join(sorted(need - set(table.columns)))}")
    bad = sorted(set(table["expected"]) - set(EXPECTATIONS))
    if bad:
        raise TumblerError(f"{path}: field 'expected' is {bad[0]!r}; expected one of "
                           f"{', '.join(EXPECTATIONS)}")
    return table.fillna({"decides_at": "", "why": ""})


def _outcome(verdict: str) -> str:
    """A summary verdict in one word: ``agree``, ``differ`` or ``too few``."""
    if verdict.startswith("too few"):
        return "too few"
    return "agree" if verdict in ("agree", "no difference") else "differ"


def _pair_source(kind: str, short: str, sources: dict) -> str:
    return "both" if kind == "experiment - simulation" else sources.get(short, "")


def _expected_words(row: dict) -> str:
    """The expectation in words: ``cannot decide`` names the n that would decide."""
    pw = row.get("demo_power", math.nan)
    power = f"power {pw:.2f}; " if isinstance(pw, float) and math.isfinite(pw) else ""
    if row["expected"] == "cannot decide":
        at = f"decides at {row['decides_at']}" if row["decides_at"] else ""
        inner = (power + at).strip("; ")
        return "cannot decide at this n" + (f" ({inner})" if inner else "")
    if row["expected"] == "differ" and power:
        return f"differ ({power.strip('; ')})"
    return row["expected"]


def _truth_resolved(row: dict) -> bool:
    """Whether the truth's own 95 % interval of the difference excludes zero."""
    lo, hi = row.get("truth_ci_low", math.nan), row.get("truth_ci_high", math.nan)
    return bool(np.isfinite(lo) and np.isfinite(hi) and (lo > 0.0 or hi < 0.0))


def _as_expected(outcome: str, row: dict, got_sign: float) -> str:
    """``yes`` when the outcome is what ``row`` (an expectation) predicts.

    "cannot decide" (power below 80 % at the demo's n) is met by no difference, and
    also by a difference with the truth's sign when the truth itself resolves one (the
    demo then found, with less power, what is there); "differ" only with the truth's sign.
    """
    expected = row["expected"]
    truth_sign = np.sign(row["truth_difference"])
    if outcome == "too few":
        return "no verdict"
    if expected == "cannot decide" and outcome == "differ":
        return "yes" if _truth_resolved(row) and got_sign == truth_sign else "no"
    if expected not in EXPECTATIONS or outcome != EXPECTATIONS[expected]:
        return "no"
    if expected == "differ" and got_sign != truth_sign:
        return "no"                                     # differs, the other way round
    return "yes"


def expected_verdicts(summary, expectations: pd.DataFrame) -> pd.DataFrame:
    """The summary's verdicts next to what the truth says they should be.

    Parameters
    ----------
    summary : compare.summary.Summary
    expectations : pandas.DataFrame
        :func:`read_expectations`.

    Returns
    -------
    pandas.DataFrame
        One row per compared pair and quantity: ``kind``, ``short_a``, ``short_b``,
        ``quantity``, ``verdict`` (the summary's words), ``outcome`` (``agree``,
        ``differ`` or ``too few``), ``expected`` (a key of :data:`EXPECTATIONS`, "" where
        the table has none), ``expected_words``, ``why`` and ``as_expected`` ("yes",
        "no", or "no verdict" for too few circulations). A match is only the outcome
        :data:`EXPECTATIONS` gives ("cannot decide" is met by no difference, or by a
        difference with the truth's sign where the truth's interval excludes zero), and
        a "differ" only with the truth's sign.
    """
    comp = summary.comparisons
    cols = ["kind", "short_a", "short_b", "quantity", "verdict", "outcome", "expected",
            "expected_words", "why", "as_expected"]
    if comp is None or not len(comp):
        return pd.DataFrame(columns=cols)
    sources = dict(zip(summary.cases["short"], summary.cases["source"]))
    table = expectations.set_index(["kind", "source", "quantity"])
    rows = []
    for r in comp.to_dict("records"):
        key = (r["kind"], _pair_source(r["kind"], r["short_a"], sources), r["quantity"])
        e = table.loc[key].to_dict() if key in table.index else {
            "expected": "", "decides_at": "", "why": "", "truth_difference": math.nan}
        outcome = _outcome(r["verdict"])
        rows.append({**{k: r[k] for k in cols[:5]}, "outcome": outcome,
                     "expected": e["expected"],
                     "expected_words": _expected_words(e) if e["expected"] else "none given",
                     "why": e["why"],
                     "as_expected": _as_expected(outcome, e,
                                                 np.sign(r.get("difference", math.nan)))})
    return pd.DataFrame(rows, columns=cols)


def expected_lines(expected: pd.DataFrame) -> list[str]:
    """Console lines: each verdict, what the truth says it should be, and whether it is."""
    from compare.summary import SUMMARY_QUANTITIES

    lines = ["verdicts against the truth (expected -> got):"]
    for (kind, a, b), group in expected.groupby(["kind", "short_a", "short_b"], sort=False):
        lines.append(f"  {a} vs {b} ({kind}):")
        for r in group.to_dict("records"):
            lines.append(f"    {SUMMARY_QUANTITIES[r['quantity']][0]:<12} expected "
                         f"{r['expected_words']} -> got {r['verdict']}: {r['as_expected']}")
    counts = expected["as_expected"].value_counts()
    lines.append(f"  as expected: {counts.get('yes', 0)} of {len(expected)}; against it: "
                 f"{counts.get('no', 0)}; no verdict (too few): {counts.get('no verdict', 0)}")
    return lines


def _expected_section(expected: pd.DataFrame) -> tuple:
    """The report section (title, text, table) of the verdicts against the truth."""
    from compare.summary import SUMMARY_QUANTITIES

    table = expected.assign(quantity=expected["quantity"].map(
        lambda q: SUMMARY_QUANTITIES[q][0]))
    table = table.rename(columns={"short_a": "a", "short_b": "b", "expected_words":
                                  "expected", "verdict": "got", "as_expected": "as expected",
                                  "why": "evidence"})
    table = table[["a", "b", "quantity", "expected", "got", "as expected", "evidence"]]
    text = ("What each comparison should say is derived from the truth, not assumed "
            f"(data_samples/{EXPECTATIONS_FILE}, made by data_samples/make_expectations.py): "
            "experiment against simulation should agree (the recordings are the demo's "
            "scenes with other seeds); smooth against rough should differ where the "
            "truth's difference would be resolved (80 % power) at the demo's n: for the "
            "recordings, the standard error of the true paths behind them; for the "
            "simulations, a truth run per wall scaled to the demo's rotation time. Where "
            "it would not, the expectation is 'cannot decide at this n', with the n that "
            "would decide: met by no difference, and by a difference with the truth's sign "
            "where the truth's own interval excludes zero (found with less than 80 % "
            "power). A 'differ' counts only with the truth's sign.")
    return ("Verdicts against the truth", text, table)


def _headline(summary) -> pd.DataFrame:
    """The report summary's per-case rows in mm (the same draw as the report's table)."""
    rows = []
    for r in summary.cases.to_dict("records"):
        rows.append({"case": r["case"], "short": r["short"], "source": r["source"],
                     "wall_kind": r["wall_kind"], "n": int(r["n"]),
                     "interval": r["drift_m_method"],
                     "drift_mm": 1e3 * r["drift_m"], "drift_lo_mm": 1e3 * r["drift_m_low"],
                     "drift_hi_mm": 1e3 * r["drift_m_high"],
                     "displacement_mm": 1e3 * r["displacement_m"],
                     "displacement_lo_mm": 1e3 * r["displacement_m_low"],
                     "displacement_hi_mm": 1e3 * r["displacement_m_high"],
                     "period_s": r["period_s"], "period_lo_s": r["period_s_low"],
                     "period_hi_s": r["period_s_high"]})
    return pd.DataFrame(rows)


def run_demo(out_dir, settings: DemoSettings, log=print) -> DemoResult:
    """Run the demo into ``out_dir``; return its paths and headline numbers."""
    from compare import track_circulations
    from tumblerlab.app.pipelines.options import circulation_options
    from tumblerlab.trackfile import read_track

    out = Path(out_dir)
    tracks_dir = out / "tracks"
    tracks_dir.mkdir(parents=True, exist_ok=True)
    samples = settings.samples_dir
    timings = {}

    options, experiment_options = circulation_options(DEMO_CIRCULATION, "demo options")
    t0 = time.perf_counter()
    tracked, sims, jobs = _run_queue(samples, tracks_dir, settings, log)
    timings["tracking and simulation"] = time.perf_counter() - t0
    for r in jobs.to_dict("records"):
        log(f"[{r['job'].split()[0]}] {r['job'].split()[1]}: {r['wall_s']:.1f} s "
            f"(CPU {r['cpu_s']:.1f} s, process {r['process']})")
    log(f"[track, sim] done in {timings['tracking and simulation']:.1f} s")

    t0 = time.perf_counter()
    log("[compare] circulations and report")
    rows = []
    for name, (wall, res) in tracked.items():
        exp_track = read_track(res["path"], "tracer")
        truth = read_track(samples / f"truth_{name}.h5")
        truth_circ = pd.read_csv(samples / f"truth_{name}_circulations.csv")
        truth_circ = truth_circ[truth_circ["status"] == "complete"]
        circ = track_circulations(exp_track, experiment_options).table
        circ = circ[circ["status"] == "complete"]
        err = tracking_error(exp_track.data, truth.data, circ, truth_circ)
        rows.append({"recording": name, "wall": wall, "found": err["found"],
                     "frames": err["frames"], "circulations_found": len(circ),
                     "circulations_true": len(truth_circ),
                     **{f"rms_{c}_mm": 1e3 * err[f"rms_{c}_m"] for c in "xyz"},
                     **{f"bias_{c}_mm": 1e3 * err[f"bias_{c}_m"] for c in "xyz"},
                     "drift_rmse_mm": 1e3 * err["drift_rmse_m"],
                     "displacement_rmse_mm": 1e3 * err["displacement_rmse_m"],
                     "circulations_matched": err["circulations_matched"],
                     "frames_per_s": res["frames_per_s"]})
    tracking_table = pd.DataFrame(rows)
    tracking_table.to_csv(out / "tracking_error.csv", index=False, float_format="%.6g")
    expectations = read_expectations(samples)
    report = demo_report(tracks_dir, out / "report", caveats=(DEMO_CAVEAT,), appendix=(
        _tracking_section(tracking_table), _scale_down_section(samples, sims)),
        expected=expectations)
    expected = expected_verdicts(report.summary, expectations)
    expected.to_csv(out / "expected_verdicts.csv", index=False)
    headline = _headline(report.summary)
    headline.to_csv(out / "headline.csv", index=False, float_format="%.6g")
    timings["compare"] = time.perf_counter() - t0
    log(f"[compare] done in {timings['compare']:.1f} s")
    command = cli_equivalent(tracks_dir, out / "report-cli")
    (out / "demo_summary.json").write_text(json.dumps({
        "tracking": tracking_table.to_dict(orient="records"),
        "headline": headline.to_dict(orient="records"),
        "expected_verdicts": expected.to_dict(orient="records"), "timings_s": timings,
        "jobs": jobs.to_dict(orient="records"), "command": command}, indent=2,
        default=float) + "\n")
    html = report.directory / "report.html"
    return DemoResult(out_dir=out, report_html=html, tracking=tracking_table, headline=headline,
                      timings_s=timings, jobs_s=jobs, summary=report.summary,
                      command=command, expected=expected)


def demo_report(tracks_dir, report_dir, *, caveats=(), appendix=(), expected=None,
                report=None):
    """The demo's comparison of the track files in ``tracks_dir``: a ``ReportResult``.

    Options from :data:`DEMO_CIRCULATION` and :data:`DEMO_REPORT` through the builders
    ``tumbler compare`` uses, the folder read as the command reads it: the command of
    :func:`cli_equivalent` writes the same numbers (without ``caveats``, ``appendix``).
    ``expected`` (a :func:`read_expectations` table) adds the section of the verdicts
    against the truth first among the appendix sections. ``report`` overrides entries of
    :data:`DEMO_REPORT` (keyed as ``tumbler compare``'s flags, e.g. ``n_resamples``);
    give :func:`cli_equivalent` the same.
    """
    from compare import build_report, load_circulations
    from tumblerlab.app.pipelines.options import circulation_options, report_options

    options, experiment_options = circulation_options(DEMO_CIRCULATION, "demo options")
    ropts = report_options({**DEMO_REPORT, **(report or {})})
    data = load_circulations([tracks_dir], options, experiment_options=experiment_options,
                             segments_per_case=ropts.segments_per_case, rng=ropts.seed)
    if expected is not None:
        appendix = (_expected_section(expected_verdicts(_summary(data, ropts), expected)),
                    *appendix)
    ropts = dataclasses.replace(ropts, caveats=tuple(caveats), appendix=tuple(appendix))
    return build_report(data, report_dir, ropts)


def _summary(data, ropts):
    """The summary :func:`compare.build_report` computes (same selection, seed, draw)."""
    from compare.stats import pair_cases
    from compare.summary import summarize

    circ = data.circulations
    selected = ropts.start_selection.select(circ[circ["status"] == "complete"]) \
        if len(circ) else circ
    return summarize(selected, data.metadata, pair_cases(data.metadata),
                     confidence=ropts.confidence, n_resamples=ropts.n_resamples,
                     seed=ropts.seed, minimum=ropts.min_circulations)


def _tracking_section(tracking_table: pd.DataFrame) -> tuple:
    """The report section (title, text, table) of the tracking error against the truth."""
    table = tracking_table[["recording", "wall", "found", "frames", "rms_x_mm", "rms_y_mm",
                            "rms_z_mm", "circulations_found", "circulations_true",
                            "drift_rmse_mm", "displacement_rmse_mm", "circulations_matched"]]
    table = table.rename(columns={
        "circulations_found": "complete circulations", "circulations_true": "in the truth",
        "rms_x_mm": "RMS x (mm)", "rms_y_mm": "RMS y (mm)", "rms_z_mm": "RMS z, depth (mm)",
        "drift_rmse_mm": "drift RMS error (mm)",
        "displacement_rmse_mm": "displacement RMS error (mm)",
        "circulations_matched": "circulations matched"})
    return ("Tracking error against the stored truth",
            "One row per recording (a wall's recordings are pooled into one case). Positions "
            "matched by sample time; drift and displacement matched per circulation (a true "
            "complete circulation to the tracked one starting nearest it, within a quarter "
            "period).", table)
