"""The tumbler run: scene -> particles -> settle -> rotate -> output, resumable.

Loop order of :func:`run_scene` (all schedules in whole time steps)::

    if resuming: load the checkpoint, cut the output back to its counts
    else:        draw sizes, place particles at random (seeded), create the output
    SETTLE  (walls at rest): repeat
                run to the next check / diagnostics / chunk boundary
                record diagnostics (if [output] record_settling)
                checkpoint every [checkpoint] interval_wall_s, and on SIGINT/SIGTERM
            until settled (past sqrt(4 R / g) and rms speed < [settle] rms_speed_m_s)
            or [settle] max_duration_s; measure the fill reached
    START   place tracers with a start position (bed particles in the way are
            removed), number the particles, write the particle table,
            build the rotating engine at t = 0
    ROTATE  repeat
                run to the next sample / diagnostics / snapshot / chunk boundary
                sample tracers, bed paths, diagnostics (kinetic energy, largest
                overlap, contacts, steps/s, surface angle), snapshots
                update the steady-flow detector
                checkpoint as above
            until [time] duration_s
    END     flush, final checkpoint (``--resume --duration`` extends the run)

The sequence of ``Engine.run`` calls depends only on the scene and the
absolute step (chunk boundaries are multiples of a fixed step count), so a
resumed run makes the same calls as an uninterrupted one and, at the same
thread count, reproduces it bit for bit.
"""

from __future__ import annotations

import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import TrackMetadata

from .checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from .fill import (bed_particle_count, draw_diameters, is_settled, measure_fill, place_random,
                   settle_time_floor_s)
from .observables import SteadyDetector, surface_angle_com
from .output import RunOutput, provenance
from .scene import Scene, parse_scene, scene_to_toml

__all__ = [
    "engine_api",
    "InitialBed",
    "initial_bed",
    "make_contact_law",
    "make_walls",
    "wall_centres",
    "track_metadata",
    "place_tracers",
    "RunResult",
    "run_scene",
]

#: Particle-steps per chunk of ``Engine.run``: bounds the delay before a
#: signal is honoured (about a second at 10 million particle-steps per second).
CHUNK_PARTICLE_STEPS = 10_000_000


def engine_api():
    """The DEM engine's public classes (imported here, so ``--help`` stays fast)."""
    try:
        from .contact import ContactLaw
        from .engine import Engine
        from .walls import ParticleWall, SphereWall
    except ImportError as exc:
        raise TumblerError(f"the DEM engine (sim.engine, sim.contact, sim.walls) is not "
                           f"available: {exc}") from None
    return SimpleNamespace(Engine=Engine, ContactLaw=ContactLaw, SphereWall=SphereWall,
                           ParticleWall=ParticleWall)


# ------------------------------------------------------------------ building

@dataclass
class InitialBed:
    """Particles placed at random before settling.

    Attributes
    ----------
    positions_m : ndarray of shape (N, 3)
    radii_m, densities_kg_m3 : ndarray of shape (N,)
    tracer_rows : ndarray of shape (T,)
        Rows of the tracers (in scene order); the others are bed particles.
    n_bed_nominal : int
        Bed-particle count from the fill fraction.
    """

    positions_m: np.ndarray
    radii_m: np.ndarray
    densities_kg_m3: np.ndarray
    tracer_rows: np.ndarray
    n_bed_nominal: int


def initial_bed(scene: Scene, rng) -> InitialBed:
    """Sizes from the fill fraction, then random non-overlapping placement.

    Tracers are placed at random too (those with a start position are moved
    there after settling, see :func:`place_tracers`). Rows: tracers first.
    """
    rng = np.random.default_rng(rng)
    b, t = scene.bed, scene.tumbler
    tracer_d = np.array([tr.diameter_m for tr in scene.tracers], dtype=float)
    tracer_rho = np.array([tr.density_kg_m3 for tr in scene.tracers], dtype=float)
    tracer_volume = float(np.sum(np.pi * tracer_d ** 3 / 6))
    n_bed = bed_particle_count(t.radius_m, t.fill_fraction, b.diameter_m, b.diameter_spread,
                               b.packing_fraction, tracer_volume)
    d_bed = draw_diameters(n_bed, b.diameter_m, b.diameter_spread, rng)
    radii = np.concatenate([tracer_d / 2, d_bed / 2])
    rho = np.concatenate([tracer_rho, np.full(n_bed, b.density_kg_m3)])
    positions = place_random(radii, t.radius_m, rng)
    return InitialBed(positions_m=positions, radii_m=radii, densities_kg_m3=rho,
                      tracer_rows=np.arange(len(scene.tracers)), n_bed_nominal=n_bed)


