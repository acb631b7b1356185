"""Driving a run: the loop over the engine, its triggered writers, checkpoints and resume.

Loop order of :class:`Run` (all schedules in whole time steps)::

    lock OUT (OUT.lock: pid, host); a second writer is refused
    if resuming: load the checkpoint (engine state + RunState), check the scene,
                 cut the output back to the checkpoint's counts
    if continuing from another checkpoint (a new part): load and check it as for a
                 resume, create OUT (atomically) as the run's next part, starting at
                 the checkpoint's step; its provenance names the checkpoint's SHA-256
    else:        build the bed (sim.build), then create OUT (atomically)
    for phase in (settle, rotate):
        operations = the phase's triggered writers (and the settling test)
        repeat
            step = min(next firing of any trigger, next chunk boundary, phase end)
            engine.run(to step)
            call every operation whose trigger fires at step
            (the settling test also at the end of settling; it ends the phase)
            stop on SIGINT / SIGTERM (checkpoint, status "interrupted")
            checkpoint when [checkpoint] interval_wall_s of wall time passed
        settle -> rotate: measure the fill, place the tracers, number the particles,
                  build the rotating engine at t = 0, sample step 0, checkpoint
    END  error estimate, final checkpoint (``--resume --duration`` extends the run)

Settling: the settling test on ``Periodic([settle] check_interval_s)``, diagnostics on
``Periodic([output] diagnostics_interval_s)`` if ``record_settling``. Rotating: tracer
paths, bed-particle paths, snapshots and diagnostics, each on ``Periodic`` of its
``[output]`` interval. The engine is also stopped every ``CHUNK_PARTICLE_STEPS / N``
steps so that a signal is honoured within about a second. These steps depend only on
the scene, so a resumed run makes the same sequence of engine calls as an uninterrupted
one and, at the same thread count, reproduces it bit for bit.

Parts: a run continued with :meth:`Run.continue_from` is split into output files
(parts 1, 2, ...), each holding the samples after the checkpoint it started from;
:func:`sim.output.join_parts` stitches them into one run file, equal to the unsplit
run's at the same thread count on one machine.

Failures end in one line (:class:`~tumblerlab.errors.TumblerError`): an engine
instability is restated in the scene's keys (:func:`explain_instability`); a failed
write (disk full) names the last good checkpoint.
"""

from __future__ import annotations

import math
import re
import signal
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError
from tumblerlab.outputs import OutputWriteError, write_error

from . import build
from .checkpoint import checkpoint_path, file_sha256, load_checkpoint, save_checkpoint
from .fill import draw_diameters, measure_fill, settle_time_floor_s
from .observables import SteadyDetector
from .output import BED_CHUNK_SAMPLES, RunOutput, provenance
from .scene import Scene, parse_scene, scene_to_toml, time_step_limit_s
from .state import RunState
from .triggers import Periodic, interval_steps
from .writers import DiagnosticsWriter, Now, PathWriter, SettleTest, SnapshotWriter, \
    bed_rms_speed_m_s

__all__ = ["CHUNK_PARTICLE_STEPS", "RunResult", "Run", "explain_instability", "RunEstimate",
           "estimate_run", "lattice_bed", "PROBE_STEPS"]

#: Steps of the timed probe of :func:`estimate_run` (after :data:`PROBE_WARMUP_STEPS`).
PROBE_STEPS = 200
#: Steps run before the probe's clock starts (kernel compilation or cache load, first
#: neighbour list).
PROBE_WARMUP_STEPS = 10

#: HDF5 chunk along time of a part continued from a checkpoint [samples] (the floor of
#: :meth:`sim.output.RunOutput.add_track_set`; 3.2 s of a bed track at 20 Hz).
PART_CHUNK_SAMPLES = BED_CHUNK_SAMPLES

#: Particle-steps per chunk of ``Engine.run``: bounds the delay before a
#: signal is honoured (about a second at 10 million particle-steps per second).
CHUNK_PARTICLE_STEPS = 10_000_000


@dataclass
class RunResult:
    """What a run did.

    Attributes
    ----------
    status : {"finished", "interrupted"}
    time_s : float
        Simulated rotation time reached [s] (0 while settling).
    results : dict
        The summary stored in ``/sim`` of the output.
    warnings : list of str
        Results that may not serve (the bed did not settle, no tracer), also in
        ``results["warnings"]``.
    """

    status: str
    time_s: float
    results: dict
    warnings: list = field(default_factory=list)


