"""A run continued from a committed checkpoint into new output files (parts), and joined.

``tumbler sim SCENE -o PART2.h5 --continue-from CHECKPOINT`` starts a new output at the
checkpoint's step; ``tumbler sim --join PART1.h5 PART2.h5 -o RUN.h5`` stitches the parts.
The bit-identity tests run the real engine (frictional, so the contact histories travel
in the checkpoint) on a tiny smooth-wall scene; the error tests use the stand-in engine of
test_sim_tumbler_driver.py.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_sim_run_safety import SHORT, _flip_a_byte_of
from test_sim_tumbler_driver import FAKE, TINY

import sim.tumbler
from sim.checkpoint import COMPRESSION, checkpoint_path, load_checkpoint
from compare.kinematic import kinematic_metadata
from sim.output import TRACK_COLUMNS, RunOutput, join_parts, part_info, provenance, \
    read_diagnostics, read_results
from sim.scene import parse_scene
from sim.tumbler import run_scene
from tumblerlab.app.cli import main
from tumblerlab.errors import TumblerError
from tumblerlab.trackfile import TrackWriter, iter_tracks, list_sets, list_tracks, read_set, \
    read_track

#: TINY with friction (tangential springs in the state), stiff enough for the real engine
#: (t_c = 1 ms, dt = t_c / 20), shorter (at most 0.12 s of settling, 0.08 s of rotation,
#: snapshots every 0.02 s); split at 0.04 s, a step on every
#: schedule (tracers 2 ms, beds 10 ms, diagnostics 5 ms, snapshots 20 ms).
FRICTIONAL = (TINY.replace("mu_particle = 0.0\nmu_wall = 0.0", "mu_particle = 0.5\nmu_wall = 0.5")
              .replace("collision_time_s = 0.005", "collision_time_s = 0.001")
              .replace("max_duration_s = 0.3", "max_duration_s = 0.12")
              .replace("duration_s = 0.2", "duration_s = 0.08\ntime_step_s = 5e-5")
              .replace("snapshot_interval_s = 0.1", "snapshot_interval_s = 0.02"))
SPLIT_S = 0.04


def _run(text, path, api=None, **kw):
    return run_scene(parse_scene(text, "tiny.toml"), path, progress=False, threads=1,
                     api=api, **kw)


def _tracks(path):
    return {n: read_track(path, n).data for n in list_tracks(path)}


@pytest.fixture(scope="module")
def split_run(tmp_path_factory):
    """(unsplit run, part 1, part 2, part 1's checkpoint copied elsewhere) on the real
    engine, smooth frictional wall (the bed pairs' and the wall's contact histories; a
    rough wall costs 5 times more here): part 1 runs to SPLIT_S, part 2 continues from a
    copy of its checkpoint."""
    text = FRICTIONAL
    d = tmp_path_factory.mktemp("split")
    full = d / "full.h5"
    _run(text, full)
    part1 = d / "machine1" / "run.h5"
    part1.parent.mkdir()
    _run(text, part1, duration_s=SPLIT_S)
    committed = d / "committed" / "run.h5.checkpoint"   # what a session commits
    committed.parent.mkdir()
    shutil.copyfile(checkpoint_path(part1), committed)
    part2 = d / "machine2" / "part2.h5"
    part2.parent.mkdir()
    res = _run(text, part2, continue_from=committed)
    assert res.status == "finished"
    return full, part1, part2, committed


def test_joined_parts_equal_the_unsplit_run_bit_for_bit(split_run, tmp_path):
    full, part1, part2, _ = split_run
    joined = tmp_path / "joined.h5"
    report = join_parts([part1, part2], joined)
    a, b = _tracks(full), _tracks(joined)
    assert len(a) > 2 and set(a) == set(b)
    for name in a:
        assert a[name].shape == b[name].shape, name
        assert np.array_equal(a[name].to_numpy(), b[name].to_numpy()), name
    # each part holds its own stretch of the time axis, meeting at the split
    t1, t2 = read_track(part1, "tracer0").data["t"], read_track(part2, "tracer0").data["t"]
    assert t1.iloc[-1] == pytest.approx(SPLIT_S) and t2.iloc[0] == pytest.approx(SPLIT_S + 2e-3)
    assert sum(p["samples_kept"] for p in report["parts"]) == sum(len(v) for v in b.values())
    da, db = read_diagnostics(full), read_diagnostics(joined)
    assert np.array_equal(da["t_s"], db["t_s"]) and np.array_equal(da["phase"], db["phase"])
    assert np.array_equal(da["kinetic_energy_j"], db["kinetic_energy_j"])
    with h5py.File(full, "r") as fa, h5py.File(joined, "r") as fb:
        for name in ("step", "positions_m", "velocities_m_s"):
            assert np.array_equal(fa["sim/snapshots"][name][()], fb["sim/snapshots"][name][()])
        assert np.array_equal(fa["sim/particles/radii_m"][()], fb["sim/particles/radii_m"][()])


def test_the_new_part_names_its_checkpoint_and_number(split_run):
    full, part1, part2, committed = split_run
    sha = hashlib.sha256(committed.read_bytes()).hexdigest()
    with h5py.File(part2, "r") as f:
        prov = f["sim/provenance"].attrs
        assert prov["part"] == 2 and prov["continued_from_checkpoint_sha256"] == sha
        assert prov["continued_from_phase"] == "rotate"
    one, two = part_info(part1), part_info(part2)
    assert one["number"] == 1 and two["number"] == 2 and one["run_id"] == two["run_id"]
    assert two["continued_from"] == {"checkpoint": committed.name, "checkpoint_sha256": sha,
                                     "part": 1}
    assert two["t_s"] == pytest.approx(SPLIT_S)
    # the run's totals carry over: wall time of both parts, the settling report
    r1, r2 = read_results(part1), read_results(part2)
    assert r2["wall_s"] > r1["wall_s"] and r2["settle"] == r1["settle"]


def test_checkpoint_arrays_are_compressed(split_run):
    _, _, _, committed = split_run
    with h5py.File(committed, "r") as f:
        big = [ds for ds in f["engine"].values()
               if isinstance(ds, h5py.Dataset) and ds.size >= 64]
        assert big and all(ds.compression == COMPRESSION["compression"] and ds.shuffle
                           for ds in big)
    load_checkpoint(committed)


# ------------------------------------------------------------------ refusals, in one line

#: The stand-in's runs: SHORT (0.05 s of rotation at dt = 5e-4 s), split at 0.02 s.
FAKE_SPLIT_S = 0.02


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory):
    """A finished stand-in run of FAKE_SPLIT_S (its checkpoint at that time)."""
    part1 = tmp_path_factory.mktemp("fake") / "run.h5"
    _run(SHORT, part1, api=FAKE, duration_s=FAKE_SPLIT_S)
    return part1


@pytest.fixture
def fake_part1(fake_run, tmp_path, monkeypatch):
    """A copy of the stand-in's part 1 with its checkpoint, and SHORT's scene file;
    ``tumbler sim`` runs the stand-in engine."""
    monkeypatch.setattr(sim.tumbler, "engine_api", lambda: FAKE)
    scene = tmp_path / "scene.toml"
    scene.write_text(SHORT)
    part1 = tmp_path / "run.h5"
    shutil.copyfile(fake_run, part1)
    shutil.copyfile(checkpoint_path(fake_run), checkpoint_path(part1))
    return scene, part1


def _cli_error(capsys, *argv):
    rc = main(["sim", *map(str, argv), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "Traceback" not in err, err
    return err


def test_cli_continues_into_a_new_part_and_joins(fake_part1, tmp_path, capsys):
    scene, part1 = fake_part1
    part2, joined = tmp_path / "part2.h5", tmp_path / "joined.h5"
    assert main(["sim", str(scene), "-o", str(part2), "--continue-from",
                 str(checkpoint_path(part1)), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert f"{part2}: part 2 of the run, from rotation step" in out
    assert main(["sim", "--join", str(part1), str(part2), "-o", str(joined)]) == 0
    assert "tracks joined from 2 parts" in capsys.readouterr().out
    t = read_track(joined, "tracer0").data["t"].to_numpy()
    assert t[0] == 0 and t[-1] == pytest.approx(0.05) and np.allclose(np.diff(t), 2e-3)
    # part 2 can itself be interrupted and resumed, or continued into part 3
    assert read_results(part2)["part"]["number"] == 2
    load_checkpoint(checkpoint_path(part2))


def test_damaged_checkpoint_is_one_line(fake_part1, tmp_path, capsys):
    scene, part1 = fake_part1
    bad = tmp_path / "copy.checkpoint"
    shutil.copyfile(checkpoint_path(part1), bad)
    _flip_a_byte_of(bad, "run/radii_m")
    err = _cli_error(capsys, scene, "-o", tmp_path / "p2.h5", "--continue-from", bad)
    assert f"{bad}: the checkpoint is damaged" in err
    assert not (tmp_path / "p2.h5").exists()


def test_wrong_file_or_missing_checkpoint_is_one_line(fake_part1, tmp_path, capsys):
    scene, part1 = fake_part1
    err = _cli_error(capsys, scene, "-o", tmp_path / "p2.h5", "--continue-from", part1)
    assert f"{part1}: not a tumblerlab checkpoint" in err
    gz = tmp_path / "run.h5.checkpoint.gz"
    gz.write_bytes(b"\x1f\x8b\x08\x00 not an HDF5 file")
    err = _cli_error(capsys, scene, "-o", tmp_path / "p2.h5", "--continue-from", gz)
    assert f"{gz}: unreadable checkpoint" in err
    err = _cli_error(capsys, scene, "-o", tmp_path / "p2.h5", "--continue-from",
                     tmp_path / "none.checkpoint")
    assert "no such checkpoint file" in err
    err = _cli_error(capsys, scene, "-o", tmp_path / "p2.h5", "--continue-from",
                     checkpoint_path(part1), "--resume")
    assert "without --resume" in err
    assert not (tmp_path / "p2.h5").exists()


def test_scene_mismatch_is_one_line(fake_part1, tmp_path, capsys):
    scene, part1 = fake_part1
    other = tmp_path / "other.toml"
    other.write_text(SHORT.replace("seed = 7", "seed = 8"))
    err = _cli_error(capsys, other, "-o", tmp_path / "p2.h5", "--continue-from",
                     checkpoint_path(part1))
    assert f"{checkpoint_path(part1)}: the checkpoint belongs to a different scene" in err
    # the rotation time may change: a longer run continues
    longer = tmp_path / "longer.toml"
    longer.write_text(SHORT.replace("duration_s = 0.05", "duration_s = 0.06"))
    assert main(["sim", str(longer), "-o", str(tmp_path / "p2.h5"), "--continue-from",
                 str(checkpoint_path(part1)), "--no-progress"]) == 0


def test_join_refuses_parts_out_of_order_or_with_a_gap(fake_part1, tmp_path, capsys):
    scene, part1 = fake_part1
    early = tmp_path / "early.h5"            # part 1 as copied off before its last checkpoint
    shutil.copyfile(part1, early)
    part2 = tmp_path / "part2.h5"
    _run(SHORT, part2, api=FAKE, continue_from=checkpoint_path(part1))
    with h5py.File(early, "r+") as f:      # drop its last samples
        for g in f["sets"].values():
            g.attrs["n_samples"] = int(g.attrs["n_samples"]) - 3
    err = _cli_error(capsys, "--join", early, part2, "-o", tmp_path / "j.h5")
    assert f"{early}: set '" in err and "are missing" in err
    err = _cli_error(capsys, "--join", part2, part1, "-o", tmp_path / "j.h5")
    assert f"{part1}: part 1, but it follows {part2}" in err
    other = tmp_path / "other.h5"
    _run(SHORT.replace("seed = 7", "seed = 8"), other, api=FAKE, duration_s=FAKE_SPLIT_S)
    err = _cli_error(capsys, "--join", other, part2, "-o", tmp_path / "j.h5")
    assert f"{part2}: a part of another scene" in err
    assert not (tmp_path / "j.h5").exists()
    err = _cli_error(capsys, "--join", part1, part2, "-o", part2)
    assert "is one of the parts" in err
    with pytest.raises(TumblerError, match="at least two part files"):
        join_parts([part1], tmp_path / "j.h5")


def test_a_checkpoint_taken_while_settling_continues_into_a_part_that_rotates(tmp_path):
    """Part 1 stops while the bed settles (no track yet); part 2 settles on, starts the
    rotation and holds every track; joined, the run equals the unsplit one."""
    full, part1, part2 = tmp_path / "full.h5", tmp_path / "p1.h5", tmp_path / "p2.h5"
    _run(SHORT, full, api=FAKE)
    res = _run(SHORT, part1, api=FAKE, stop_after_wall_s=0.0)
    assert res.status == "interrupted" and load_checkpoint(checkpoint_path(part1))[1].phase \
        == "settle"
    assert list_tracks(part1) == []
    assert _run(SHORT, part2, api=FAKE, continue_from=checkpoint_path(part1)).status == \
        "finished"
    assert part_info(part2)["phase"] == "settle"
    joined = tmp_path / "joined.h5"
    join_parts([part1, part2], joined)
    a, b = _tracks(full), _tracks(joined)
    assert set(a) == set(b) and all(np.array_equal(a[n].to_numpy(), b[n].to_numpy()) for n in a)
    da, db = read_diagnostics(full), read_diagnostics(joined)
    assert np.array_equal(da["t_s"], db["t_s"]) and np.array_equal(da["phase"], db["phase"])


def test_join_reads_a_part_written_before_track_sets(fake_part1, tmp_path):
    """A part 1 that keeps one group per track (format 2) joins as its sets would."""
    scene, part1 = fake_part1
    part2 = tmp_path / "part2.h5"
    _run(SHORT, part2, api=FAKE, continue_from=checkpoint_path(part1))
    old = tmp_path / "old_part1.h5"
    shutil.copyfile(part1, old)
    sets = {name: read_set(old, name) for name in list_sets(old)}
    with h5py.File(old, "a") as f:
        del f["sets"]
    with TrackWriter(old, "a") as w:                  # the same tracks, as groups
        for ts in sets.values():
            for j, name in enumerate(ts.names):
                w.create_track(name, {k: v[j].item() for k, v in ts.per_track.items()},
                               columns=TRACK_COLUMNS)
                w.append(name, **ts.shared, **{c: a[:, j] for c, a in ts.columns.items()})
    assert list_sets(old) == {} and len(list_tracks(old)) == len(list_tracks(part1))
    new_join, old_join = tmp_path / "new.h5", tmp_path / "old.h5"
    join_parts([part1, part2], new_join)
    join_parts([old, part2], old_join)
    assert list_sets(old_join) == list_sets(new_join)
    for a, b in zip(iter_tracks(new_join), iter_tracks(old_join)):
        assert a.name == b.name and a.meta.tracer_diameter_m == b.meta.tracer_diameter_m
        np.testing.assert_array_equal(a.data.to_numpy(), b.data.to_numpy())


def test_a_run_begun_before_track_sets_goes_on_writing_its_groups(tmp_path):
    """Resumed, a format-2 output (one group per track) is appended to as it was."""
    text = (Path(__file__).resolve().parents[1] / "data_samples" / "sim_smooth.toml").read_text()
    path = tmp_path / "old.h5"
    out = RunOutput.create(path, kinematic_metadata(), text, "old", provenance())
    names = ["bed_0000003", "bed_0000007"]
    with TrackWriter(path, "a") as w:                 # as the format-2 writer left it
        for name in names:
            w.create_track(name, {"tracer_diameter_m": 8e-3}, columns=TRACK_COLUMNS)
    out = RunOutput.open_existing(path)
    out.truncate({"tracks": {n: 0 for n in names}, "diagnostics": 0, "snapshots": 0})
    rng = np.random.default_rng(3)
    for k in range(4):
        out.add_samples("beds", names, 0.05 * k, 5000 * k, rng.uniform(-0.01, 0.01, (2, 3)),
                        rng.normal(size=(2, 3)))
    out.flush({})
    assert list_sets(path) == {}
    assert [len(read_track(path, n).data) for n in names] == [4, 4]
    assert read_track(path, names[1]).data["frame"].tolist() == [0, 5000, 10000, 15000]