def make_contact_law(scene: Scene, api):
    """The engine's ContactLaw from ``[contact]``."""
    c = scene.contact
    return api.ContactLaw(t_c_s=c.collision_time_s, restitution=c.restitution,
                          mu_particle=c.mu_particle, mu_wall=c.mu_wall,
                          ks_over_kn=c.ks_over_kn)


def wall_centres(scene: Scene):
    """Rough-wall centres [m] (rotating frame) or None for a smooth wall."""
    if scene.wall.kind != "rough":
        return None
    from .roughwall import rough_wall_centres

    r_min = min([scene.bed.diameter_m * (1 - scene.bed.diameter_spread)]
                + [tr.diameter_m for tr in scene.tracers]) / 2
    return rough_wall_centres(scene.tumbler.radius_m, scene.wall.particle_diameter_m,
                              bed_radius_m=r_min)


def make_walls(scene: Scene, omega_rad_s: float, api, centres=None):
    """Walls of the tumbler turning at ``omega_rad_s`` (0 while settling).

    Smooth: the sphere of radius R. Rough: the monolayer of fixed particles
    (centres at R + d_w / 2) and, if ``[wall] backing_shell``, the smooth shell
    at R + d_w behind it.
    """
    R = scene.tumbler.radius_m
    if scene.wall.kind == "smooth":
        return (api.SphereWall(R, omega_rad_s),)
    dw = scene.wall.particle_diameter_m
    if centres is None:
        centres = wall_centres(scene)
    walls = [api.ParticleWall(centres, np.full(len(centres), dw / 2), omega_rad_s)]
    if scene.wall.backing_shell:
        walls.append(api.SphereWall(R + dw, omega_rad_s))
    return tuple(walls)


def track_metadata(scene: Scene, scene_toml: str) -> TrackMetadata:
    """File-level track metadata (the first tracer's size and density)."""
    tr = scene.tracers[0] if scene.tracers else None
    return TrackMetadata(
        source="simulation", wall_kind=scene.wall.kind,
        wall_particle_diameter_m=scene.wall_particle_diameter_m,
        tumbler_radius_m=scene.tumbler.radius_m, fill_fraction=scene.tumbler.fill_fraction,
        omega_rad_s=scene.tumbler.omega_rad_s, bed_particle_diameter_m=scene.bed.diameter_m,
        bed_particle_density_kg_m3=scene.bed.density_kg_m3,
        tracer_diameter_m=tr.diameter_m if tr else scene.bed.diameter_m,
        tracer_density_kg_m3=tr.density_kg_m3 if tr else scene.bed.density_kg_m3,
        label=f"{scene.wall.kind}, simulation" + (f" ({scene.title})" if scene.title else ""),
        producer="tumblerlab.sim", config_text=scene_toml)


def place_tracers(scene: Scene, positions_m, velocities_m_s, radii_m, tracer_rows):
    """Move tracers that have a start position there; remove bed particles in the way.

    Returns
    -------
    keep : ndarray of bool, shape (N,)
        Rows kept.
    positions_m, velocities_m_s : ndarray of shape (N, 3)
        Updated copies (tracers moved, at rest).
    """
    p = np.array(positions_m, float)
    v = np.array(velocities_m_s, float)
    r = np.asarray(radii_m, float)
    keep = np.ones(len(p), bool)
    moved = []
    for k, tr in enumerate(scene.tracers):
        if tr.start_position_m is None:
            continue
        row = int(tracer_rows[k])
        target = np.asarray(tr.start_position_m, float)
        for other in moved:
            if np.linalg.norm(p[other] - target) < r[other] + r[row]:
                raise TumblerError(f"[[tracer]] {tr.name}: start_position_m "
                                   f"{tr.start_position_m} overlaps another tracer")
        p[row] = target
        v[row] = 0.0
        dist = np.linalg.norm(p - target, axis=1)
        clash = (dist < r + r[row]) & keep
        clash[row] = False
        clash[np.asarray(tracer_rows)] = False
        keep &= ~clash
        moved.append(row)
    return keep, p, v