class _Signals:
    """Turns SIGINT/SIGTERM into a flag the loop checks between chunks."""

    def __init__(self):
        self.caught = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame):
        self.caught = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Run:
    """One run of a scene into an output file: the phases, the writers, the checkpoints.

    Parameters
    ----------
    scene : Scene
        Not modified.
    output_path : Path
        The run's HDF5 output; ``OUTPUT.checkpoint`` beside it.
    threads : int or None
        Engine threads.
    progress : bool
        Show tqdm progress bars.
    api : namespace
        Engine classes (:func:`sim.build.engine_api`).
    stop_after_wall_s : float, optional
        Behave as if interrupted after this much wall time (tests).
    on_warning : callable, optional
        Called with each warning line as it arises.
    took_over : str, optional
        The dead writer whose stale lock this run took over (noted in the results).
    """

    def __init__(self, scene: Scene, output_path: Path, threads, progress, api,
                 stop_after_wall_s=None, on_warning=None, took_over=None):
        self.scene = scene
        self.out_path = Path(output_path)
        self.ckpt_path = checkpoint_path(self.out_path)
        self.threads = threads
        self.progress = progress
        self.api = api
        self.stop_after = stop_after_wall_s
        self.on_warning = on_warning
        self.took_over = took_over
        self.dt = scene.dt_s
        self.law = build.make_contact_law(scene, api)
        self.centres = None
        self.results: dict = {}
        self.state: RunState | None = None
        self.engine = None
        self.out: RunOutput | None = None
        self.signals = None
        self.steady = None
        self.last_good = None   # (phase, step, time_s) of the last checkpoint written
        self.wall_t0 = time.perf_counter()
        self.wall_before_s = 0.0
        self.last_ckpt_wall = self.wall_t0

    # -------------------------------------------------------------- entry points
    def start(self) -> RunResult:
        """Build the bed, create the output, settle, rotate."""
        sc = self.scene
        rng = np.random.default_rng(sc.seed)
        bed = build.initial_bed(sc, rng)
        walls = self._walls(0.0)
        self.results.update({
            "n_bed_nominal": bed.n_bed_nominal, "n_tracers": len(sc.tracers),
            "packing_fraction_assumed": sc.bed.packing_fraction,
            "dt_s": self.dt, "threads": self.threads,
            "run_id": uuid.uuid4().hex, "part": {"number": 1},
        })
        choice = sc.time_step_choice
        if choice is not None:        # [time] time_step_s = "auto": what chose dt
            self.results["time_step_auto"] = {
                "divisor": choice.divisor, "tolerance": choice.tolerance,
                "error": choice.error, "errors": choice.errors,
                "paper_error": choice.paper_error,
                "speedup_vs_paper": choice.speedup_vs_paper}
        if not sc.tracers:
            self._warn("the scene has no [[tracer]] (tracer = []): the output holds no tracer "
                       "track" + ("" if sc.output.bed_track_fraction > 0 else
                                  ", and with [output] bed_track_fraction = 0 no bed-particle "
                                  "track either"))
        engine = self.api.Engine(
            bed.positions_m, np.zeros_like(bed.positions_m), bed.radii_m, bed.densities_kg_m3,
            self.law, self.dt, gravity_m_s2=(0.0, 0.0, -sc.tumbler.gravity_m_s2),
            walls=walls, threads=self.threads, time_s=0.0)
        # every check passed: only now is an existing output replaced
        scene_toml = scene_to_toml(sc)
        self.out = self._write(lambda: RunOutput.create(
            self.out_path, build.track_metadata(sc, scene_toml), scene_toml, sc.title,
            provenance(self.threads)), self.out_path, "create the output")
        self.engine = engine
        self.state = RunState(scene_key=build.physics_key(sc), phase="settle", step=0,
                              settle_steps=0, settled=False, radii_m=bed.radii_m,
                              densities_kg_m3=bed.densities_kg_m3,
                              tracer_rows=np.asarray(bed.tracer_rows, np.int64),
                              threads=self.threads)
        return self._main(first_checkpoint=True)

    def resume(self) -> RunResult:
        """Continue from the checkpoint."""
        engine_state, state = load_checkpoint(self.ckpt_path)
        if not self._same_scene(state.scene_key):
            raise TumblerError(f"{self.ckpt_path}: the checkpoint belongs to a different scene; "
                               f"resume with the scene the run started with (only "
                               f"--duration may change)")
        if not self.out_path.exists():
            raise TumblerError(f"{self.out_path}: the output file of the checkpointed run is "
                               f"missing")
        self.out = RunOutput.open_existing(self.out_path)
        self._write(lambda: self.out.truncate(state.counts), self.out_path,
                    "cut the output back to the checkpoint")
        self.state = state
        self.results = state.results
        self.wall_before_s = float(self.results.get("wall_s", 0.0))
        omega = 0.0 if state.phase == "settle" else self.scene.tumbler.omega_rad_s
        if state.threads != self.threads:
            self.results.setdefault("notes", []).append(
                f"resumed with threads={self.threads} (checkpoint: {state.threads}); "
                f"the continuation is not bit-identical")
        self.engine = self.api.Engine.from_state(engine_state, self.law, self._walls(omega),
                                                 threads=self.threads)
        self.last_good = (state.phase, state.step, float(self.engine.time_s))
        if state.phase == "rotate":
            self.steady = SteadyDetector.from_state(state.steady)
        return self._main(first_checkpoint=False)

    def continue_from(self, source) -> RunResult:
        """Continue the run of another checkpoint into a new output file: its next part.

        The output starts empty at the checkpoint's step (the checkpoint's own output,
        which may be on another machine, is not needed); its provenance and results name
        the checkpoint's SHA-256 and the part number, so that
        :func:`sim.output.join_parts` can check the chain. The run continues as a
        ``--resume`` would, bit for bit at the same thread count on one machine.

        Parameters
        ----------
        source : Path
            The checkpoint (any name: a committed copy of ``RUN.h5.checkpoint``).
        """
        source = Path(source)
        if not source.is_file():
            raise TumblerError(f"--continue-from {source}: no such checkpoint file")
        if source.resolve() == self.ckpt_path.resolve():
            raise TumblerError(f"--continue-from {source}: that is the checkpoint of the "
                               f"output {self.out_path} itself; continue it with --resume")
        engine_state, state = load_checkpoint(source)
        if not self._same_scene(state.scene_key):
            raise TumblerError(f"{source}: the checkpoint belongs to a different scene than "
                               f"'{self.scene.title}'; continue it with the scene its run "
                               f"started with (only --duration may change)")
        sha = file_sha256(source)
        self.state, self.results = state, state.results
        self.wall_before_s = float(self.results.get("wall_s", 0.0))
        before = self.results.get("part", {"number": 1})
        omega = 0.0 if state.phase == "settle" else self.scene.tumbler.omega_rad_s
        self.engine = self.api.Engine.from_state(engine_state, self.law, self._walls(omega),
                                                 threads=self.threads)
        t_s = float(self.engine.time_s) if state.phase == "rotate" else 0.0
        self.results["run_id"] = self.results.get("run_id") or f"sha256:{sha}"
        self.results["part"] = {
            "number": int(before["number"]) + 1, "phase": state.phase, "step": int(state.step),
            "t_s": t_s, "wall_s_before": self.wall_before_s,
            "continued_from": {"checkpoint": source.name, "checkpoint_sha256": sha,
                               "part": int(before["number"])}}
        if state.threads != self.threads:
            self.results.setdefault("notes", []).append(
                f"part {before['number'] + 1} continued with threads={self.threads} "
                f"(checkpoint: {state.threads}); the continuation is not bit-identical")
        sc = self.scene
        scene_toml = scene_to_toml(sc)
        prov = dict(provenance(self.threads), part=int(before["number"]) + 1,
                    continued_from_checkpoint_sha256=sha, continued_from_step=int(state.step),
                    continued_from_phase=state.phase)
        self.out = self._write(lambda: RunOutput.create(
            self.out_path, build.track_metadata(sc, scene_toml), scene_toml, sc.title, prov),
            self.out_path, "create the output")
        if state.phase == "rotate":
            st = state
            is_tracer = np.zeros(len(st.radii_m), bool)
            is_tracer[st.tracer_rows] = True
            self._write(lambda: self.out.write_particles(
                np.arange(len(st.radii_m)), st.radii_m, st.densities_kg_m3, is_tracer),
                self.out_path, "write the output")
            self._declare_tracks(part_samples=PART_CHUNK_SAMPLES)
            self.steady = SteadyDetector.from_state(state.steady)
        self.last_good = (state.phase, state.step, t_s)
        return self._main(first_checkpoint=True)

    # -------------------------------------------------------------- building helpers
    def _walls(self, omega):
        if self.scene.wall.kind == "rough" and self.centres is None:
            self.centres = build.wall_centres(self.scene)
            self.results["wall"] = build.wall_report(self.scene, self.centres)
        return build.make_walls(self.scene, omega, self.api, self.centres)

    def _same_scene(self, stored_key):
        """Whether a checkpoint's scene key is this scene's.

        The key is compared as text first, then after parsing it, so that a key
        written before a scene option existed matches the option's default, and a
        key written with a title matches a retitled scene.
        """
        key = build.physics_key(self.scene)
        if stored_key == key:
            return True
        if not isinstance(stored_key, str):
            return False
        try:
            return build.physics_key(parse_scene(stored_key, str(self.ckpt_path))) == key
        except TumblerError:   # a key this version no longer knows: not the same scene
            return False

    def _warn(self, text):
        warnings = self.results.setdefault("warnings", [])
        if text not in warnings:
            warnings.append(text)
            if self.on_warning is not None:
                self.on_warning(text)

    # -------------------------------------------------------------- main
    def _main(self, first_checkpoint) -> RunResult:
        from .engine import InstabilityError

        if self.took_over:
            self.results.setdefault("notes", []).append(
                f"took over the stale lock of {self.took_over}")
        try:
            if first_checkpoint:
                self._checkpoint()
            return self._phases()
        except InstabilityError as exc:
            self.results["stopped_by"] = str(exc)
            self._write(lambda: self.out.flush(self._results_now()), self.out_path,
                        "write the output")
            raise InstabilityError(
                f"{explain_instability(str(exc), self.scene, self.state.phase)} The run "
                f"stopped; finished output is in {self.out_path} and the last good state in "
                f"the checkpoint {self.ckpt_path}") from None

    def _phases(self) -> RunResult:
        self.last_ckpt_wall = time.perf_counter()
        with _Signals() as self.signals:
            if self.state.phase == "settle":
                stop = self._settle()
                if stop:
                    return self._interrupted(stop)
                self._start_rotation()
            stop = self._rotate()
            if stop:
                return self._interrupted(stop)
        self.results["error_estimate"] = self._error_estimate()
        self._checkpoint()
        return self._result("finished", float(self.engine.time_s), self._results_now())

    def _result(self, status, t, results):
        return RunResult(status, t, results, list(results.get("warnings", [])))

    def _advance(self, operations, end_step, bar, at_end=()):
        """Run the engine to ``end_step``, calling the operations whose triggers fire.

        ``at_end`` operations are called at ``end_step`` even off their schedule. An
        operation returning True ends the phase. Returns the reason of an interruption,
        or None.
        """
        chunk = Periodic(max(1, CHUNK_PARTICLE_STEPS // max(len(self.state.radii_m), 1)))
        triggers = [op.trigger for op in operations] + [chunk]
        step = self.state.step
        while step < end_step:
            nxt = min(min(t.next_after(step) for t in triggers), end_step)
            self.engine.run(nxt - step)
            _progress_to(bar, nxt * self.dt)
            step = nxt
            self.state.step = step
            now = Now(self.engine, step)
            done = False
            for op in operations:
                if op.trigger(step) or (step >= end_step and op in at_end):
                    done = bool(op(now)) or done
            if done or step >= end_step:
                return None
            stop = self._should_stop()
            if stop:
                return stop
            if time.perf_counter() - self.last_ckpt_wall > self.scene.checkpoint.interval_wall_s:
                self._checkpoint()
        return None

    def _settle(self):
        sc = self.scene
        end = interval_steps(sc.settle.max_duration_s, self.dt)
        test = SettleTest(Periodic.from_interval(sc.settle.check_interval_s, self.dt), self.dt,
                          settle_time_floor_s(sc.tumbler.radius_m, sc.tumbler.gravity_m_s2),
                          sc.settle.rms_speed_m_s, self.state.tracer_rows)
        ops = []
        if sc.output.record_settling:
            ops.append(DiagnosticsWriter(
                Periodic.from_interval(sc.output.diagnostics_interval_s, self.dt), self.out, 0,
                self.state.radii_m, self.state.tracer_rows, self.results))
            ops[-1].start(self.state.step)
        ops.append(test)
        bar = self._bar(end * self.dt, "settling", self.state.step * self.dt)
        try:
            stop = self._advance(ops, end, bar, at_end=(test,))
        finally:
            bar.close()
        if stop is None:
            self.state.settled = test.settled
            self.state.settle_steps = self.state.step
        return stop

    def _start_rotation(self):
        sc, st = self.scene, self.state
        eng = self.engine
        pos, vel = eng.positions_m, eng.velocities_m_s
        bed = np.ones(len(pos), bool)
        bed[st.tracer_rows] = False
        rep = measure_fill(pos[bed], st.radii_m[bed], sc.tumbler.radius_m)
        rms = bed_rms_speed_m_s(vel, st.tracer_rows)
        self.results["settle"] = {
            "duration_s": st.settle_steps * self.dt, "settled": st.settled,
            "rms_speed_m_s": rms,
            "surface_z_m": rep.surface_z_m, "fill_fraction_reached": rep.fill_fraction,
            "packing_fraction_reached": rep.packing_fraction,
            "bulk_packing_fraction": rep.bulk_packing_fraction,
        }
        if not st.settled:
            self._warn(f"the bed did not settle before rotation: after [settle] max_duration_s "
                       f"= {sc.settle.max_duration_s:g} s its rms speed was {rms:.3g} m/s, above "
                       f"[settle] rms_speed_m_s = {sc.settle.rms_speed_m_s:g} m/s; the rotation "
                       f"started from a moving bed (raise max_duration_s to settle longer)")
        rb = build.rotating_bed(sc, pos, vel, eng.angular_velocities_rad_s, st.radii_m,
                                st.densities_kg_m3, st.tracer_rows)
        n = len(rb.radii_m)
        self.results["n_bed"] = int(n - len(rb.tracer_rows))
        self.results["n_removed_for_tracers"] = rb.n_removed
        self.results["n_wall_particles"] = 0 if self.centres is None else int(len(self.centres))
        is_tracer = np.zeros(n, bool)
        is_tracer[rb.tracer_rows] = True
        self._write(lambda: self.out.write_particles(np.arange(n), rb.radii_m,
                                                     rb.densities_kg_m3, is_tracer),
                    self.out_path, "write the output")
        # the rotating engine starts at t = 0, when the rotating frame equals the tumbler frame
        self.engine = None
        del eng
        self.engine = self.api.Engine(
            rb.positions_m, rb.velocities_m_s, rb.radii_m, rb.densities_kg_m3, self.law,
            self.dt, gravity_m_s2=(0.0, 0.0, -sc.tumbler.gravity_m_s2),
            walls=self._walls(sc.tumbler.omega_rad_s),
            angular_velocities_rad_s=rb.angular_velocities_rad_s, threads=self.threads,
            time_s=0.0)
        st.phase, st.step = "rotate", 0
        st.radii_m, st.densities_kg_m3 = rb.radii_m, rb.densities_kg_m3
        st.tracer_rows = rb.tracer_rows
        st.bed_track_ids = build.choose_bed_tracks(sc, n, rb.tracer_rows)
        s = sc.steady
        self.steady = SteadyDetector(s.window_s, s.ke_rel_tol, s.angle_tol_rad)
        self._declare_tracks()
        now = Now(self.engine, 0)
        for op in self._rotation_writers(bar=None):   # step 0 is on every schedule
            op(now)
        self._checkpoint()

    def _declare_tracks(self, part_samples=None):
        """Declare the tracer and bed-particle track sets of the rotation in the output.

        The tracers' HDF5 chunks hold the whole rotation's samples (at most 4096), or
        ``part_samples`` for a part continued from a checkpoint, which holds only a
        session's stretch. The beds' hold at most :data:`sim.output.BED_CHUNK_SAMPLES`
        along time (and as many beds as make 1 MB): chunks of a 25 s run's 501 samples would
        reserve 1.5 GB for the first sample of 61,586 beds, whatever the run's length.
        """
        sc = self.scene
        n_tr = sc.time.duration_s / sc.output.tracer_interval_s + 1
        n_bt = min(sc.time.duration_s / sc.output.bed_track_interval_s + 1, BED_CHUNK_SAMPLES)
        if part_samples is not None:
            n_tr, n_bt = min(n_tr, part_samples), min(n_bt, part_samples)
        for set_name, expected in (("tracers", n_tr), ("beds", n_bt)):
            names, rows = self._tracked(set_name)
            if names:
                self.out.add_track_set(set_name, names, self._per_track(rows),
                                       expected_samples=expected)

    def _tracked(self, set_name):
        """Names (sorted) and engine rows of the tracers' or the tracked beds' tracks."""
        sc, st = self.scene, self.state
        if set_name == "tracers":
            pairs = [(tr.name, int(row)) for tr, row in zip(sc.tracers, st.tracer_rows)]
        else:
            pairs = [(_bed_name(i), int(i)) for i in st.bed_track_ids]
        pairs.sort()
        return [n for n, _ in pairs], np.array([r for _, r in pairs], np.int64)

    def _per_track(self, rows) -> dict:
        """The metadata that differs between tracked particles: size, density, row."""
        st = self.state
        return {"tracer_diameter_m": 2.0 * np.asarray(st.radii_m)[rows],
                "tracer_density_kg_m3": np.asarray(st.densities_kg_m3)[rows],
                "extra.particle_id": np.asarray(rows, np.int64)}

    def _rotation_writers(self, bar):
        o, st = self.scene.output, self.state
        ops = []
        for set_name, interval_s in (("tracers", o.tracer_interval_s),
                                     ("beds", o.bed_track_interval_s)):
            names, rows = self._tracked(set_name)
            if names:
                ops.append(PathWriter(Periodic.from_interval(interval_s, self.dt), self.out,
                                      set_name, names, rows))
        if o.snapshot_interval_s > 0:
            ops.append(SnapshotWriter(Periodic.from_interval(o.snapshot_interval_s, self.dt),
                                      self.out))
        diag = DiagnosticsWriter(Periodic.from_interval(o.diagnostics_interval_s, self.dt),
                                 self.out, 1, st.radii_m, st.tracer_rows, self.results,
                                 steady=self.steady, bar=bar)
        diag.start(st.step)
        ops.append(diag)
        return ops

    def _rotate(self):
        end = interval_steps(self.scene.time.duration_s, self.dt)
        bar = self._bar(end * self.dt, "rotating", min(self.state.step, end) * self.dt)
        try:
            return self._advance(self._rotation_writers(bar if self.progress else None), end,
                                 bar)
        finally:
            bar.close()

    # -------------------------------------------------------------- checkpoint
    def _checkpoint(self):
        st = self.state
        results = self._results_now()
        self._write(lambda: self.out.flush(results), self.out_path, "write the output")
        st.counts = self._write(self.out.counts, self.out_path, "read back the output")
        st.results = results
        st.steady = self.steady.state() if st.phase == "rotate" else None
        self._write(lambda: save_checkpoint(self.ckpt_path, self.engine.get_state(), st),
                    self.ckpt_path, "write the checkpoint")
        self.last_good = (st.phase, st.step, float(self.engine.time_s))
        self.last_ckpt_wall = time.perf_counter()

    def _write(self, action, path, what):
        """Run a write; a failure (disk full) ends the run with one line naming the last
        good checkpoint."""
        try:
            return action()
        except (OSError, OutputWriteError) as exc:
            err = exc if isinstance(exc, OutputWriteError) else write_error(exc, path, what)
            raise OutputWriteError(f"{err}; {self._last_good_text()}") from None

    def _last_good_text(self):
        if self.last_good is None:
            return "no checkpoint was written: free space and run the scene again"
        phase, step, t = self.last_good
        when = (f"rotation step {step}, t = {t:.6g} s" if phase == "rotate"
                else f"settling step {step}")
        return (f"the last good checkpoint is {self.ckpt_path} ({when}): free space and "
                f"continue with --resume")

    def _results_now(self):
        res = dict(self.results)
        res["wall_s"] = self.wall_before_s + time.perf_counter() - self.wall_t0
        if self.steady is not None:
            res["steady_time_s"] = self.steady.steady_time_s
            if self.steady.windows:
                t_end, ke, angle = self.steady.windows[-1]
                res["last_window"] = {"t_end_s": t_end, "kinetic_energy_j": ke,
                                      "surface_angle_rad": angle}
        return res

    def _should_stop(self):
        if self.signals is not None and self.signals.caught:
            return self.signals.caught
        if self.stop_after is not None and time.perf_counter() - self.wall_t0 > self.stop_after:
            return "stop_after_wall_s"
        return None

    def _error_estimate(self):
        """Collision probe at this dt, largest overlap recorded, wall time, steps/s."""
        from .collision_probe import run_error_estimate

        sc = self.scene
        return run_error_estimate(
            sc.contact.collision_time_s, sc.contact.restitution, self.dt,
            radius_m=sc.bed.diameter_m / 2, density_kg_m3=sc.bed.density_kg_m3,
            max_overlap_ratio=self.results.get("max_overlap_ratio_seen", float("nan")),
            wall_s=self._results_now()["wall_s"],
            steps=int(self.state.step) + int(self.state.settle_steps))

    def _interrupted(self, why):
        self._checkpoint()
        res = self._results_now()
        res["interrupted_by"] = why
        t = float(self.engine.time_s) if self.state.phase == "rotate" else 0.0
        return self._result("interrupted", t, res)

    def _bar(self, total_s, what, initial_s=0.0):
        """A progress bar of simulated time from ``initial_s`` (a resumed run's start: the
        rate and the time left count from there)."""
        if not self.progress:
            return _NoBar()
        from tqdm import tqdm

        return tqdm(total=round(total_s, 9), initial=min(initial_s, total_s), unit="s",
                    unit_scale=False, desc=f"{what} (simulated s)",
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} s "
                               "[{elapsed}<{remaining}{postfix}]")


def _bed_name(i) -> str:
    return f"bed_{int(i):07d}"


def _progress_to(bar, value_s):
    """Set a progress bar to ``value_s`` of simulated time, never past its total (sums of
    step increments in floating point overshoot it)."""
    bar.n = min(value_s, bar.total)
    bar.update(0)


class _NoBar:
    n = total = 0.0

    def update(self, n):
        pass

    def close(self):
        pass

    def set_postfix_str(self, *a, **k):
        pass


# ------------------------------------------------------------------ instability

_ENGINE_ADVICE = re.compile(r";\s*(reduce|increase|decrease|check)\b.*$", re.S)


def explain_instability(message: str, scene: Scene, phase: str) -> str:
    """Restate an engine instability in the scene's own keys, with the right remedy.

    The engine says what it saw (an overlap above its limit, a runaway speed,
    non-finite values); the cause and the remedy follow from the scene:

    - the time step above the scene's normal limit (possible only with
      ``[time] allow_large_time_step``): the step does not resolve the contact. Remedy:
      a smaller ``[time] time_step_s``; when the spring limits (``t_c / 10``), a larger
      ``[contact] collision_time_s`` would also do; when the damping limits
      (``e < 0.29``: ``t_c / (8 |ln e|)``) only a smaller step.
    - otherwise, an overlap above the limit: the contact is too soft for the speeds
      (the overlap of an impact grows with ``t_c``). Remedy: a *smaller*
      ``[contact] collision_time_s``, scaled from the overlap seen.
    - otherwise (non-finite values, runaway speed with a resolved step): a smaller
      ``[time] time_step_s``.

    Parameters
    ----------
    message : str
        The engine's :class:`~sim.engine.InstabilityError` text.
    scene : Scene
    phase : {"settle", "rotate"}

    Returns
    -------
    str
        One line: what happened (without the engine's own advice), the cause and the
        remedy in ``[table] key`` terms.
    """
    what = _ENGINE_ADVICE.sub("", message.strip()).rstrip(". ")
    c, dt = scene.contact, scene.dt_s
    t_c = c.collision_time_s
    when = "while the bed settled" if phase == "settle" else "while the tumbler turned"
    limit, why = time_step_limit_s(t_c, c.restitution)
    ratio = f"t_c / {t_c / dt:.3g}"
    overlap = re.search(r"overlap of ([0-9.]+) %", message)
    if dt > limit * (1 + 1e-9):
        advice = (f"The step [time] time_step_s = {dt:g} s ({ratio}) is above {why} = "
                  f"{limit:.3g} s and does not resolve the contact: set a smaller time_step_s, "
                  f"at most {_sig(limit, up=False)} s (0 selects collision_time_s / 50)")
        if "damping" in why:
            advice += ("; the strong damping, not the overlap, limits the step, so a larger "
                       "[contact] collision_time_s is no remedy")
        else:
            advice += (f", or a larger [contact] collision_time_s, at least "
                       f"{_sig(10 * dt, up=True)} s, if softer contacts are acceptable")
    elif overlap:
        seen = float(overlap.group(1)) / 100
        target = 0.05
        suggest = _sig(t_c * target / seen, up=False) if seen > 0 else _sig(t_c / 2, up=False)
        advice = (f"The contact is too soft for the speeds in this scene (the overlap of an "
                  f"impact grows with the collision time): make it stiffer with a smaller "
                  f"[contact] collision_time_s (now {t_c:g} s; about {suggest:g} s would keep "
                  f"such overlaps near {100 * target:.0f} %)")
        if not math.isclose(dt, t_c / 50, rel_tol=1e-9) and suggest / 10 < dt:
            advice += (f" and lower [time] time_step_s with it (now {dt:g} s; 0 selects "
                       f"collision_time_s / 50)")
        else:
            advice += "; with [time] time_step_s = 0 the step follows as collision_time_s / 50"
    else:
        advice = (f"Set a smaller [time] time_step_s (now {dt:g} s = {ratio}), and check that "
                  f"the scene's particles start apart")
    return f"{what}, {when}. {advice}."


def _sig(x: float, up: bool, digits: int = 3) -> float:
    """``x`` to ``digits`` significant digits, rounded up or down (a bound stays a bound)."""
    if x <= 0 or not math.isfinite(x):
        return x
    scale = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    q = x / scale
    q = math.ceil(q - 1e-9) if up else math.floor(q + 1e-9)
    return float(f"{q * scale:.{digits}g}")


# ------------------------------------------------------------------ before a long run

@dataclass
class RunEstimate:
    """What a scene will cost, from its counts and a short timed probe (``--check``).

    Attributes
    ----------
    n_bed, n_tracers, n_wall : int
        Bed particles, tracers, rough-wall particles (0 for a smooth wall).
    dt_s : float
        The time step [s] (``"auto"`` resolved).
    settle_steps_min, settle_steps_max : int
        Settling steps: the free-fall floor ``sqrt(4 R / g)`` and ``[settle] max_duration_s``.
    rotation_steps : int
        Steps of ``[time] duration_s`` (or ``--duration``).
    probe_steps : int
        Steps timed.
    particle_steps_per_s : float
        The probe's rate: mobile particles x steps / wall second.
    engine_mb : float
        The probe engine's arrays [MB] (particles, lists, histories, wall grid).
    peak_rss_mb : float
        This process's peak resident memory after the probe [MB].
    """

    n_bed: int
    n_tracers: int
    n_wall: int
    dt_s: float
    settle_steps_min: int
    settle_steps_max: int
    rotation_steps: int
    probe_steps: int
    particle_steps_per_s: float
    engine_mb: float
    peak_rss_mb: float

    def wall_s(self, steps: int) -> float:
        """Estimated wall time [s] of ``steps`` steps at the probe's rate."""
        return steps * (self.n_bed + self.n_tracers) / self.particle_steps_per_s

    def lines(self, t_c_s: float) -> list[str]:
        """The lines ``tumbler sim --check`` and every run print (after the rotation echo)."""
        settle_lo, settle_hi = self.wall_s(self.settle_steps_min), self.wall_s(self.settle_steps_max)
        rot = self.wall_s(self.rotation_steps)
        return [
            f"particles: {self.n_bed:,} bed + {self.n_tracers} tracer(s) + {self.n_wall:,} "
            f"wall; dt = {self.dt_s:.4g} s (t_c/{t_c_s / self.dt_s:.4g}); steps: "
            f"{self.settle_steps_min:,} to {self.settle_steps_max:,} settling + "
            f"{self.rotation_steps:,} rotating",
            f"memory: engine arrays {self.engine_mb:.3g} MB, process peak "
            f"{self.peak_rss_mb:.4g} MB (measured on the probe's bed)",
            f"estimated wall time: {_duration(rot)} rotating + {_duration(settle_lo)} to "
            f"{_duration(settle_hi)} settling, at {self.particle_steps_per_s / 1e6:.3g} M "
            f"particle-steps/s (timed probe: {self.probe_steps} steps on a lattice bed of the "
            f"scene's count, walls and law, here and now; real runs went up to 1.6x slower "
            f"than the probe, docs/sim.md)",
        ]


def _duration(seconds: float) -> str:
    """``seconds`` as s, min or h (3 significant digits)."""
    if seconds < 120:
        return f"{seconds:.3g} s"
    if seconds < 7200:
        return f"{seconds / 60:.3g} min"
    return f"{seconds / 3600:.3g} h"


def lattice_bed(scene: Scene, n: int, rng, touching: bool = True):
    """``n`` bed particles on a face-centred cubic lattice filling the sphere from below.

    The nearest-neighbour distance is ``d (1 + max(s/2, s - 0.04))`` (``d`` the mean
    diameter, ``s`` the spread): the pairs of the largest beads (an eighth of the
    neighbours for ``s = 0.05``) overlap by up to ``s/2`` (at most 4 %) of ``d``, so the bed
    has contacts and about the settled bed's neighbours per particle (12 within the
    skin) -- built in milliseconds instead of a settling run. Its solid fraction is that of
    the lattice (0.69 for ``s = 0.05``), above a settled bed's. ``touching=False``: the
    distance is the largest diameter, and nothing overlaps.

    Returns
    -------
    positions_m : ndarray of shape (m, 3)
        ``m <= n`` (fewer only if the sphere holds fewer sites).
    radii_m : ndarray of shape (m,)
    """
    b, R = scene.bed, scene.tumbler.radius_m
    d = draw_diameters(n, b.diameter_m, b.diameter_spread, rng)
    s = b.diameter_spread
    nn = b.diameter_m * (1 + max(s / 2, s - 0.04)) if touching else \
        float(d.max()) * (1 + 1e-6)
    cube = nn * math.sqrt(2)
    k = np.arange(-int(R / cube) - 1, int(R / cube) + 2)
    corner = np.stack(np.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3) * cube
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * cube
    sites = (corner[:, None, :] + basis[None]).reshape(-1, 3)
    reach = R - float(d.max()) / 2 - nn * 1e-3
    sites = sites[np.linalg.norm(sites, axis=1) <= reach]
    sites = sites[np.argsort(sites[:, 2], kind="stable")][:n]
    return np.ascontiguousarray(sites), d[:len(sites)] / 2


def _array_mb(obj, depth=2) -> float:
    """Megabytes of the numpy arrays an object holds (attributes, ``depth`` levels)."""
    seen, total = set(), 0
    stack = [(obj, 0)]
    while stack:
        o, level = stack.pop()
        if id(o) in seen:
            continue
        seen.add(id(o))
        if isinstance(o, np.ndarray):
            total += o.nbytes
        elif level < depth and hasattr(o, "__dict__"):
            stack.extend((v, level + 1) for v in vars(o).values())
        elif level < depth and isinstance(o, (list, tuple)):
            stack.extend((v, level + 1) for v in o)
    return total / 1e6


def _timed_probe(sc, api, n_bed, centres, threads, probe_steps, touching):
    """(engine, particles, wall seconds of ``probe_steps`` steps) on a lattice bed."""
    pos, rad = lattice_bed(sc, n_bed, np.random.default_rng([sc.seed, 2]), touching)
    eng = api.Engine(pos, np.zeros_like(pos), rad, np.full(len(rad), sc.bed.density_kg_m3),
                     build.make_contact_law(sc, api), sc.dt_s,
                     gravity_m_s2=(0.0, 0.0, -sc.tumbler.gravity_m_s2),
                     walls=build.make_walls(sc, sc.tumbler.omega_rad_s, api, centres),
                     threads=threads)
    eng.run(PROBE_WARMUP_STEPS)
    t0 = time.perf_counter()
    eng.run(int(probe_steps))
    return eng, len(rad), time.perf_counter() - t0


def estimate_run(scene: Scene, *, duration_s=None, threads=None, api=None,
                 probe_steps: int = PROBE_STEPS) -> RunEstimate:
    """Counts, steps, memory and a timed probe of a scene: what ``--check`` prints.

    The probe builds the bed on a lattice (:func:`lattice_bed`, the scene's count; the
    tracers are left out of the probe), the scene's walls turning at its ``omega`` and its
    contact law, and times ``probe_steps`` steps under gravity after
    :data:`PROBE_WARMUP_STEPS` (if that lattice, whose largest pairs overlap, is unstable
    under its own weight, on one where nothing touches). The lattice bed has fewer contacts than a flowing one
    (0.44 against 1.26 per particle in the 8 mm circulation scene) and no rebuilds while
    it is timed: docs/sim.md gives the probe's rate against that of real runs.

    Parameters
    ----------
    scene : Scene
    duration_s : float, optional
        Rotation time [s] (default ``[time] duration_s``).
    threads : int, optional
        Engine threads of the probe (those of the run).
    api : namespace, optional
        Engine classes (:func:`sim.build.engine_api`).
    probe_steps : int
        Steps timed.

    Returns
    -------
    RunEstimate
    """
    import resource

    from .fill import bed_particle_count, settle_time_floor_s

    api = api or build.engine_api()
    sc, dt = scene, scene.dt_s
    b = sc.bed
    tracer_volume = sum(math.pi / 6 * t.diameter_m ** 3 for t in sc.tracers)
    n_bed = bed_particle_count(sc.tumbler.radius_m, sc.tumbler.fill_fraction, b.diameter_m,
                               b.diameter_spread, b.packing_fraction, tracer_volume)
    centres = build.wall_centres(sc)
    try:
        eng, n_probe, wall = _timed_probe(sc, api, n_bed, centres, threads, probe_steps, True)
    except TumblerError:     # a soft contact under the lattice's weight: start apart
        eng, n_probe, wall = _timed_probe(sc, api, n_bed, centres, threads, probe_steps, False)
    duration = sc.time.duration_s if duration_s is None else float(duration_s)
    floor = settle_time_floor_s(sc.tumbler.radius_m, sc.tumbler.gravity_m_s2)
    return RunEstimate(
        n_bed=int(n_bed), n_tracers=len(sc.tracers),
        n_wall=0 if centres is None else int(len(centres)), dt_s=dt,
        settle_steps_min=min(interval_steps(floor, dt),
                             interval_steps(sc.settle.max_duration_s, dt)),
        settle_steps_max=interval_steps(sc.settle.max_duration_s, dt),
        rotation_steps=interval_steps(duration, dt), probe_steps=int(probe_steps),
        particle_steps_per_s=n_probe * probe_steps / max(wall, 1e-9),
        engine_mb=_array_mb(eng), peak_rss_mb=resource.getrusage(
            resource.RUSAGE_SELF).ru_maxrss / 1024)
