"""``tumbler import``: LAMMPS / LIGGGHTS custom dumps into track files."""

import gzip
import subprocess
import sys

import numpy as np
import pytest

from sim.peers.dump import AxisMap, DumpWarning, import_dumps, read_dump
from tumblerlab import frame
from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import TrackMetadata, read_track, read_tracks

META_TOML = """\
source = "simulation"
wall_kind = "rough"
wall_particle_diameter_m = 0.004
tumbler_radius_m = 0.07
fill_fraction = 0.3
omega_rad_s = 1.5707963
bed_particle_diameter_m = 0.004
bed_particle_density_kg_m3 = 1308.0
tracer_diameter_m = 0.004
tracer_density_kg_m3 = 1308.0
label = "LIGGGHTS test"
"""


def snapshot(step, rows, columns="id type x y z vx vy vz radius", time=None,
             box="-0.07 0.07\n-0.07 0.07\n-0.07 0.07\n"):
    text = f"ITEM: TIMESTEP\n{step}\n"
    if time is not None:
        text += f"ITEM: TIME\n{time}\n"
    text += f"ITEM: NUMBER OF ATOMS\n{len(rows)}\nITEM: BOX BOUNDS pp pp pp\n{box}"
    text += f"ITEM: ATOMS {columns}\n" + "".join(" ".join(str(v) for v in r) + "\n" for r in rows)
    return text


def rows_at(step):
    # atom 1: a tracer moving along x; atom 2: a wall particle (type 2); atom 3: bed
    return [(2, 2, 0.0, 0.0, -0.072, 0, 0, 0, 0.002),
            (1, 1, 0.001 * (step % 20_000) / 1000, 0.01, -0.05, 0.1, 0, 0, 0.0015),  # stays inside
            (3, 1, -0.02, 0.0, -0.06, 0, 0, 0, 0.002)]


def meta():
    return TrackMetadata(source="simulation", wall_kind="rough", wall_particle_diameter_m=0.004,
                         tumbler_radius_m=0.07, fill_fraction=0.3, omega_rad_s=np.pi / 2,
                         bed_particle_diameter_m=0.004, bed_particle_density_kg_m3=1308.0,
                         tracer_diameter_m=0.004, tracer_density_kg_m3=1308.0)


def test_import_selected_types_with_velocity_and_radius(tmp_path):
    dump = tmp_path / "run.dump"
    dump.write_text("".join(snapshot(s, rows_at(s)) for s in range(0, 5000, 1000)))
    out = tmp_path / "t.h5"
    summary = import_dumps([dump], out, meta(), timestep_s=2e-6, types=[1], progress=False)
    assert summary == {"snapshots": 5, "tracks": 2, "samples": 10, "truncated": False,
                       "overlapping_snapshots": 0}
    tracks = read_tracks(out)
    assert sorted(tracks) == ["p1", "p3"]
    tracer = tracks["p1"]
    np.testing.assert_allclose(tracer.data["t"], np.arange(5) * 1000 * 2e-6)
    np.testing.assert_allclose(tracer.data["x"], 0.001 * np.arange(5), atol=1e-15)
    np.testing.assert_allclose(tracer.data["vx"], 0.1)
    assert list(tracer.data["frame"]) == [0, 1000, 2000, 3000, 4000]
    assert tracer.meta.tracer_diameter_m == pytest.approx(0.003)
    assert tracks["p3"].meta.tracer_diameter_m == pytest.approx(0.004)


def test_chunks_fit_the_import_so_short_imports_stay_small(tmp_path):
    import h5py

    dump = tmp_path / "run.dump"
    dump.write_text("".join(snapshot(s, rows_at(s)) for s in range(0, 150_000, 1000)))
    short, long = tmp_path / "short.h5", tmp_path / "long.h5"
    import_dumps([dump], short, meta(), timestep_s=2e-6, progress=False)
    import_dumps([dump], long, meta(), timestep_s=2e-6, chunk_snapshots=100, progress=False)
    with h5py.File(short) as a, h5py.File(long) as b:
        # 150 snapshots in one batch: one chunk of 150 samples (not 4096) per column
        # of the set of the particles present throughout
        assert a["sets/atoms/x"].chunks[0] == 150 and a["sets/atoms/x"].shape[0] == 150
        # batches of 100: chunks of 100, the tracks still whole and in order
        assert b["sets/atoms/x"].chunks[0] == 100 and b["sets/atoms/x"].shape[0] == 150
    np.testing.assert_array_equal(read_track(long, "p1").data["x"],
                                  read_track(short, "p1").data["x"])
    assert short.stat().st_size < 200_000