# ------------------------------------------------------------------ running

@dataclass
class RunResult:
    """What :func:`run_scene` did.

    Attributes
    ----------
    status : {"finished", "interrupted"}
    time_s : float
        Simulated rotation time reached [s] (negative-free; 0 while settling).
    results : dict
        The summary stored in ``/sim`` of the output.
    """

    status: str
    time_s: float
    results: dict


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


def _steps(interval_s, dt_s):
    return max(1, int(round(interval_s / dt_s)))


def run_scene(scene: Scene | str | Path, output_path, *, duration_s=None, threads=None,
              resume=False, progress=True, api=None, stop_after_wall_s=None) -> RunResult:
    """Run a scene, writing ``output_path`` (and ``output_path.checkpoint``).

    Parameters
    ----------
    scene : Scene, or path of a scene file
    output_path : str or Path
        The run's HDF5 output (see :mod:`sim.output`).
    duration_s : float, optional
        Simulated rotation time [s]; overrides ``[time] duration_s``.
    threads : int, optional
        Engine threads (default: the engine's).
    resume : bool
        Continue from ``output_path.checkpoint``; the scene must be the one
        the run started with (its duration may differ).
    progress : bool
        Show a tqdm progress bar of simulated time, steps/s and ETA.
    api : namespace, optional
        Engine classes (``Engine``, ``ContactLaw``, ``SphereWall``,
        ``ParticleWall``); default :func:`engine_api`.
    stop_after_wall_s : float, optional
        Behave as if interrupted after this much wall time (tests).

    Returns
    -------
    RunResult
    """
    if not isinstance(scene, Scene):
        path = Path(scene)
        from .scene import load_scene

        scene = load_scene(path)
    if duration_s is not None:
        if not (duration_s > 0 and math.isfinite(duration_s)):
            raise TumblerError(f"--duration {duration_s!r}: expected a positive number of "
                               f"seconds")
        scene.time.duration_s = float(duration_s)
    api = api or engine_api()
    runner = _Runner(scene, Path(output_path), threads, progress, api, stop_after_wall_s)
    return runner.resume() if resume else runner.start()


