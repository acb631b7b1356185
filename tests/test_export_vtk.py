"""``tumbler export RUN.h5 --vtk DIR``: snapshots and wall as VTU files, read back with meshio."""

import re
from pathlib import Path

import meshio
import numpy as np
import pytest

from compare.kinematic import kinematic_metadata
from sim.build import wall_centres
from sim.output import RunOutput, provenance
from sim.scene import parse_scene
from sim.vtk import export_vtk, sphere_surface, wall_positions
from tumblerlab.app.cli import main

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def _run_file(path, wall):
    text = (SAMPLES / f"sim_{wall}.toml").read_text()
    scene = parse_scene(text)
    out = RunOutput.create(path, kinematic_metadata(wall_kind="rough" if wall == "rough"
                                                    else "smooth"),
                           text, scene.title, provenance())
    n = 5
    rng = np.random.default_rng(0)
    out.write_particles(np.arange(n), np.linspace(3e-3, 4e-3, n), np.full(n, 2500.0),
                        np.array([1, 0, 0, 0, 0], bool))
    snaps = []
    for k in range(3):
        p, v, w = rng.normal(0, 0.01, (n, 3)), rng.normal(0, 0.1, (n, 3)), rng.normal(0, 1, (n, 3))
        out.add_snapshot(0.1 * k, 100 * k, p, v, w)
        snaps.append((p, v))
    out.flush()
    return scene, snaps


def test_rough_run_to_vtk_and_back(tmp_path):
    scene, snaps = _run_file(tmp_path / "run.h5", "rough")
    res = export_vtk(tmp_path / "run.h5", tmp_path / "vtk")
    assert res["snapshots"] == 3 and res["particles"] == 5
    centres = wall_centres(scene)
    assert res["wall_particles"] == len(centres) > 100
    for k, (p, v) in enumerate(snaps):
        m = meshio.read(tmp_path / "vtk" / f"particles_{k:04d}.vtu")
        assert len(m.points) == 5
        np.testing.assert_allclose(m.points, p)
        np.testing.assert_allclose(m.point_data["velocity_m_s"], v)
        np.testing.assert_array_equal(m.point_data["id"], np.arange(5))
        np.testing.assert_allclose(m.point_data["radius_m"], np.linspace(3e-3, 4e-3, 5))
        w = meshio.read(tmp_path / "vtk" / f"wall_{k:04d}.vtu")
        assert len(w.points) == len(centres)
        np.testing.assert_allclose(w.point_data["radius_m"], 3e-3)
        # the wall turns with the tumbler: omega t about +x
        np.testing.assert_allclose(w.points, wall_positions(centres, scene.tumbler.omega_rad_s,
                                                            0.1 * k), atol=1e-12)
    np.testing.assert_allclose(wall_positions(centres, 1.0, np.pi)[:, 1:], -centres[:, 1:],
                               atol=1e-12)
    pvd = (tmp_path / "vtk" / "particles.pvd").read_text()
    assert re.findall(r'timestep="([^"]+)"', pvd) == ["0", "0.1", "0.2"]
    assert "particles_0002.vtu" in pvd


def test_smooth_wall_is_a_sphere_surface(tmp_path, capsys):
    _run_file(tmp_path / "run.h5", "smooth")
    assert main(["export", str(tmp_path / "run.h5"), "--vtk", str(tmp_path / "vtk"),
                 "--every", "2"]) == 0
    assert "2 snapshot(s) of 5 particles" in capsys.readouterr().out
    w = meshio.read(tmp_path / "vtk" / "wall.vtu")
    radius = np.linalg.norm(w.points, axis=1)
    np.testing.assert_allclose(radius, 0.07)
    tris = w.cells_dict["triangle"]
    assert set(np.unique(tris)) == set(range(len(w.points)))       # every point used
    pts, t = sphere_surface(1.0)
    # a closed surface: every edge is shared by exactly two triangles
    edges = np.sort(np.vstack([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()


def test_user_mistakes_are_one_line(tmp_path, capsys):
    from compare.kinematic import kinematic_track

    kinematic_track(2).write(tmp_path / "track.h5", "tracer0")
    assert main(["export", str(tmp_path / "track.h5"), "--vtk", str(tmp_path / "v")]) == 2
    assert "not a run file" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "track.h5")]) == 2
    assert main(["export", str(tmp_path / "nope.h5"), "--vtk", str(tmp_path / "v")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "nope.h5" in err
    text = (SAMPLES / "sim_smooth.toml").read_text()
    RunOutput.create(tmp_path / "empty.h5", kinematic_metadata(), text, "t", provenance())
    assert main(["export", str(tmp_path / "empty.h5"), "--vtk", str(tmp_path / "v")]) == 2
    assert "snapshot_interval_s" in capsys.readouterr().err
