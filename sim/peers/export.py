"""``tumbler sim SCENE.toml --to-liggghts DIR``: the same scene as a LIGGGHTS deck.

The bed is either placed exactly as ``tumbler sim`` would place it (same
seed, same random non-overlapping positions; LIGGGHTS then settles it for the
scene's settling time), or taken from the last snapshot of a tumblerlab run
(``--from-run RUN.h5``, already settled), so that both engines start from the
same particles.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError

from .liggghts import LiggghtsScene, write_liggghts_deck

__all__ = ["liggghts_scene_from", "export_to_liggghts"]


def liggghts_scene_from(scene, *, from_run=None, duration_s=None,
                        max_sag_fraction=0.005, restart_interval_s=0.25) -> LiggghtsScene:
    """Build the :class:`LiggghtsScene` of a resolved tumblerlab scene."""
    from ..tumbler import initial_bed, wall_centres

    c, t = scene.contact, scene.tumbler
    if from_run is not None:
        positions, radii, rho, is_tracer = _settled_bed(from_run)
        settle_s = 0.0
    else:
        bed = initial_bed(scene, np.random.default_rng(scene.seed))
        positions, radii, rho = bed.positions_m, bed.radii_m, bed.densities_kg_m3
        is_tracer = np.zeros(len(radii), bool)
        is_tracer[bed.tracer_rows] = True
        settle_s = _settle_time(scene)
    centres = wall_centres(scene)
    wall_radii = None if centres is None else np.full(len(centres),
                                                      scene.wall.particle_diameter_m / 2)
    duration = duration_s if duration_s is not None else _duration(scene)
    tracer_dt = scene.output.tracer_interval_s
    shell = (t.radius_m + scene.wall.particle_diameter_m
             if scene.wall.kind == "rough" and scene.wall.backing_shell else None)
    return LiggghtsScene(
        tumbler_radius_m=t.radius_m, omega_rad_s=t.omega_rad_s, gravity_m_s2=t.gravity_m_s2,
        t_c_s=c.collision_time_s, restitution=c.restitution, mu_particle=c.mu_particle,
        mu_wall=c.mu_wall, ks_over_kn=c.ks_over_kn, dt_s=scene.dt_s, duration_s=duration,
        positions_m=positions, radii_m=radii, densities_kg_m3=rho, is_tracer=is_tracer,
        wall_kind=scene.wall.kind, wall_centres_m=centres, wall_radii_m=wall_radii,
        tracer_dump_interval_s=tracer_dt, settle_s=settle_s,
        bed_dump_rows=_bed_track_rows(scene, is_tracer),
        bed_dump_interval_s=scene.output.bed_track_interval_s,
        backing_shell_radius_m=shell, max_sag_fraction=max_sag_fraction,
        restart_interval_s=restart_interval_s,
        label=scene.title or f"{scene.wall.kind} wall")


def _bed_track_rows(scene, is_tracer):
    """Bed rows dumped as tracks: ``[output] bed_track_fraction`` of the bed, drawn the
    way ``tumbler sim`` draws them (the same fraction; the same particles only where the
    bed is the same at the rotation start, i.e. with every bead tracked)."""
    bed_rows = np.flatnonzero(~np.asarray(is_tracer, bool))
    k = int(round(scene.output.bed_track_fraction * bed_rows.size))
    if k == 0:
        return None
    if k == bed_rows.size:
        return bed_rows
    rng = np.random.default_rng([scene.seed, 1])
    return np.sort(rng.choice(bed_rows, size=k, replace=False))


def export_to_liggghts(scene, out_dir, *, from_run=None, duration_s=None,
                       max_sag_fraction=0.005, restart_interval_s=0.25) -> dict:
    """Write the LIGGGHTS deck of ``scene`` to ``out_dir``; return its record.

    ``max_sag_fraction``: largest sag of a mesh sphere's facets, as a fraction of the
    smallest bead diameter. ``restart_interval_s``: simulated time between the restart
    files of the rotation, from which ``in.continue`` goes on (0: none).
    """
    lig = liggghts_scene_from(scene, from_run=from_run, duration_s=duration_s,
                              max_sag_fraction=max_sag_fraction,
                              restart_interval_s=restart_interval_s)
    record = write_liggghts_deck(Path(out_dir), lig)
    from ..scene import scene_to_toml

    (Path(out_dir) / "scene.toml").write_text(scene_to_toml(scene), encoding="utf-8")
    (Path(out_dir) / "case.toml").write_text(case_toml(scene), encoding="utf-8")
    return record


def case_toml(scene) -> str:
    """The ``--metadata`` file for ``tumbler import`` of this deck's dumps."""
    from ..tumbler import track_metadata

    from .metadata import case_metadata_toml

    meta = dataclasses.asdict(track_metadata(scene, ""))
    meta["label"] = f"LIGGGHTS, {scene.wall.kind} wall ({scene.title})"
    for key in ("producer", "package_version"):     # `tumbler import` sets its own
        meta.pop(key)
    return case_metadata_toml(meta, header="case metadata of the LIGGGHTS run, for: tumbler "
                                            "import DUMP -o T.h5 --metadata case.toml "
                                            "--timestep-s DT")


def _settled_bed(run_path):
    import h5py

    from ..output import read_snapshot

    with h5py.File(run_path, "r") as f:
        if "sim/particles" not in f or "sim/snapshots" not in f:
            raise TumblerError(f"{run_path}: needs /sim/particles and /sim/snapshots (run "
                               f"tumbler sim with snapshots switched on)")
        p = f["sim/particles"]
        radii, rho = p["radii_m"][:], p["densities_kg_m3"][:]
        is_tracer = p["is_tracer"][:].astype(bool)
    snap = read_snapshot(run_path, -1)
    return np.asarray(snap["positions_m"], float), radii, rho, is_tracer


def _settle_time(scene) -> float:
    """LIGGGHTS settles for the longest time tumblerlab may settle."""
    return float(scene.settle.max_duration_s)


def _duration(scene) -> float:
    return float(scene.time.duration_s)