def test_deleted_atoms_are_lost_samples_and_inserted_ones_tracks_of_their_own(tmp_path):
    """The first chunk's steady atoms (ids 1, 3, 10: names sorted as text, p1 < p10 < p3)
    form the set; atom 3 deleted at step 3000 has those samples lost, atom 12 inserted
    at step 2000 is a track of its own, and every reader returns what was dumped."""
    import h5py

    def rows(step):
        r = [(10, 1, 0.001 * step / 1000, 0.02, -0.05, 0.1, 0, 0, 0.002)] + rows_at(step)
        if step >= 3000:
            r = [row for row in r if row[0] != 3]
        if step >= 2000:
            r.append((12, 1, 0.0, -0.01, -0.04, 0, 0.2, 0, 0.002))
        return r[::-1]                       # ids out of order in the dump

    dump = tmp_path / "run.dump"
    dump.write_text("".join(snapshot(s, rows(s)) for s in range(0, 5000, 1000)))
    out = tmp_path / "t.h5"
    summary = import_dumps([dump], out, meta(), timestep_s=2e-6, types=[1],
                           chunk_snapshots=2, progress=False)
    assert summary["tracks"] == 4 and summary["samples"] == 3 * 5 - 2 + 3
    with h5py.File(out) as f:
        assert [n.decode() for n in f["sets/atoms/names"][:]] == ["p1", "p10", "p3"]
        assert "p12" in f["tracks"]
    tracks = read_tracks(out)
    lost = (tracks["p3"].data["flags"].to_numpy() & 1) != 0
    assert list(lost) == [False, False, False, True, True]
    assert np.isnan(tracks["p3"].data["x"].to_numpy()[lost]).all()
    np.testing.assert_allclose(tracks["p10"].data["x"], 0.001 * np.arange(5), atol=1e-15)
    np.testing.assert_allclose(tracks["p10"].data["vx"], 0.1)
    assert list(tracks["p12"].data["frame"]) == [2000, 3000, 4000]
    np.testing.assert_allclose(tracks["p12"].data["vy"], 0.2)
    assert tracks["p1"].meta.tracer_diameter_m == pytest.approx(0.003)
    assert tracks["p12"].meta.tracer_diameter_m == pytest.approx(0.004)


def test_axis_map_origin_scale_and_item_time(tmp_path):
    # dump in millimetres, rotation axis along dump z, dump y is up, centre at (100, 100, 100)
    rows = [(1, 1, 110.0, 130.0, 70.0)]
    dump = tmp_path / "mm.dump"
    dump.write_text(snapshot(10, rows, "id type x y z", time=0.5)
                    + snapshot(20, rows, "id type x y z", time=1.0))
    amap = AxisMap(axes="+z,+x,+y", origin=(100.0, 100.0, 100.0), scale_m=1e-3)
    import_dumps([dump], tmp_path / "o.h5", meta(), axis_map=amap, progress=False)
    tr = read_track(tmp_path / "o.h5")
    np.testing.assert_allclose(tr.data[["x", "y", "z"]].to_numpy()[0], [-0.030, 0.010, 0.030])
    np.testing.assert_allclose(tr.data["t"], [0.5, 1.0])


def test_mirror_axis_map_is_refused():
    with pytest.raises(TumblerError, match="mirror"):
        AxisMap(axes="+y,+x,+z").matrix()
    with pytest.raises(TumblerError, match="used once"):
        AxisMap(axes="+x,+x,+z").matrix()


def test_scaled_coordinates(tmp_path):
    rows = [(1, 1, 0.5, 0.25, 0.75)]
    dump = tmp_path / "s.dump"
    dump.write_text(snapshot(1, rows, "id type xs ys zs"))
    import_dumps([dump], tmp_path / "s.h5", meta(), timestep_s=1e-5, progress=False)
    tr = read_track(tmp_path / "s.h5")
    np.testing.assert_allclose(tr.data[["x", "y", "z"]].to_numpy()[0], [0.0, -0.035, 0.035])


def test_rotating_frame_dump_is_turned_back(tmp_path):
    # a particle fixed in the rotating frame must turn as a solid body in the tumbler frame
    omega = np.pi / 2
    dump = tmp_path / "rot.dump"
    dump.write_text("".join(snapshot(s, [(1, 1, 0.0, 0.0, -0.05)], "id type x y z")
                            for s in range(0, 4000, 1000)))
    import_dumps([dump], tmp_path / "r.h5", meta(), timestep_s=1e-4, rotating_frame=True,
                 progress=False)
    tr = read_track(tmp_path / "r.h5")
    t = tr.data["t"].to_numpy()
    expect = frame.from_rotating_frame(np.tile([0.0, 0.0, -0.05], (len(t), 1)), t, omega)
    np.testing.assert_allclose(tr.data[["x", "y", "z"]].to_numpy(), expect, atol=1e-15)


def test_truncated_dump_keeps_complete_snapshots(tmp_path):
    text = "".join(snapshot(s, rows_at(s)) for s in range(0, 4000, 1000))
    cut = text[: text.rfind("ITEM: ATOMS") + 60]   # cut inside the last atom table
    dump = tmp_path / "cut.dump"
    dump.write_text(cut)
    with pytest.warns(DumpWarning, match="cut short"):
        summary = import_dumps([dump], tmp_path / "c.h5", meta(), timestep_s=1e-6, ids=[1],
                               progress=False)
    assert summary["snapshots"] == 3 and summary["truncated"]
    assert len(read_track(tmp_path / "c.h5").data) == 3


