"""Building a run: scene -> particles, contact law, walls, metadata.

Everything here is a function of the scene (and of the seeded generator); nothing runs
the engine. :mod:`sim.run` calls these to set up the settling engine, to turn the
settled bed into the rotating one (:func:`rotating_bed`), and to describe the run in
the output (:func:`track_metadata`, :func:`wall_report`).

- :func:`initial_bed`: sizes from the fill fraction, random placement (tracers first)
- :func:`make_contact_law`, :func:`wall_centres`, :func:`make_walls`: the engine's
  parameters
- :func:`rotating_bed`: tracers to their start positions, bed particles in the way
  removed, the particle table of the rotation
- :func:`choose_bed_tracks`: which bed particles' paths are written
- :func:`track_metadata`, :func:`wall_report`, :func:`physics_key`: what the output and
  the checkpoint say about the scene
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import TrackMetadata

from .fill import bed_particle_count, draw_diameters, place_random
from .scene import Scene, scene_to_toml

__all__ = [
    "engine_api",
    "InitialBed",
    "initial_bed",
    "make_contact_law",
    "make_walls",
    "wall_centres",
    "wall_report",
    "track_metadata",
    "place_tracers",
    "RotatingBed",
    "rotating_bed",
    "choose_bed_tracks",
    "physics_key",
]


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


def wall_report(scene: Scene, centres) -> dict:
    """The rough wall's geometry for the results (``results["wall"]``).

    Parameters
    ----------
    scene : Scene
    centres : ndarray of shape (M, 3)
        Wall-particle centres [m] (:func:`wall_centres`).

    Returns
    -------
    dict
        count, hexagonal_count, density_ratio, min_distance_m, max_hole_radius_m
        (holes computed up to 300,000 particles), smallest_bed_radius_m,
        bed_particle_can_cross_monolayer, backing_shell_radius_m (None without shell).
    """
    from .roughwall import check_wall

    rep = check_wall(centres, scene.tumbler.radius_m, scene.wall.particle_diameter_m,
                     holes=len(centres) <= 300_000)
    r_min = scene.bed.diameter_m * (1 - scene.bed.diameter_spread) / 2
    return {
        "count": rep.count, "hexagonal_count": rep.hexagonal_count,
        "density_ratio": rep.density_ratio, "min_distance_m": rep.min_distance_m,
        "max_hole_radius_m": rep.max_hole_radius_m,
        "smallest_bed_radius_m": r_min,
        "bed_particle_can_cross_monolayer": bool(rep.max_hole_radius_m >= r_min),
        "backing_shell_radius_m": (scene.tumbler.radius_m + scene.wall.particle_diameter_m)
        if scene.wall.backing_shell else None,
    }


@dataclass
class RotatingBed:
    """The particles of the rotating phase, numbered (rows = ids of ``/sim/particles``).

    Attributes
    ----------
    positions_m, velocities_m_s, angular_velocities_rad_s : ndarray of shape (N, 3)
        [m], [m/s], [rad/s]; tracers with a start position there and at rest.
    radii_m, densities_kg_m3 : ndarray of shape (N,)
        [m], [kg/m^3].
    tracer_rows : ndarray of int64, shape (T,)
        Rows of the tracers, in scene order.
    n_removed : int
        Bed particles removed because a tracer's start position overlapped them.
    """

    positions_m: np.ndarray
    velocities_m_s: np.ndarray
    angular_velocities_rad_s: np.ndarray
    radii_m: np.ndarray
    densities_kg_m3: np.ndarray
    tracer_rows: np.ndarray
    n_removed: int


def rotating_bed(scene: Scene, positions_m, velocities_m_s, angular_velocities_rad_s,
                 radii_m, densities_kg_m3, tracer_rows) -> RotatingBed:
    """Turn the settled bed into the particle table of the rotation.

    Tracers with a ``start_position_m`` are moved there at rest (:func:`place_tracers`),
    bed particles in their way are removed, the rest keep their state; every tracer's
    spin is zeroed.

    Parameters
    ----------
    scene : Scene
    positions_m, velocities_m_s, angular_velocities_rad_s : array_like of shape (N, 3)
        The settled engine's state [m], [m/s], [rad/s].
    radii_m, densities_kg_m3 : array_like of shape (N,)
    tracer_rows : array_like of int, shape (T,)

    Returns
    -------
    RotatingBed
    """
    radii_m = np.asarray(radii_m, float)
    densities_kg_m3 = np.asarray(densities_kg_m3, float)
    tracer_rows = np.asarray(tracer_rows, np.int64)
    keep, pos, vel = place_tracers(scene, positions_m, velocities_m_s, radii_m, tracer_rows)
    omega_p = np.array(angular_velocities_rad_s, float)
    omega_p[~keep] = 0.0
    new_index = np.cumsum(keep) - 1
    rows = new_index[tracer_rows]
    pos, vel, omega_p = pos[keep], vel[keep], omega_p[keep]
    for row in rows:
        omega_p[row] = 0.0
    return RotatingBed(positions_m=pos, velocities_m_s=vel, angular_velocities_rad_s=omega_p,
                       radii_m=radii_m[keep], densities_kg_m3=densities_kg_m3[keep],
                       tracer_rows=np.asarray(rows, np.int64),
                       n_removed=int(np.count_nonzero(~keep)))


def choose_bed_tracks(scene: Scene, n_particles: int, tracer_rows) -> np.ndarray:
    """Rows of the bed particles whose paths are written.

    ``round([output] bed_track_fraction * n_bed)`` bed particles drawn without
    replacement from the generator seeded with ``[seed, 1]``, sorted.

    Returns
    -------
    ndarray of int64
    """
    frac = scene.output.bed_track_fraction
    bed_ids = np.setdiff1d(np.arange(n_particles), np.asarray(tracer_rows))
    k = int(round(frac * bed_ids.size))
    if k == 0:
        return np.zeros(0, np.int64)
    rng = np.random.default_rng([scene.seed, 1])
    return np.sort(rng.choice(bed_ids, size=k, replace=False)).astype(np.int64)


def physics_key(scene: Scene) -> str:
    """The scene as TOML text without the keys a resume may change.

    The rotation time, the checkpoint interval and the title do not change what is
    simulated up to a checkpoint; every other key does. The scene is not modified.
    """
    key = dataclasses.replace(
        scene, title="", time=dataclasses.replace(scene.time, duration_s=1.0),
        checkpoint=dataclasses.replace(scene.checkpoint, interval_wall_s=1.0))
    return scene_to_toml(key)
