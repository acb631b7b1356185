"""LIGGGHTS export: deck contents, and (when LIGGGHTS is installed) a run whose dump imports."""

import json
import math
import os
import shutil
import sys
import subprocess

import numpy as np
import pytest

from sim.peers.dump import DumpWarning, import_dumps
from sim.peers.liggghts import LiggghtsScene, icosphere, write_liggghts_deck
from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import TrackMetadata, list_tracks, read_track

R, D = 0.02, 0.004


TRACER_META = TrackMetadata(source="simulation", wall_kind="rough", wall_particle_diameter_m=0.002,
                            tumbler_radius_m=R, fill_fraction=0.3, omega_rad_s=math.pi / 2,
                            bed_particle_diameter_m=D, bed_particle_density_kg_m3=1308.0,
                            tracer_diameter_m=D, tracer_density_kg_m3=1308.0, label="LIGGGHTS")

def run_liggghts(deck_dir):
    """Run ``in.tumbler`` of ``deck_dir`` on one MPI rank (as root, as on CI)."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    proc = subprocess.run(["mpirun", "--bind-to", "none", "-np", "1", "liggghts", "-in",
                           "in.tumbler"], cwd=deck_dir, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


def small_scene(kind, duration_s=0.001, **extra):
    rng = np.random.default_rng(0)
    g = np.arange(-R, R, 1.1 * D)
    pts = np.array([(x, y, z) for x in g for y in g for z in g
                    if math.sqrt(x * x + y * y + z * z) < R - D and z < 0])
    radii = D / 2 * rng.uniform(0.95, 1.05, len(pts))
    tracer = np.zeros(len(pts), bool)
    tracer[0] = True
    wc = wr = None
    if kind == "rough":
        v, _ = icosphere(3)
        wc, wr = v * (R + 0.001), np.full(len(v), 0.001)
    return LiggghtsScene(R, math.pi / 2, 9.81, 1e-4, 0.87, 0.7, 0.5, 2 / 7, 2e-6, duration_s,
                         pts, radii, np.full(len(pts), 1308.0), tracer, kind, wc, wr,
                         tracer_dump_interval_s=1e-4, label=kind, **extra)


@pytest.mark.parametrize("kind", ["smooth", "rough"])
def test_deck_encodes_the_paper_contact_law(tmp_path, kind):
    scene = small_scene(kind)
    rec = write_liggghts_deck(tmp_path, scene)
    deck = (tmp_path / "in.tumbler").read_text()
    assert "model hooke/stiffness tangential history" in deck
    assert "limitForce off" in deck and "tangential_damping off" in deck
    n = rec["n_types"]
    kn, gamman, mu = (np.array(rec[k]) for k in ("kn_N_m", "gamman_1_s", "mu"))
    masses = np.array(rec["type_mass_kg"])
    # k_n per type pair reproduces t_c for the representative masses; walls: m_eff = m_i
    gamma = math.log(0.87) / 1e-4
    m_eff = masses[0] * masses[1] / (masses[0] + masses[1])
    assert kn[0, 1] == pytest.approx(m_eff * ((math.pi / 1e-4) ** 2 + gamma ** 2), rel=1e-12)
    assert kn[0, n - 1] == pytest.approx(masses[0] * ((math.pi / 1e-4) ** 2 + gamma ** 2))
    np.testing.assert_allclose(gamman, -2 * gamma)
    assert mu[0, 0] == 0.7 and mu[0, n - 1] == 0.5
    np.testing.assert_allclose(np.array(rec["kt_N_m"]), 2 / 7 * kn)
    assert rec["max_contact_time_error"] < 0.03
    if kind == "rough":
        assert f"neigh_modify exclude type {n} {n}" in deck and "move rotate" in deck
        assert rec["n_wall_particles"] == 642
        assert "mesh/surface" not in deck and not (tmp_path / "sphere.stl").exists()
    else:
        assert (tmp_path / "sphere.stl").exists() and rec["stl_sag_m"] < 0.005 * 0.95 * D
        assert "move/mesh" not in deck and "surface_ang_vel" in deck
    assert "tracks.dump" not in deck and rec["bed_dump_particles"] == 0


def test_deck_backing_shell_and_tracked_bed(tmp_path):
    """A rough wall's backing shell is a turning mesh; tracked beads form a group."""
    n = len(small_scene("rough").radii_m)
    rows = np.arange(1, n, 2)
    scene = small_scene("rough", backing_shell_radius_m=R + 0.002, bed_dump_rows=rows,
                        bed_dump_interval_s=2e-4)
    rec = write_liggghts_deck(tmp_path, scene)
    deck = (tmp_path / "in.tumbler").read_text()
    v = np.array([line.split()[1:4] for line in (tmp_path / "sphere.stl").read_text()
                  .splitlines() if line.strip().startswith("vertex")], dtype=float)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), R + 0.002, rtol=1e-9)
    assert rec["stl_radius_m"] == R + 0.002 and "move rotate" in deck
    assert deck.count("surface_ang_vel") == 1 and "fix walls mobile wall/gran" in deck
    grouped = [int(i) for line in deck.splitlines() if line.startswith("group tracked id")
               for i in line.split()[3:]]
    assert grouped == list(rows + 1) and rec["bed_dump_every_steps"] == 100
    assert "dump dbed tracked custom 100 tracks.dump" in deck
    with pytest.raises(TumblerError, match="bed_dump_rows"):
        write_liggghts_deck(tmp_path, small_scene("rough", bed_dump_rows=np.array([n]),
                                                  bed_dump_interval_s=1e-4))


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="LIGGGHTS (Debian package 'liggghts') is not installed")
@pytest.mark.parametrize("kind", ["smooth", "rough"])
def test_exported_scene_runs_in_liggghts_and_imports(tmp_path, kind):
    n = len(small_scene(kind).radii_m)
    extra = dict(backing_shell_radius_m=R + 0.002, bed_dump_rows=np.arange(1, n),
                 bed_dump_interval_s=5e-4, max_sag_fraction=0.05) if kind == "rough" else {}
    scene = small_scene(kind, **extra)
    rec = write_liggghts_deck(tmp_path, scene)
    run_liggghts(tmp_path)
    meta = TrackMetadata(source="simulation", wall_kind=kind,
                         wall_particle_diameter_m=0.002 if kind == "rough" else 0.0,
                         tumbler_radius_m=R, fill_fraction=0.3, omega_rad_s=math.pi / 2,
                         bed_particle_diameter_m=D, bed_particle_density_kg_m3=1308.0,
                         tracer_diameter_m=D, tracer_density_kg_m3=1308.0, label="LIGGGHTS")
    out = tmp_path / "tracer.h5"
    summary = import_dumps([tmp_path / "tracer.dump"], out, meta,
                           timestep_s=rec["timestep_s_for_import"], progress=False)
    assert summary["tracks"] == 1 and summary["snapshots"] == 11
    tr = read_track(out)
    t = tr.data["t"].to_numpy()
    z0 = scene.positions_m[0, 2]
    # the tracer starts at rest with a 0.4 mm gap below it: free fall for 1 ms (5 um)
    np.testing.assert_allclose(tr.data["z"], z0 - 0.5 * 9.81 * t ** 2, atol=1e-9)
    assert tr.meta.tracer_diameter_m == pytest.approx(2 * scene.radii_m[0], rel=1e-6)
    if kind == "rough":   # every bed particle but the tracer, 3 snapshots
        beds = tmp_path / "beds.h5"
        summary = import_dumps([tmp_path / "tracks.dump"], beds, meta,
                               timestep_s=rec["timestep_s_for_import"], progress=False)
        assert summary["tracks"] == n - 1 and summary["snapshots"] == 3
        assert "p1" not in list_tracks(beds)


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="LIGGGHTS (Debian package 'liggghts') is not installed")
def test_smooth_wall_surface_velocity_drags_a_bead_into_rolling(tmp_path):
    """The still mesh's surface velocity is omega x r: a bead resting at the bottom slides.

    The wall under the bead moves at ``omega R`` along +y. The bead slides with
    acceleration ``mu_wall g`` until it rolls, at ``2/7 omega R`` (a sphere on a belt);
    over 0.3 mm of travel the bowl's curvature changes neither by more than 0.5 %.
    """
    omega = math.pi / 2
    scene = LiggghtsScene(R, omega, 9.81, 1e-4, 0.87, 0.7, 0.5, 2 / 7, 2e-6, 0.004,
                          np.array([[0.0, 0.0, -(R - D / 2)]]), np.array([D / 2]),
                          np.array([1308.0]), np.array([True]), "smooth",
                          tracer_dump_interval_s=1e-4, label="rolling", settle_s=0.06)
    write_liggghts_deck(tmp_path, scene)
    deck = (tmp_path / "in.tumbler").read_text()
    assert "move/mesh" not in deck and f"omega {omega:.12g}" in deck
    run_liggghts(tmp_path)
    rows = [line.split() for line in (tmp_path / "tracer.dump").read_text().splitlines()
            if len(line.split()) == 9 and line[:1].isdigit()]
    vy = np.array(rows, float)[:, 6]
    t = 1e-4 * np.arange(len(vy))
    sliding = (t > 0.2e-3) & (t < 1.4e-3)
    accel = np.polyfit(t[sliding], vy[sliding], 1)[0]
    assert accel == pytest.approx(0.5 * 9.81, rel=0.02)
    assert vy[t < 3e-3].max() == pytest.approx(2 / 7 * omega * R, rel=0.01)
    assert vy.min() >= -1e-9  # dragged along +y, the tumbler frame's sense of rotation