def test_gzip_and_restart_boundary_across_files(tmp_path):
    a, b = tmp_path / "a.dump.gz", tmp_path / "b.dump"
    with gzip.open(a, "wt") as fh:
        fh.write("".join(snapshot(s, rows_at(s)) for s in (0, 1000, 2000)))
    b.write_text("".join(snapshot(s, rows_at(s)) for s in (2000, 3000)))
    summary = import_dumps([a, b], tmp_path / "g.h5", meta(), timestep_s=1e-6, ids=[1],
                           progress=False)
    assert summary["snapshots"] == 4
    with pytest.raises(TumblerError, match="in time order"):
        import_dumps([b, a], tmp_path / "bad.h5", meta(), timestep_s=1e-6, progress=False)


def test_continued_run_overlapping_the_first_dump(tmp_path):
    """A run stopped at step 3500 and continued from its restart file at step 2000."""
    a, b = tmp_path / "first.dump", tmp_path / "continued.dump"
    a.write_text("".join(snapshot(s, rows_at(s)) for s in (0, 1000, 2000, 3000)))
    b.write_text("".join(snapshot(s, rows_at(s + 1)) for s in (2000, 3000, 4000, 5000)))
    with pytest.warns(DumpWarning, match="first 2 snapshots .*2000-3000.* earlier ones"):
        summary = import_dumps([a, b], tmp_path / "c.h5", meta(), timestep_s=1e-6, ids=[1],
                               progress=False)
    assert summary["snapshots"] == 6 and summary["overlapping_snapshots"] == 2
    x = read_track(tmp_path / "c.h5").data["x"].to_numpy()
    np.testing.assert_allclose(x, [row[2] for s in (0, 1000, 2000, 3000) for row in rows_at(s)
                                   if row[0] == 1] + [row[2] for s in (4001, 5001)
                                                      for row in rows_at(s) if row[0] == 1])
    bad = tmp_path / "bad.dump"
    bad.write_text(snapshot(4000, rows_at(4000)) + snapshot(3500, rows_at(3500)))
    with pytest.raises(TumblerError, match="goes back"):
        import_dumps([a, bad], tmp_path / "d.h5", meta(), timestep_s=1e-6, progress=False)


@pytest.mark.parametrize("text, message", [
    ("ITEM: TIMESTEP\nabc\n", "expected a timestep"),
    (snapshot(1, [(1, 1, 0.0, 0.0)], "id type x y z") + snapshot(2, []), "values per atom"),
    (snapshot(1, [(1, 1, 0.0)], "id type q"), "hold no positions"),
    ("garbage line\n", "expected 'ITEM: TIMESTEP'"),
])
def test_malformed_dumps_name_file_and_line(tmp_path, text, message):
    dump = tmp_path / "bad.dump"
    dump.write_text(text)
    with pytest.raises(TumblerError, match=message) as info:
        import_dumps([dump], tmp_path / "x.h5", meta(), timestep_s=1e-6, progress=False)
    assert "bad.dump" in str(info.value)


def test_missing_time_information(tmp_path):
    dump = tmp_path / "n.dump"
    dump.write_text(snapshot(1, rows_at(1)))
    with pytest.raises(TumblerError, match="--timestep-s"):
        import_dumps([dump], tmp_path / "x.h5", meta(), progress=False)


def test_streaming_reader_yields_lazily(tmp_path):
    dump = tmp_path / "big.dump"
    dump.write_text("".join(snapshot(s, rows_at(s)) for s in range(0, 100_000, 1000)))
    snaps = read_dump(dump)
    first = next(snaps)
    assert first.timestep == 0 and first.table.shape == (3, 9)


def test_cli_import(tmp_path):
    dump = tmp_path / "run.dump"
    dump.write_text("".join(snapshot(s, rows_at(s)) for s in range(0, 3000, 1000)))
    case = tmp_path / "case.toml"
    case.write_text(META_TOML)
    out = tmp_path / "cli.h5"
    proc = subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", "import", str(dump), "-o",
                           str(out), "--metadata", str(case), "--timestep-s", "2e-6",
                           "--types", "1"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "2 track(s)" in proc.stdout
    tr = read_track(out, "p1")
    assert tr.meta.label == "LIGGGHTS test" and tr.meta.config_text == META_TOML
    case.write_text(META_TOML.replace("fill_fraction = 0.3", "fill_fraction = 3"))
    proc = subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", "import", str(dump), "-o",
                           str(out), "--metadata", str(case), "--timestep-s", "2e-6"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "fill_fraction" in proc.stderr
    assert "Traceback" not in proc.stderr