class _Runner:
    """State of one run; the phases are methods."""

    def __init__(self, scene, output_path, threads, progress, api, stop_after_wall_s):
        self.scene = scene
        self.out_path = output_path
        self.ckpt_path = checkpoint_path(output_path)
        self.threads = threads
        self.progress = progress
        self.api = api
        self.stop_after = stop_after_wall_s
        self.dt = scene.dt_s
        self.law = make_contact_law(scene, api)
        self.centres = None
        self.results = {}
        self.signals = None
        self.bar_obj = None
        self.steady = None
        self.wall_t0 = time.perf_counter()
        self.wall_before_s = 0.0

    # -------------------------------------------------------------- setup
    def _scene_key(self):
        """Scene text without what a resume may change (duration, checkpoint interval, title)."""
        return _physics_key(self.scene)

    def _same_scene(self, stored_key):
        """Whether a checkpoint's scene key is this scene's.

        The key is compared as text first, then after parsing it, so that a key
        written before a scene option existed matches the option's default
        (e.g. ``[time] allow_large_time_step``, added after early checkpoints), and a
        key written when the title was part of it matches a retitled scene.
        """
        key = self._scene_key()
        if stored_key == key:
            return True
        if not isinstance(stored_key, str):
            return False
        try:
            return _physics_key(parse_scene(stored_key, str(self.ckpt_path))) == key
        except TumblerError:   # a key this version no longer knows: not the same scene
            return False

    def _walls(self, omega):
        if self.scene.wall.kind == "rough" and self.centres is None:
            self.centres = wall_centres(self.scene)
            self._wall_report()
        return make_walls(self.scene, omega, self.api, self.centres)

    def _wall_report(self):
        from .roughwall import check_wall

        rep = check_wall(self.centres, self.scene.tumbler.radius_m,
                         self.scene.wall.particle_diameter_m,
                         holes=len(self.centres) <= 300_000)
        r_min = self.scene.bed.diameter_m * (1 - self.scene.bed.diameter_spread) / 2
        self.results["wall"] = {
            "count": rep.count, "hexagonal_count": rep.hexagonal_count,
            "density_ratio": rep.density_ratio, "min_distance_m": rep.min_distance_m,
            "max_hole_radius_m": rep.max_hole_radius_m,
            "smallest_bed_radius_m": r_min,
            "bed_particle_can_cross_monolayer": bool(rep.max_hole_radius_m >= r_min),
            "backing_shell_radius_m": (self.scene.tumbler.radius_m
                                       + self.scene.wall.particle_diameter_m)
            if self.scene.wall.backing_shell else None,
        }

    def start(self) -> RunResult:
        sc = self.scene
        rng = np.random.default_rng(sc.seed)
        bed = initial_bed(sc, rng)
        self.scene_toml = scene_to_toml(sc)
        self.out = RunOutput.create(self.out_path, track_metadata(sc, self.scene_toml),
                                    self.scene_toml, sc.title, provenance(self.threads))
        self.radii = bed.radii_m
        self.densities = bed.densities_kg_m3
        self.tracer_rows = bed.tracer_rows
        self.results.update({
            "n_bed_nominal": bed.n_bed_nominal, "n_tracers": len(sc.tracers),
            "packing_fraction_assumed": sc.bed.packing_fraction,
            "dt_s": self.dt, "threads": self.threads,
        })
        self.engine = self.api.Engine(
            bed.positions_m, np.zeros_like(bed.positions_m), bed.radii_m, bed.densities_kg_m3,
            self.law, self.dt, gravity_m_s2=(0.0, 0.0, -sc.tumbler.gravity_m_s2),
            walls=self._walls(0.0), threads=self.threads, time_s=0.0)
        self.phase = "settle"
        self.loop = {"settle_step": 0, "settled": False, "rng_bed_tracks": None}
        self._checkpoint()
        return self._main()

    def resume(self) -> RunResult:
        state, loop = load_checkpoint(self.ckpt_path)
        if not self._same_scene(loop.get("scene_key")):
            raise TumblerError(f"{self.ckpt_path}: the checkpoint belongs to a different scene; "
                               f"resume with the scene the run started with (only "
                               f"--duration may change)")
        if not self.out_path.exists():
            raise TumblerError(f"{self.out_path}: the output file of the checkpointed run is "
                               f"missing")
        self.scene_toml = loop["scene_toml"]
        self.out = RunOutput.open_existing(self.out_path)
        self.out.truncate(loop["counts"])
        self.results = loop["results"]
        self.wall_before_s = float(self.results.get("wall_s", 0.0))
        self.radii = np.asarray(loop["radii_m"], float)
        self.densities = np.asarray(loop["densities_kg_m3"], float)
        self.tracer_rows = np.asarray(loop["tracer_rows"], np.int64)
        self.phase = loop["phase"]
        self.loop = loop["loop"]
        omega = 0.0 if self.phase == "settle" else self.scene.tumbler.omega_rad_s
        if loop.get("threads") != self.threads:
            self.results.setdefault("notes", []).append(
                f"resumed with threads={self.threads} (checkpoint: {loop.get('threads')}); "
                f"the continuation is not bit-identical")
        self.engine = self.api.Engine.from_state(state, self.law, self._walls(omega),
                                                 threads=self.threads)
        if self.phase == "rotate":
            self._rotation_setup(resumed=True)
        return self._main()

    # -------------------------------------------------------------- checkpoint
    def _checkpoint(self):
        self.out.flush(self._results_now())
        loop = {
            "scene_key": self._scene_key(), "scene_toml": self.scene_toml,
            "phase": self.phase, "loop": self.loop, "counts": self.out.counts(),
            "results": self._results_now(), "radii_m": self.radii.tolist(),
            "densities_kg_m3": self.densities.tolist(),
            "tracer_rows": [int(r) for r in self.tracer_rows], "threads": self.threads,
        }
        if self.phase == "rotate":
            loop["loop"]["steady"] = self.steady.state()
        save_checkpoint(self.ckpt_path, self.engine.get_state(), loop)
        self.last_ckpt_wall = time.perf_counter()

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

    # -------------------------------------------------------------- main
    def _main(self) -> RunResult:
        from .engine import InstabilityError

        try:
            return self._phases()
        except InstabilityError as exc:
            self.results["stopped_by"] = str(exc)
            self.out.flush(self._results_now())
            raise InstabilityError(
                f"{exc}. The run stopped; finished output is in {self.out_path} and the last "
                f"good state in the checkpoint {self.ckpt_path}") from None

    def _phases(self) -> RunResult:
        self.last_ckpt_wall = time.perf_counter()
        with _Signals() as self.signals:
            if self.phase == "settle":
                stop = self._settle()
                if stop:
                    return self._interrupted(stop)
                self._start_rotation()
            stop = self._rotate()
            if stop:
                return self._interrupted(stop)
        self.results["error_estimate"] = self._error_estimate()
        self._checkpoint()
        return RunResult("finished", float(self.engine.time_s), self._results_now())

    def _error_estimate(self):
        """Collision probe at this dt, largest overlap recorded, wall time, steps/s."""
        from .collision_probe import run_error_estimate

        sc = self.scene
        steps = int(self.loop["step"]) + int(round(self.results["settle"]["duration_s"]
                                                    / self.dt))
        return run_error_estimate(
            sc.contact.collision_time_s, sc.contact.restitution, self.dt,
            radius_m=sc.bed.diameter_m / 2, density_kg_m3=sc.bed.density_kg_m3,
            max_overlap_ratio=self.results.get("max_overlap_ratio_seen", float("nan")),
            wall_s=self._results_now()["wall_s"], steps=steps)

    def _interrupted(self, why):
        self._checkpoint()
        res = self._results_now()
        res["interrupted_by"] = why
        t = float(self.engine.time_s) if self.phase == "rotate" else 0.0
        return RunResult("interrupted", t, res)

    def _chunk_steps(self, n_particles):
        return max(1, CHUNK_PARTICLE_STEPS // max(int(n_particles), 1))

    def _diag(self, phase_code, positions, velocities, wall_dt, steps_done):
        bed = np.ones(len(positions), bool)
        bed[self.tracer_rows] = False
        v = velocities[bed]
        rms = math.sqrt(float(np.mean(np.einsum("ij,ij->i", v, v)))) if v.size else 0.0
        angle = surface_angle_com(positions[bed], self.radii[bed]) if bed.any() else 0.0
        row = dict(t_s=float(self.engine.time_s), phase=phase_code,
                   kinetic_energy_j=float(self.engine.kinetic_energy_j()),
                   max_overlap_ratio=float(self.engine.max_overlap_ratio()),
                   n_contacts=int(self.engine.n_contacts()),
                   steps_per_s=steps_done / wall_dt if wall_dt > 0 else float("nan"),
                   rms_speed_m_s=rms, surface_angle_rad=angle)
        self.out.add_diagnostics(**row)
        self.results["max_overlap_ratio_seen"] = max(
            self.results.get("max_overlap_ratio_seen", 0.0), row["max_overlap_ratio"])
        return row

    def _settle(self):
        sc = self.scene
        floor = settle_time_floor_s(sc.tumbler.radius_m, sc.tumbler.gravity_m_s2)
        k_check = _steps(sc.settle.check_interval_s, self.dt)
        k_diag = _steps(sc.output.diagnostics_interval_s, self.dt)
        k_max = _steps(sc.settle.max_duration_s, self.dt)
        chunk = self._chunk_steps(len(self.radii))
        step = self.loop["settle_step"]
        bar = self._bar(k_max * self.dt, "settling", step * self.dt)
        wall_last, step_last = time.perf_counter(), step
        while True:
            nxt = min((step // k_check + 1) * k_check, (step // chunk + 1) * chunk, k_max)
            if sc.output.record_settling:
                nxt = min(nxt, (step // k_diag + 1) * k_diag)
            self.engine.run(nxt - step)
            _progress_to(bar, nxt * self.dt)
            step = nxt
            self.loop["settle_step"] = step
            if sc.output.record_settling and step % k_diag == 0:
                now = time.perf_counter()
                self._diag(0, self.engine.positions_m, self.engine.velocities_m_s,
                           now - wall_last, step - step_last)
                wall_last, step_last = now, step
            done = False
            if step % k_check == 0 or step >= k_max:
                v = self.engine.velocities_m_s
                bed = np.ones(len(v), bool)
                bed[self.tracer_rows] = False
                if is_settled(v[bed], step * self.dt, floor, sc.settle.rms_speed_m_s):
                    self.loop["settled"] = True
                    done = True
                elif step >= k_max:
                    done = True
            if done:
                bar.close()
                return None
            stop = self._should_stop()
            if stop:
                bar.close()
                return stop
            if time.perf_counter() - self.last_ckpt_wall > sc.checkpoint.interval_wall_s:
                self._checkpoint()

    def _start_rotation(self):
        sc = self.scene
        eng = self.engine
        pos, vel, omega_p = eng.positions_m, eng.velocities_m_s, eng.angular_velocities_rad_s
        bed = np.ones(len(pos), bool)
        bed[self.tracer_rows] = False
        rep = measure_fill(pos[bed], self.radii[bed], sc.tumbler.radius_m)
        v = vel[bed]
        self.results["settle"] = {
            "duration_s": self.loop["settle_step"] * self.dt, "settled": self.loop["settled"],
            "rms_speed_m_s": math.sqrt(float(np.mean(np.einsum("ij,ij->i", v, v)))),
            "surface_z_m": rep.surface_z_m, "fill_fraction_reached": rep.fill_fraction,
            "packing_fraction_reached": rep.packing_fraction,
            "bulk_packing_fraction": rep.bulk_packing_fraction,
        }
        keep, pos, vel = place_tracers(sc, pos, vel, self.radii, self.tracer_rows)
        omega_p = omega_p.copy()
        omega_p[~keep] = 0.0
        new_index = np.cumsum(keep) - 1
        self.tracer_rows = new_index[self.tracer_rows]
        pos, vel, omega_p = pos[keep], vel[keep], omega_p[keep]
        for row in self.tracer_rows:
            omega_p[row] = 0.0
        self.radii, self.densities = self.radii[keep], self.densities[keep]
        n = len(self.radii)
        self.results["n_bed"] = int(n - len(self.tracer_rows))
        self.results["n_removed_for_tracers"] = int(np.count_nonzero(~keep))
        self.results["n_wall_particles"] = 0 if self.centres is None else int(len(self.centres))
        is_tracer = np.zeros(n, bool)
        is_tracer[self.tracer_rows] = True
        self.out.write_particles(np.arange(n), self.radii, self.densities, is_tracer)
        # the rotating engine starts at t = 0, when the rotating frame equals the tumbler frame
        del self.engine
        self.engine = self.api.Engine(
            pos, vel, self.radii, self.densities, self.law, self.dt,
            gravity_m_s2=(0.0, 0.0, -sc.tumbler.gravity_m_s2),
            walls=self._walls(sc.tumbler.omega_rad_s), angular_velocities_rad_s=omega_p,
            threads=self.threads, time_s=0.0)
        self.phase = "rotate"
        self.loop = {"step": 0, "bed_track_ids": self._choose_bed_tracks(n)}
        self._rotation_setup(resumed=False)
        self._checkpoint()

    def _choose_bed_tracks(self, n):
        frac = self.scene.output.bed_track_fraction
        bed_ids = np.setdiff1d(np.arange(n), self.tracer_rows)
        k = int(round(frac * bed_ids.size))
        if k == 0:
            return []
        rng = np.random.default_rng([self.scene.seed, 1])
        return sorted(int(i) for i in rng.choice(bed_ids, size=k, replace=False))

    def _rotation_setup(self, resumed):
        sc = self.scene
        self.tracer_names = [tr.name for tr in sc.tracers]
        self.bed_ids = np.asarray(self.loop["bed_track_ids"], np.int64)
        self.bed_names = [f"bed_{i:07d}" for i in self.bed_ids]
        if resumed:
            self.steady = SteadyDetector.from_state(self.loop["steady"])
            for name in self.tracer_names + self.bed_names:
                self.out.declare_existing_track(name)
        else:
            st = sc.steady
            self.steady = SteadyDetector(st.window_s, st.ke_rel_tol, st.angle_tol_rad)
            n_tr = sc.time.duration_s / sc.output.tracer_interval_s + 1
            n_bt = sc.time.duration_s / sc.output.bed_track_interval_s + 1
            for k, name in enumerate(self.tracer_names):
                tr = sc.tracers[k]
                self.out.add_track(name, {"tracer_diameter_m": tr.diameter_m,
                                          "tracer_density_kg_m3": tr.density_kg_m3,
                                          "extra.particle_id": int(self.tracer_rows[k])},
                                   expected_samples=n_tr)
            for i, name in zip(self.bed_ids, self.bed_names):
                self.out.add_track(name, {"tracer_diameter_m": float(2 * self.radii[i]),
                                          "tracer_density_kg_m3": float(self.densities[i]),
                                          "extra.particle_id": int(i)}, expected_samples=n_bt)

    def _rotate(self):
        sc, o = self.scene, self.scene.output
        k_tr = _steps(o.tracer_interval_s, self.dt)
        k_bt = _steps(o.bed_track_interval_s, self.dt)
        k_dg = _steps(o.diagnostics_interval_s, self.dt)
        k_sn = _steps(o.snapshot_interval_s, self.dt) if o.snapshot_interval_s > 0 else 0
        k_end = _steps(sc.time.duration_s, self.dt)
        chunk = self._chunk_steps(len(self.radii))
        step = self.loop["step"]
        if step == 0 and not self.loop.get("sampled0"):
            self._sample(step, k_tr, k_bt, k_dg, k_sn, 0.0, 0)
            self.loop["sampled0"] = True
        bar = self._bar(k_end * self.dt, "rotating", min(step, k_end) * self.dt)
        wall_last, step_last = time.perf_counter(), step
        while step < k_end:
            events = [(step // k + 1) * k for k in (k_tr, k_dg, chunk) if k]
            if self.bed_names:
                events.append((step // k_bt + 1) * k_bt)
            if k_sn:
                events.append((step // k_sn + 1) * k_sn)
            nxt = min(min(events), k_end)
            self.engine.run(nxt - step)
            _progress_to(bar, nxt * self.dt)
            step = nxt
            self.loop["step"] = step
            now = time.perf_counter()
            if self._sample(step, k_tr, k_bt, k_dg, k_sn, now - wall_last, step - step_last):
                wall_last, step_last = now, step
            if step >= k_end:
                break
            stop = self._should_stop()
            if stop:
                bar.close()
                return stop
            if now - self.last_ckpt_wall > sc.checkpoint.interval_wall_s:
                self._checkpoint()
        bar.close()
        return None

    def _sample(self, step, k_tr, k_bt, k_dg, k_sn, wall_dt, steps_done):
        """Take the samples due at ``step``; True if diagnostics were taken."""
        due_tr = step % k_tr == 0 and self.tracer_names
        due_bt = step % k_bt == 0 and self.bed_names
        due_dg = step % k_dg == 0
        due_sn = k_sn and step % k_sn == 0
        if not (due_tr or due_bt or due_dg or due_sn):
            return False
        eng = self.engine
        pos, vel = eng.positions_m, eng.velocities_m_s
        t = float(eng.time_s)
        if due_tr:
            rows = self.tracer_rows
            self.out.add_samples(self.tracer_names, t, step, pos[rows], vel[rows])
        if due_bt:
            self.out.add_samples(self.bed_names, t, step, pos[self.bed_ids], vel[self.bed_ids])
        if due_sn:
            self.out.add_snapshot(t, step, pos, vel, eng.angular_velocities_rad_s)
        if due_dg:
            row = self._diag(1, pos, vel, wall_dt, steps_done)
            self.steady.add(t, row["kinetic_energy_j"], row["surface_angle_rad"])
            if self.bar_obj is not None:
                self.bar_obj.set_postfix_str(f"{row['steps_per_s']:.3g} steps/s, "
                                             f"angle {math.degrees(row['surface_angle_rad']):.1f}"
                                             f" deg", refresh=False)
            return True
        return False

    def _bar(self, total_s, what, initial_s=0.0):
        """A progress bar of simulated time from ``initial_s`` (a resumed run's start: the
        rate and the time left count from there)."""
        if not self.progress:
            self.bar_obj = None
            return _NoBar()
        from tqdm import tqdm

        self.bar_obj = tqdm(total=round(total_s, 9), initial=min(initial_s, total_s), unit="s",
                            unit_scale=False,
                            desc=f"{what} (simulated s)",
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} s "
                                       "[{elapsed}<{remaining}{postfix}]")
        return self.bar_obj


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


def _physics_key(scene):
    """The scene as TOML text without the keys a resume may change.

    The rotation time, the checkpoint interval and the title do not change what is
    simulated up to the checkpoint; every other key does.
    """
    saved = scene.time.duration_s, scene.checkpoint.interval_wall_s, scene.title
    scene.time.duration_s = scene.checkpoint.interval_wall_s = 1.0
    scene.title = ""
    try:
        return scene_to_toml(scene)
    finally:
        scene.time.duration_s, scene.checkpoint.interval_wall_s, scene.title = saved