SMALL_SCENE = """\
seed = 3
title = "small rough"
[tumbler]
radius_m = 0.025
fill_fraction = 0.3
[wall]
kind = "rough"
particle_diameter_m = 0.004
[bed]
diameter_m = 0.004
[contact]
collision_time_s = 1e-3
[time]
duration_s = 0.01
[settle]
max_duration_s = 0.01
"""


def test_export_from_scene_places_the_same_bed(tmp_path):
    from sim.peers.export import export_to_liggghts
    from sim.scene import parse_scene
    from sim.tumbler import initial_bed, wall_centres

    scene = parse_scene(SMALL_SCENE)
    rec = export_to_liggghts(scene, tmp_path)
    bed = initial_bed(scene, np.random.default_rng(scene.seed))
    atoms = np.loadtxt((tmp_path / "bed.data").read_text().split("Atoms\n\n")[1].splitlines())
    mobile = atoms[: rec["n_mobile"]]
    np.testing.assert_allclose(mobile[:, 4:7], bed.positions_m, atol=1e-12)
    np.testing.assert_allclose(mobile[:, 2], 2 * bed.radii_m, rtol=1e-8)
    assert rec["n_wall_particles"] == len(wall_centres(scene))
    assert rec["n_settle_steps"] == 500 and rec["n_steps"] == 500  # dt = t_c / 50
    assert rec["backing_shell_radius_m"] == pytest.approx(0.025 + 0.004)  # on by default
    assert "reset_timestep 0" in (tmp_path / "in.tumbler").read_text()
    assert parse_scene((tmp_path / "scene.toml").read_text()) == scene


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="LIGGGHTS (Debian package 'liggghts') is not installed")
def test_cli_export_run_import(tmp_path):
    """tumbler sim --to-liggghts, a LIGGGHTS run of it, tumbler import of its dump."""
    scene = tmp_path / "small.toml"
    scene.write_text(SMALL_SCENE.replace("duration_s = 0.01", "duration_s = 0.004")
                     .replace("max_duration_s = 0.01", "max_duration_s = 0.002"))
    deck = tmp_path / "deck"
    tumbler = [sys.executable, "-m", "tumblerlab.app.cli"]
    out = subprocess.run(tumbler + ["sim", str(scene), "--to-liggghts", str(deck)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    run_liggghts(deck)
    rec = json.loads((deck / "deck.json").read_text())
    imp = subprocess.run(tumbler + ["import", str(deck / "tracer.dump"), "-o",
                                    str(tmp_path / "t.h5"), "--metadata", str(deck / "case.toml"),
                                    "--timestep-s", str(rec["dt_s"])],
                         capture_output=True, text=True)
    assert imp.returncode == 0, imp.stderr
    tr = read_track(tmp_path / "t.h5")
    assert tr.meta.wall_kind == "rough" and tr.meta.source == "simulation"
    # one tracer, dumped every 0.01 s of rotation... at least the step-0 snapshot
    assert len(tr.data) >= 1
    assert np.all(np.linalg.norm(tr.data[["x", "y", "z"]].to_numpy(), axis=1) < 0.025)


def test_cli_stl_resolution_option(tmp_path):
    """--stl-max-sag trades the backing shell's (or smooth wall's) facets for speed."""
    scene = tmp_path / "small.toml"
    scene.write_text(SMALL_SCENE)
    tumbler = [sys.executable, "-m", "tumblerlab.app.cli", "sim", str(scene), "--to-liggghts"]
    facets = {}
    for sag in ("0.02", "0.08"):
        out = subprocess.run(tumbler + [str(tmp_path / sag), "--stl-max-sag", sag],
                             capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        rec = json.loads((tmp_path / sag / "deck.json").read_text())
        assert rec["stl_sag_m"] <= float(sag) * 0.004 * 0.95
        facets[sag] = rec["stl_facets"]
    assert facets["0.08"] < facets["0.02"]
    bad = subprocess.run(tumbler + [str(tmp_path / "bad"), "--stl-max-sag", "0"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--stl-max-sag" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="LIGGGHTS (Debian package 'liggghts') is not installed")
def test_continue_from_a_restart_file(tmp_path):
    """in.continue goes on from a restart file; both dumps import as one path.

    The continued run starts from the restart at 3 ms of a 4 ms rotation (rough wall with a
    backing shell, so that the wall particles' motion and the mesh are both restored). A
    granular restart is not bit-exact (LIGGGHTS restarts with full-step velocities), so the
    tracer's positions at the end agree to 1e-7 m, not exactly.
    """
    scene = small_scene("rough", duration_s=0.004, backing_shell_radius_m=R + 0.002,
                        restart_interval_s=0.001, settle_s=0.002, max_sag_fraction=0.05)
    rec = write_liggghts_deck(tmp_path, scene)
    assert rec["restart_every_steps"] == 500
    run_liggghts(tmp_path)
    # restart files alternate a, b at 500, 1000, 1500, 2000 steps: a holds step 1500
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    proc = subprocess.run(["mpirun", "--bind-to", "none", "-np", "1", "liggghts", "-in",
                           "in.continue", "-var", "restart", "restart.tumbler.a", "-var", "part",
                           "2"], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:]
    whole = import_dumps([tmp_path / "tracer.dump"], tmp_path / "whole.h5", TRACER_META,
                         timestep_s=2e-6, progress=False)
    # the first job "died" just after step 1800: its dump ends there
    text = (tmp_path / "tracer.dump").read_text()
    (tmp_path / "died.dump").write_text(text[:text.index("ITEM: TIMESTEP\n1850\n")])
    with pytest.warns(DumpWarning, match="first 7 snapshots .*1500-1800.*repeat timesteps"):
        joined = import_dumps([tmp_path / "died.dump", tmp_path / "tracer.2.dump"],
                              tmp_path / "joined.h5", TRACER_META, timestep_s=2e-6,
                              progress=False)
    assert joined["snapshots"] == whole["snapshots"] == 41
    a = read_track(tmp_path / "whole.h5").data[["x", "y", "z"]].to_numpy()
    b = read_track(tmp_path / "joined.h5").data[["x", "y", "z"]].to_numpy()
    assert np.array_equal(a[:37], b[:37])                 # the first job's samples, kept
    np.testing.assert_allclose(b[37:], a[37:], atol=1e-7)  # the continuation's
    assert np.linalg.norm(a[-1] - a[30]) > 1e-6           # the tracer did move meanwhile
