"""A run's snapshots as VTK files for ParaView (``tumbler export RUN.h5 --vtk DIR``).

Writes, with :mod:`meshio`, into ``DIR``::

    particles_0000.vtu ...   one per snapshot: every mobile particle as a vertex, point data
                             id, radius_m, velocity_m_s (3), angular_velocity_rad_s (3),
                             is_tracer
    particles.pvd            the time series (ParaView: File > Open, then Play)
    wall_0000.vtu ...        rough wall: its fixed particles at each snapshot's time, turned
                             by omega t about x from their rotating-frame centres; point
                             data id, radius_m, velocity_m_s (omega x r)
    wall.vtu                 smooth wall: the sphere of radius R as a triangulated surface
    wall.pvd                 the wall's series (the one surface at every time if smooth)

Positions are in metres in the tumbler frame (``tumblerlab.frame``); ``t`` of the series
is the snapshot's time [s]. In ParaView, show the particles with the *Point Gaussian*
representation and *Scale by array* ``radius_m`` (or a *Glyph* filter: sphere, scale by
``radius_m``, factor 2) to see them at size.
"""

from __future__ import annotations

import json
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from tumblerlab.errors import TumblerError

__all__ = ["export_vtk", "sphere_surface", "wall_positions", "write_pvd"]


def sphere_surface(radius_m: float, n_lat: int = 24, n_lon: int = 48):
    """A UV sphere: points (P, 3) [m] and triangles (T, 3) of point indices."""
    theta = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.column_stack([np.cos(t).ravel(), (np.sin(t) * np.cos(p)).ravel(),
                            (np.sin(t) * np.sin(p)).ravel()])
    points = radius_m * np.vstack([[1.0, 0.0, 0.0], ring, [-1.0, 0.0, 0.0]])
    tris = []
    ring_index = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):                                   # cap at +x
        tris.append((0, ring_index(0, j), ring_index(0, j + 1)))
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = ring_index(i, j), ring_index(i, j + 1)
            c, d = ring_index(i + 1, j), ring_index(i + 1, j + 1)
            tris += [(a, c, b), (b, c, d)]
    last = len(points) - 1
    for j in range(n_lon):                                   # cap at -x
        tris.append((last, ring_index(n_lat - 2, j + 1), ring_index(n_lat - 2, j)))
    return points, np.asarray(tris, dtype=np.int64)


def wall_positions(centres_m, omega_rad_s: float, t_s: float):
    """Rotating-frame wall centres turned by ``omega t`` about ``+x`` (the lab positions)."""
    c = np.asarray(centres_m, float)
    a = omega_rad_s * t_s
    ca, sa = np.cos(a), np.sin(a)
    return np.column_stack([c[:, 0], ca * c[:, 1] - sa * c[:, 2], sa * c[:, 1] + ca * c[:, 2]])


def write_pvd(path, entries):
    """A ParaView collection file: ``entries`` of (time [s], file name relative to it)."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, name in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(name)}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    Path(path).write_text("\n".join(lines))


def _points(points, point_data):
    import meshio

    n = len(points)
    return meshio.Mesh(np.asarray(points, float), [("vertex", np.arange(n).reshape(-1, 1))],
                       point_data=point_data)


def export_vtk(run_path, out_dir, *, wall: bool = True, every: int = 1) -> dict:
    """Write a run's snapshots (and its wall) as VTU files with ``.pvd`` series.

    Parameters
    ----------
    run_path : str or Path
        A run file of ``tumbler sim`` with snapshots (``[output] snapshot_interval_s``).
    out_dir : str or Path
        Folder to write into (created).
    wall : bool
        Also write the wall.
    every : int
        Write every ``every``-th snapshot.

    Returns
    -------
    dict
        ``snapshots`` (written), ``particles`` (per snapshot), ``wall_kind``,
        ``wall_particles`` (0 for a smooth wall), ``files`` (paths).

    Raises
    ------
    TumblerError
        Not a run file, or a run without snapshots.
    """
    import h5py
    import meshio

    from .build import wall_centres
    from .scene import parse_scene

    run_path = Path(run_path)
    if every < 1:
        raise TumblerError(f"every = {every}: expected a positive integer")
    try:
        f = h5py.File(run_path, "r")
    except (OSError, FileNotFoundError) as exc:
        raise TumblerError(f"{run_path}: cannot be read as a run file ({exc})") from None
    with f:
        if "sim" not in f:
            raise TumblerError(f"{run_path}: not a run file of tumbler sim (no /sim group); "
                               f"only simulations hold snapshots")
        g = f["sim"]
        if "snapshots" not in g or "t_s" not in g["snapshots"] or \
                g["snapshots"]["t_s"].shape[0] == 0:
            raise TumblerError(f"{run_path}: the run holds no snapshots; set [output] "
                               f"snapshot_interval_s in the scene and run it again")
        scene = parse_scene(g.attrs["scene_toml"], f"{run_path}: /sim scene_toml")
        s, p = g["snapshots"], g["particles"]
        ids = p["ids"][()]
        radii = p["radii_m"][()]
        is_tracer = p["is_tracer"][()].astype(np.int8) if "is_tracer" in p \
            else np.zeros(len(ids), np.int8)
        times = s["t_s"][()]
        rows = range(0, len(times), every)
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files, series = [], []
        for k, i in enumerate(rows):
            name = f"particles_{k:04d}.vtu"
            mesh = _points(s["positions_m"][i], {
                "id": ids.astype(np.int64), "radius_m": radii.astype(float),
                "velocity_m_s": s["velocities_m_s"][i].astype(float),
                "angular_velocity_rad_s": s["angular_velocities_rad_s"][i].astype(float),
                "is_tracer": is_tracer})
            meshio.write(out / name, mesh)
            files.append(out / name)
            series.append((float(times[i]), name))
    write_pvd(out / "particles.pvd", series)
    files.append(out / "particles.pvd")
    n_wall = 0
    if wall:
        omega = scene.tumbler.omega_rad_s
        centres = wall_centres(scene)
        wall_series = []
        if centres is None:
            pts, tris = sphere_surface(scene.tumbler.radius_m)
            meshio.write(out / "wall.vtu", meshio.Mesh(pts, [("triangle", tris)]))
            files.append(out / "wall.vtu")
            wall_series = [(t, "wall.vtu") for t, _ in series]
        else:
            n_wall = len(centres)
            wall_r = np.full(n_wall, scene.wall.particle_diameter_m / 2)
            wall_ids = np.arange(n_wall, dtype=np.int64)
            for k, (t, _) in enumerate(series):
                pos = wall_positions(centres, omega, t)
                vel = np.column_stack([np.zeros(n_wall), -omega * pos[:, 2], omega * pos[:, 1]])
                name = f"wall_{k:04d}.vtu"
                meshio.write(out / name, _points(pos, {"id": wall_ids, "radius_m": wall_r,
                                                       "velocity_m_s": vel}))
                files.append(out / name)
                wall_series.append((t, name))
        write_pvd(out / "wall.pvd", wall_series)
        files.append(out / "wall.pvd")
    (out / "export.json").write_text(json.dumps({
        "run": str(run_path), "snapshots": len(series), "particles": int(len(ids)),
        "wall_kind": scene.wall.kind, "wall_particles": n_wall,
        "units": {"positions": "m", "radius_m": "m", "velocity_m_s": "m/s",
                  "angular_velocity_rad_s": "rad/s", "time": "s"}}, indent=2) + "\n")
    files.append(out / "export.json")
    return {"snapshots": len(series), "particles": int(len(ids)), "wall_kind": scene.wall.kind,
            "wall_particles": n_wall, "files": files}
