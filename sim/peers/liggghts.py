"""Export a tumbler scene to a LIGGGHTS-PUBLIC 3.8 input deck.

The deck reproduces tumblerlab's contact law exactly where LIGGGHTS allows it:

- ``model hooke/stiffness tangential history`` with ``tangential_damping off``
  and ``absolute_damping off``: ``F_n = k_n delta - gamma_n^L m_eff v_n``, so
  ``gamma_n^L = -2 ln(e) / t_c`` reproduces the paper's damping for every pair
  whatever its masses.
- ``k_n`` is fixed per *type pair* in LIGGGHTS, whereas the paper's
  ``k_n = m_eff [(pi/t_c)^2 + gamma_n^2]`` depends on the pair's masses. The bed
  is therefore split into ``n_size_types`` atom types by mass, each type pair
  getting the ``k_n`` of its mean masses; the contact time of a pair then
  deviates from ``t_c`` by at most half a bin's spread in ``m_eff`` (reported
  in ``deck.json`` as ``max_contact_time_error``). ``k_t = ks_over_kn k_n``.
- Walls have infinite mass in tumblerlab. Rough-wall particles get a density
  ``WALL_DENSITY_FACTOR`` times the bed's, so ``m_eff = m_i`` to 1e-6; they are
  moved rigidly by ``fix move rotate`` (which also sets their spin) and
  excluded from wall-wall neighbour pairs. A smooth wall is an STL icosphere
  fine enough that its facets sag less than ``max_sag_fraction`` of the
  smallest bed diameter. A sphere turning about its centre keeps its shape, so
  the mesh stays still and carries the wall velocity ``omega x r`` as a
  surface velocity (``fix mesh/surface ... surface_ang_vel``): moving the
  81,920 facets of a 14 cm sphere sag-safe for 4 mm beads with ``fix
  move/mesh rotate`` made a run 9 times slower. The mesh fixes are defined
  again at the settle-to-rotate switch, so wall contacts restart their
  tangential history there, as tumblerlab's do. A rough wall's smooth backing
  shell (tumblerlab's ``[wall] backing_shell``) is such a mesh too, at its radius.
- Dumps: the tracers to ``tracer.dump`` at their rate, the tracked bed particles
  (``group tracked``) to ``tracks.dump`` at the bed-track rate, optionally every
  mobile particle to ``all.dump``.
- The normal force is not limited (``limitForce off``), as in tumblerlab.

Files written to the output folder: ``in.tumbler`` (the deck), ``bed.data``
(atoms: id, type, diameter, density, x, y, z), ``sphere.stl`` for a smooth
wall or a backing shell, and ``deck.json`` (every number used, for the cross-validation script).
Run with ``mpirun -np N liggghts -in in.tumbler``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tumblerlab.errors import TumblerError

__all__ = ["LiggghtsScene", "write_liggghts_deck", "icosphere", "write_stl"]

WALL_DENSITY_FACTOR = 1.0e6
# 12 significant digits: 1e-13 m at the 0.07 m scale, well below any drift measured
_DUMP_FORMAT = "%d %d" + " %.12g" * 7


@dataclass
class LiggghtsScene:
    """Everything a LIGGGHTS deck needs, in SI units.

    Parameters
    ----------
    tumbler_radius_m, omega_rad_s, gravity_m_s2 : float
        Sphere radius, rotation rate about +x, gravitational acceleration.
    t_c_s, restitution, mu_particle, mu_wall, ks_over_kn : float
        The contact law (the paper's; ``k_s = ks_over_kn k_n``).
    dt_s, duration_s : float
        Time step and simulated time of the rotation phase.
    positions_m : ndarray of shape (N, 3)
        Initial positions of the mobile particles (bed and tracers).
    radii_m, densities_kg_m3 : ndarray of shape (N,)
    is_tracer : ndarray of bool, shape (N,)
        Particles dumped at ``tracer_dump_interval_s``.
    wall_kind : {"smooth", "rough"}
    wall_centres_m : ndarray of shape (M, 3), optional
        Rough-wall particle centres at t = 0 (the tumbler frame).
    wall_radii_m : ndarray of shape (M,), optional
    tracer_dump_interval_s : float
    all_dump_interval_s : float, optional
        Dump of every mobile particle (0 for none).
    bed_dump_rows : ndarray of int, optional
        Rows of the tracked bed particles, dumped to ``tracks.dump`` every
        ``bed_dump_interval_s`` (tumblerlab's ``[output] bed_track_fraction``).
    bed_dump_interval_s : float
    backing_shell_radius_m : float, optional
        A smooth sphere of this radius behind a rough wall, turning with it
        (tumblerlab's ``[wall] backing_shell``); None for none.
    restart_interval_s : float
        Simulated time between restart files during the rotation (alternately
        ``restart.tumbler.a`` and ``.b``), from which ``in.continue`` goes on
        after a job ends early; 0 for none.
    n_size_types : int
        Atom types the bed is split into by mass.
    settle_s : float
        Settling time [s] under gravity in the still tumbler before the
        rotation starts (0 when the positions are already settled); the step
        counter is reset when the rotation starts, so dump times count from it.
    """

    tumbler_radius_m: float
    omega_rad_s: float
    gravity_m_s2: float
    t_c_s: float
    restitution: float
    mu_particle: float
    mu_wall: float
    ks_over_kn: float
    dt_s: float
    duration_s: float
    positions_m: np.ndarray
    radii_m: np.ndarray
    densities_kg_m3: np.ndarray
    is_tracer: np.ndarray
    wall_kind: str = "smooth"
    wall_centres_m: np.ndarray | None = None
    wall_radii_m: np.ndarray | None = None
    tracer_dump_interval_s: float = 0.01
    all_dump_interval_s: float = 0.0
    bed_dump_rows: np.ndarray | None = None
    bed_dump_interval_s: float = 0.0
    backing_shell_radius_m: float | None = None
    restart_interval_s: float = 0.0
    n_size_types: int = 5
    settle_s: float = 0.0
    max_sag_fraction: float = 0.005
    label: str = ""
    extra: dict = field(default_factory=dict)


def icosphere(level: int):
    """Vertices (V, 3) on the unit sphere and triangles (F, 3), outward-ordered."""
    t = (1 + 5 ** 0.5) / 2
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    v = [np.array(p, float) / np.linalg.norm(p) for p in verts]
    f = faces
    for _ in range(level):
        cache, new_faces = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = v[a] + v[b]
                v.append(m / np.linalg.norm(m))
                cache[key] = len(v) - 1
            return cache[key]

        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = new_faces
    return np.array(v), np.array(f, dtype=np.int64)


def _sag_fraction(level: int) -> float:
    """Largest depth of a facet below the sphere, as a fraction of the radius."""
    v, f = icosphere(level) if level <= 3 else (None, None)
    if v is not None:
        centres = v[f].mean(axis=1)
        return float(1 - np.linalg.norm(centres, axis=1).min())
    # each subdivision halves the edge: sag scales as edge^2
    return _sag_fraction(3) / 4 ** (level - 3)


def write_stl(path, vertices, faces, name="sphere"):
    """Write an ASCII STL of a triangle mesh."""
    with open(path, "w") as fh:
        fh.write(f"solid {name}\n")
        for tri in faces:
            a, b, c = vertices[tri]
            n = np.cross(b - a, c - a)
            n /= np.linalg.norm(n)
            fh.write(f" facet normal {n[0]:.9e} {n[1]:.9e} {n[2]:.9e}\n  outer loop\n")
            for p in (a, b, c):
                fh.write(f"   vertex {p[0]:.9e} {p[1]:.9e} {p[2]:.9e}\n")
            fh.write("  endloop\n endfacet\n")
        fh.write(f"endsolid {name}\n")


def _check(scene: LiggghtsScene):
    n = len(scene.radii_m)
    if scene.positions_m.shape != (n, 3) or scene.densities_kg_m3.shape != (n,) \
            or scene.is_tracer.shape != (n,):
        raise TumblerError("LIGGGHTS export: positions (N, 3), radii, densities and is_tracer "
                           "(N,) must describe the same particles")
    if scene.wall_kind not in ("smooth", "rough"):
        raise TumblerError(f"LIGGGHTS export: wall_kind must be smooth or rough; got "
                           f"{scene.wall_kind!r}")
    if scene.wall_kind == "rough" and (scene.wall_centres_m is None or scene.wall_radii_m is None):
        raise TumblerError("LIGGGHTS export: a rough wall needs its wall-particle centres and radii")
    if scene.bed_dump_rows is not None and len(scene.bed_dump_rows) and (
            scene.bed_dump_interval_s <= 0 or np.max(scene.bed_dump_rows) >= n
            or np.min(scene.bed_dump_rows) < 0):
        raise TumblerError("LIGGGHTS export: bed_dump_rows must be rows of the mobile particles "
                           "and bed_dump_interval_s positive")


def _types(scene: LiggghtsScene):
    """Atom type of each mobile particle and the representative mass of each type."""
    mass = 4 / 3 * math.pi * scene.radii_m ** 3 * scene.densities_kg_m3
    bed = ~scene.is_tracer
    types = np.zeros(len(mass), np.int64)
    type_mass = []
    if bed.any():
        n_bins = max(1, min(scene.n_size_types, int(bed.sum())))
        edges = np.quantile(mass[bed], np.linspace(0, 1, n_bins + 1))
        idx = np.clip(np.searchsorted(edges, mass[bed], side="right") - 1, 0, n_bins - 1)
        types[bed] = idx + 1
        for k in range(n_bins):
            sel = mass[bed][idx == k]
            type_mass.append(float(sel.mean()) if sel.size else float(mass[bed].mean()))
    # each distinct tracer mass gets its own type
    for m in np.unique(mass[scene.is_tracer]):
        type_mass.append(float(m))
        types[scene.is_tracer & (mass == m)] = len(type_mass)
    return types, np.array(type_mass), mass


def _contact_tables(scene, type_mass):
    """k_n, k_t, gamma_n (LIGGGHTS, non-absolute) and mu for every type pair incl. the wall."""
    n_mobile = len(type_mass)
    n_types = n_mobile + 1  # last type: the wall (particles or mesh)
    ln_e = math.log(scene.restitution) if scene.restitution > 0 else -math.inf
    gamma = ln_e / scene.t_c_s
    kn = np.zeros((n_types, n_types))
    mu = np.zeros((n_types, n_types))
    for a in range(n_types):
        for b in range(n_types):
            if a < n_mobile and b < n_mobile:
                m_eff = type_mass[a] * type_mass[b] / (type_mass[a] + type_mass[b])
                mu[a, b] = scene.mu_particle
            else:
                m_eff = type_mass[min(a, b)] if min(a, b) < n_mobile else type_mass.mean()
                mu[a, b] = scene.mu_wall
            kn[a, b] = m_eff * ((math.pi / scene.t_c_s) ** 2 + gamma ** 2)
    kt = scene.ks_over_kn * kn
    gamman = np.full((n_types, n_types), -2.0 * gamma)
    return kn, kt, gamman, mu


def _max_contact_time_error(scene, types, mass, type_mass):
    """Largest relative deviation of a pair's contact time from t_c due to per-type k_n."""
    worst = 0.0
    for t in np.unique(types):
        m = mass[types == t]
        # t_c scales as sqrt(m_eff / k_n): same-type pairs with the type's extreme masses
        for mi in (m.min(), m.max()):
            ratio = math.sqrt(mi / type_mass[t - 1])
            worst = max(worst, abs(ratio - 1))
    return worst


def _matrix(name, table):
    n = table.shape[0]
    values = " ".join(f"{v:.9g}" for v in table.ravel())
    return f"fix m_{name} all property/global {name} peratomtypepair {n} {values}"


def _mesh_wall_lines(wall_type, omega_rad_s, stl="sphere.stl"):
    """A still STL sphere whose surface turns at ``omega_rad_s`` about +x, as a wall."""
    turning = (f" surface_ang_vel origin 0.0 0.0 0.0 axis 1.0 0.0 0.0 omega {omega_rad_s:.12g}"
               if omega_rad_s else "")
    return [f"fix cad all mesh/surface file {stl} type {wall_type}{turning}",
            "fix walls mobile wall/gran model hooke/stiffness tangential history mesh n_meshes 1 "
            "meshes cad tangential_damping off absolute_damping off limitForce off"]


def _sphere_level(radius_m, max_sag_m):
    """Smallest icosphere level (3 to 8) whose facets sag less than ``max_sag_m``."""
    level = 3
    while _sag_fraction(level) * radius_m > max_sag_m and level < 8:
        level += 1
    return level


def _group_lines(name, ids, per_line=400):
    """``group NAME id ...`` commands (repeated: a group command adds to the group)."""
    ids = [str(int(i)) for i in ids]
    return [f"group {name} id {' '.join(ids[k:k + per_line])}"
            for k in range(0, len(ids), per_line)]


def write_liggghts_deck(out_dir, scene: LiggghtsScene) -> dict:
    """Write the deck and its data files; return the numbers recorded in ``deck.json``."""
    _check(scene)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    types, type_mass, mass = _types(scene)
    wall_type = len(type_mass) + 1
    tracer_types = sorted(set(types[scene.is_tracer].tolist()))
    kn, kt, gamman, mu = _contact_tables(scene, type_mass)
    n_types = wall_type
    r_max = float(max(scene.radii_m.max(), scene.wall_radii_m.max()
                      if scene.wall_kind == "rough" else 0.0))
    half = scene.tumbler_radius_m + 2.5 * r_max + 1e-3

    atoms = [(i + 1, int(types[i]), 2 * scene.radii_m[i], scene.densities_kg_m3[i],
              *scene.positions_m[i]) for i in range(len(types))]
    n_mobile = len(atoms)
    if scene.wall_kind == "rough":
        rho_wall = WALL_DENSITY_FACTOR * float(np.median(scene.densities_kg_m3))
        for k, (c, r) in enumerate(zip(scene.wall_centres_m, scene.wall_radii_m)):
            atoms.append((n_mobile + k + 1, wall_type, 2 * r, rho_wall, *c))
    with open(out / "bed.data", "w") as fh:
        fh.write(f"tumblerlab scene for LIGGGHTS {scene.label}\n\n{len(atoms)} atoms\n"
                 f"{n_types} atom types\n\n")
        for axis in "xyz":
            fh.write(f"{-half:.9g} {half:.9g} {axis}lo {axis}hi\n")
        fh.write("\nAtoms\n\n")
        for a in atoms:
            fh.write(f"{a[0]} {a[1]} {a[2]:.9g} {a[3]:.9g} {a[4]:.12g} {a[5]:.12g} {a[6]:.12g}\n")

    d_min = 2 * float(scene.radii_m.min())
    mesh_radius = scene.tumbler_radius_m if scene.wall_kind == "smooth" \
        else scene.backing_shell_radius_m
    level = _sphere_level(mesh_radius or scene.tumbler_radius_m,
                          scene.max_sag_fraction * d_min)
    if mesh_radius:
        v, f = icosphere(level)
        write_stl(out / "sphere.stl", v * mesh_radius, f)

    period_s = 2 * math.pi / scene.omega_rad_s if scene.omega_rad_s else 0.0
    n_steps = int(round(scene.duration_s / scene.dt_s))
    tracer_every = max(1, int(round(scene.tracer_dump_interval_s / scene.dt_s)))
    restart_every = max(1, int(round(scene.restart_interval_s / scene.dt_s))) \
        if scene.restart_interval_s > 0 else 0
    header = ["atom_style granular", "atom_modify map array", "boundary f f f", "newton off",
              "communicate single vel yes", "units si"]
    settings = [
        f"neighbor {0.5 * r_max:.6g} bin",
        "neigh_modify delay 0",
        f"group mobile type {' '.join(str(t) for t in range(1, wall_type))}",
        f"group tracer type {' '.join(str(t) for t in tracer_types)}" if tracer_types else "",
        f"fix m_E all property/global youngsModulus peratomtype {' '.join(['5.1e6'] * n_types)}",
        f"fix m_nu all property/global poissonsRatio peratomtype {' '.join(['0.3'] * n_types)}",
        _matrix("kn", kn), _matrix("kt", kt), _matrix("gamman", gamman),
        _matrix("gammat", np.zeros_like(kn)),
        _matrix("coefficientFriction", mu),
        "pair_style gran model hooke/stiffness tangential history tangential_damping off "
        "absolute_damping off limitForce off",
        "pair_coeff * *",
        f"timestep {scene.dt_s:.9g}",
        f"fix gravi all gravity {scene.gravity_m_s2:.9g} vector 0.0 0.0 -1.0",
    ]
    if scene.wall_kind == "rough":
        settings += [f"group wall type {wall_type}",
                     f"neigh_modify exclude type {wall_type} {wall_type}"]
    turning = []   # the walls once the rotation runs
    if scene.wall_kind == "rough" and scene.omega_rad_s:
        turning.append(f"fix spin wall move rotate 0.0 0.0 0.0 1.0 0.0 0.0 {period_s:.12g}")
    if mesh_radius:   # the smooth wall, or the smooth backing shell behind a rough one
        turning += _mesh_wall_lines(wall_type, scene.omega_rad_s)
    integrate = ["fix integr mobile nve/sphere", "compute ke mobile ke",
                 "thermo_style custom step atoms c_ke cpu", "thermo 5000",
                 "thermo_modify lost ignore norm no"]
    bed_rows = np.asarray(scene.bed_dump_rows if scene.bed_dump_rows is not None else [], int)
    groups = _group_lines("tracked", np.sort(bed_rows) + 1) if bed_rows.size else []

    def dumps(part=""):
        out_lines = []
        if tracer_types:
            out_lines += [f"dump dtracer tracer custom {tracer_every} tracer{part}.dump id type "
                          f"x y z vx vy vz radius", f'dump_modify dtracer format "{_DUMP_FORMAT}"']
        if bed_rows.size:
            every = max(1, int(round(scene.bed_dump_interval_s / scene.dt_s)))
            out_lines += [f"dump dbed tracked custom {every} tracks{part}.dump id type x y z vx "
                          f"vy vz radius", f'dump_modify dbed format "{_DUMP_FORMAT}"']
        if scene.all_dump_interval_s > 0:
            every = max(1, int(round(scene.all_dump_interval_s / scene.dt_s)))
            out_lines += [f"dump dall mobile custom {every} all{part}.dump id type x y z vx vy "
                          f"vz radius", f'dump_modify dall format "{_DUMP_FORMAT}"']
        if restart_every:
            out_lines.append(f"restart {restart_every} restart.tumbler.a restart.tumbler.b")
        return out_lines

    lines = [f"# tumblerlab -> LIGGGHTS-PUBLIC 3.8 deck {scene.label}",
             "# run: mpirun -np N liggghts -in in.tumbler", *header, "read_data bed.data",
             *settings, *groups]
    if mesh_radius:
        lines += _mesh_wall_lines(wall_type, 0.0)
    lines += integrate
    n_settle = int(round(scene.settle_s / scene.dt_s))
    if n_settle > 0:
        lines += [f"run {n_settle}", "reset_timestep 0"]
    if turning:
        lines += (["unfix walls", "unfix cad"] if mesh_radius else []) + turning
    lines += dumps() + [f"run {n_steps}"]
    (out / "in.tumbler").write_text("\n".join(line for line in lines if line) + "\n")
    if restart_every:
        cont = [f"# tumblerlab -> LIGGGHTS-PUBLIC 3.8: continue {scene.label} from a restart "
                f"file of its rotation",
                "# run: mpirun -np N liggghts -in in.continue -var restart restart.tumbler.a "
                "-var part 2",
                "# (the newer of restart.tumbler.a/.b: ls -t restart.tumbler.* | head -1; part "
                "names the new dumps)",
                *header, "read_restart ${restart}", *settings, *groups, *turning, *integrate,
                *dumps(".${part}"), f"run {n_steps} upto"]
        (out / "in.continue").write_text("\n".join(line for line in cont if line) + "\n")

    record = {
        "label": scene.label, "n_mobile": n_mobile, "n_wall_particles": len(atoms) - n_mobile,
        "wall_kind": scene.wall_kind, "n_types": n_types, "wall_type": wall_type,
        "tracer_types": tracer_types, "type_mass_kg": type_mass.tolist(),
        "kn_N_m": kn.tolist(), "kt_N_m": kt.tolist(), "gamman_1_s": gamman.tolist(),
        "mu": mu.tolist(), "dt_s": scene.dt_s, "n_steps": n_steps,
        "tracer_dump_every_steps": tracer_every, "timestep_s_for_import": scene.dt_s,
        "stl_radius_m": mesh_radius,
        "stl_level": level if mesh_radius else None,
        "stl_facets": 20 * 4 ** level if mesh_radius else None,
        "stl_sag_m": _sag_fraction(level) * mesh_radius if mesh_radius else None,
        "backing_shell_radius_m": scene.backing_shell_radius_m,
        "bed_dump_particles": int(bed_rows.size),
        "bed_dump_every_steps": max(1, int(round(scene.bed_dump_interval_s / scene.dt_s)))
        if bed_rows.size else None,
        "n_settle_steps": n_settle, "restart_every_steps": restart_every or None,
        "max_contact_time_error": _max_contact_time_error(scene, types, mass, type_mass),
        "wall_density_factor": WALL_DENSITY_FACTOR if scene.wall_kind == "rough" else None,
        "scene": {k: v for k, v in asdict(scene).items() if not isinstance(v, np.ndarray)
                  and v is not None},
    }
    (out / "deck.json").write_text(json.dumps(record, indent=2, default=float) + "\n")
    return record
