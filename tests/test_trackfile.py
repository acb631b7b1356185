"""The track file: round trip, chunked append, killed writers, validation messages."""

import os
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pandas as pd
import pytest

from tumblerlab import trackfile as tf
from tumblerlab.errors import TrackFileError


def make_meta(**over):
    kw = dict(source="simulation", wall_kind="rough", wall_particle_diameter_m=2e-3,
              tumbler_radius_m=0.07, fill_fraction=0.3, omega_rad_s=np.pi / 2,
              bed_particle_diameter_m=2e-3, bed_particle_density_kg_m3=1308.0,
              tracer_diameter_m=3e-3, tracer_density_kg_m3=1308.0, config_text="[scene]\nx = 1\n",
              extra={"seed": 7, "case": "demo"})
    kw.update(over)
    return tf.TrackMetadata(**kw)


def sample_columns(n, t0=0.0, rng=None):
    rng = rng or np.random.default_rng(0)
    return dict(t=t0 + np.arange(n) * 0.01, x=rng.normal(size=n) * 0.01,
                y=rng.normal(size=n) * 0.01, z=rng.normal(size=n) * 0.01)


def test_round_trip_with_optional_columns(tmp_path):
    path = tmp_path / "a.h5"
    cols = sample_columns(100)
    cols["frame"] = np.arange(100)
    cols["sigma_x"] = np.full(100, 1e-4)
    cols["flags"] = np.zeros(100, np.uint8)
    cols["apparent_diameter_m"] = np.full(100, 3.1e-3)
    meta = make_meta()
    tf.write_track(path, "tracer", cols, meta, column_units={"apparent_diameter_m": "m"})
    track = tf.read_track(path)
    assert track.name == "tracer"
    for key, value in cols.items():
        np.testing.assert_array_equal(track.data[key].to_numpy(), value)
    assert track.data["frame"].dtype == np.int64
    assert track.units["apparent_diameter_m"] == "m" and track.units["t"] == "s"
    assert track.meta == meta
    assert track.meta.extra == {"seed": 7, "case": "demo"}
    assert track.sample_rate_hz == pytest.approx(100.0)
    assert track.duration_s == pytest.approx(0.99)


def test_many_tracks_inherit_file_metadata(tmp_path):
    path = tmp_path / "many.h5"
    with tf.TrackWriter(path, file_metadata=make_meta()) as w:
        for i in range(30):
            over = {"tracer_diameter_m": 2e-3} if i else {}
            w.create_track(f"p{i:04d}", over)
            w.append(f"p{i:04d}", **sample_columns(10))
    names = tf.list_tracks(path)
    assert len(names) == 30 and names[0] == "p0000"
    tracks = tf.read_tracks(path)
    assert tracks["p0000"].meta.tracer_diameter_m == 3e-3
    assert tracks["p0001"].meta.tracer_diameter_m == 2e-3
    assert tracks["p0001"].meta.wall_kind == "rough"


def test_time_spans_match_the_tracks_and_name_damage(tmp_path):
    path = tmp_path / "spans.h5"
    with tf.TrackWriter(path, file_metadata=make_meta()) as w:
        for i, (n, t0) in enumerate([(10, 0.0), (250, 1.5), (0, 0.0)]):
            w.create_track(f"p{i}")
            if n:
                w.append(f"p{i}", **sample_columns(n, t0))
    spans = tf.time_spans(path)
    assert list(spans) == ["p0", "p1", "p2"]
    for name, track in tf.read_tracks(path).items():
        first, last, n = spans[name]
        assert n == len(track.data)
        if n:
            assert (first, last) == (track.data["t"].iloc[0], track.data["t"].iloc[-1])
        else:
            assert np.isnan(first) and np.isnan(last)
    with h5py.File(path, "r+") as f:
        f["tracks/p1"].attrs["n_samples"] = 9999
    with pytest.raises(TrackFileError, match=r"track 'p1'.*n_samples says 9999"):
        tf.time_spans(path)


def test_chunked_append_equals_single_write(tmp_path):
    cols = sample_columns(10_000)
    with tf.TrackWriter(tmp_path / "c.h5") as w:
        w.create_track("t0", make_meta())
        for start in range(0, 10_000, 777):
            w.append("t0", **{k: v[start:start + 777] for k, v in cols.items()})
    got = tf.read_track(tmp_path / "c.h5").data
    pd.testing.assert_frame_equal(got, pd.DataFrame(cols))


def test_append_rejects_time_going_back_and_wrong_columns(tmp_path):
    with tf.TrackWriter(tmp_path / "d.h5") as w:
        w.create_track("t0", make_meta())
        w.append("t0", **sample_columns(5))
        with pytest.raises(TrackFileError, match="strictly increasing"):
            w.append("t0", **sample_columns(5))
        with pytest.raises(TrackFileError, match="missing"):
            w.append("t0", t=[10.0], x=[0.0], y=[0.0])
    # append mode continues the same track
    with tf.TrackWriter(tmp_path / "d.h5", mode="a") as w:
        w.append("t0", **sample_columns(5, t0=1.0))
    assert len(tf.read_track(tmp_path / "d.h5").data) == 10


PRODUCER = textwrap.dedent("""
    import os, sys
    import numpy as np
    from tumblerlab import trackfile as tf
    meta = tf.TrackMetadata(source="experiment", wall_kind="smooth", wall_particle_diameter_m=0.0,
        tumbler_radius_m=0.07, fill_fraction=0.3, omega_rad_s=0.68,
        bed_particle_diameter_m=2e-3, bed_particle_density_kg_m3=2500.0,
        tracer_diameter_m=3e-3, tracer_density_kg_m3=2500.0)
    w = tf.TrackWriter(sys.argv[1])
    w.create_track("tracer", meta)
    for k in range(int(sys.argv[2])):
        t = k * 100 + np.arange(100) * 0.01
        w.append("tracer", t=t, x=t * 0, y=t * 0, z=t * 0 - 0.05)
    os._exit(9)   # killed: no close, no flush at exit
""")


def test_killed_writer_leaves_readable_file(tmp_path):
    path = tmp_path / "killed.h5"
    proc = subprocess.run([sys.executable, "-c", PRODUCER, str(path), "7"])
    assert proc.returncode == 9
    track = tf.read_track(path)
    assert len(track.data) == 700
    assert track.data["t"].iloc[-1] == pytest.approx(600.99)


def test_truncated_file_gives_clear_error(tmp_path):
    path = tmp_path / "trunc.h5"
    tf.write_track(path, "tracer", sample_columns(50_000), make_meta())
    size = os.path.getsize(path)
    with open(path, "r+b") as fh:
        fh.truncate(size // 2)
    with pytest.raises(TrackFileError, match=str(path.name)):
        tf.read_track(path)


def test_wrong_version_and_not_a_track_file(tmp_path):
    path = tmp_path / "v.h5"
    tf.write_track(path, "tracer", sample_columns(5), make_meta())
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(TrackFileError, match="version 99"):
        tf.read_track(path)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = np.zeros(3)
    with pytest.raises(TrackFileError, match="not a tumblerlab track file"):
        tf.read_track(other)
    with pytest.raises(TrackFileError, match="no such file"):
        tf.read_track(tmp_path / "missing.h5")


def test_missing_metadata_is_named(tmp_path):
    path = tmp_path / "m.h5"
    tf.write_track(path, "tracer", sample_columns(5), make_meta())
    with h5py.File(path, "a") as f:
        del f["tracks/tracer"].attrs["fill_fraction"]
    with pytest.raises(TrackFileError, match=r"track 'tracer'.*'fill_fraction' is missing"):
        tf.read_track(path)


def test_missing_column_and_wrong_shape_are_named(tmp_path):
    path = tmp_path / "col.h5"
    tf.write_track(path, "tracer", sample_columns(5), make_meta())
    with h5py.File(path, "a") as f:
        del f["tracks/tracer/z"]
    with pytest.raises(TrackFileError, match="required column 'z' is missing"):
        tf.read_track(path)
    with h5py.File(path, "a") as f:
        f["tracks/tracer/z"] = np.zeros((5, 2))
    with pytest.raises(TrackFileError, match="'z' must be 1-D"):
        tf.read_track(path)


def test_nan_only_where_flagged_lost(tmp_path):
    cols = sample_columns(20)
    cols["x"][5] = np.nan
    cols["flags"] = np.zeros(20, np.uint8)
    path = tmp_path / "nan.h5"
    tf.write_track(path, "tracer", cols, make_meta())
    with pytest.raises(TrackFileError, match=r"'x' is NaN at sample 5 .* without the 'lost' flag"):
        tf.read_track(path)
    cols["flags"][5] = tf.FLAG_LOST
    tf.write_track(path, "tracer", cols, make_meta())
    track = tf.read_track(path)
    assert np.isnan(track.data["x"][5])


@pytest.mark.parametrize("field, value, message", [
    ("source", "lab", "'source' must be"),
    ("wall_kind", "bumpy", "'wall_kind' must be"),
    ("wall_particle_diameter_m", 2e-3, "smooth wall"),
    ("fill_fraction", 1.5, "'fill_fraction' must lie in"),
    ("tumbler_radius_m", -1.0, "'tumbler_radius_m' must be > 0"),
    ("omega_rad_s", float("nan"), "'omega_rad_s' must be a finite number"),
])
def test_metadata_validation(field, value, message):
    kw = {"wall_kind": "smooth", "wall_particle_diameter_m": 0.0, field: value}
    with pytest.raises(TrackFileError, match=message):
        make_meta(**kw).validate()


def test_bad_track_name(tmp_path):
    with tf.TrackWriter(tmp_path / "n.h5") as w:
        with pytest.raises(TrackFileError, match="track name"):
            w.create_track("a/b", make_meta())


# ------------------------------------------------------------------ integrity (format 2)

def _flip_byte(path, offset):
    with open(path, "r+b") as fh:
        fh.seek(offset)
        byte = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([byte[0] ^ 0x10]))


def test_every_dataset_is_checksummed_since_format_2(tmp_path):
    path = tmp_path / "c.h5"
    cols = sample_columns(30)
    cols["flags"] = np.zeros(30, np.uint8)
    tf.write_track(path, "tracer", cols, make_meta())
    with h5py.File(path, "r") as f:
        assert f.attrs["format_version"] == 3 == tf.FORMAT_VERSION
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        assert sorted(names) == [f"tracks/tracer/{c}" for c in ("flags", "t", "x", "y", "z")]
        assert all(f[n].fletcher32 for n in names)


def test_version_1_file_without_checksums_is_still_read(tmp_path):
    path = tmp_path / "v1.h5"
    cols = sample_columns(12)
    with h5py.File(path, "w") as f:                 # as tumblerlab 0.1 wrote it
        f.attrs.update({"format": "tumblerlab-track", "format_version": 1,
                        **make_meta().to_attrs()})
        g = f.create_group("tracks/tracer")
        g.attrs["n_samples"] = 12
        for c, v in cols.items():
            g.create_dataset(c, data=v, maxshape=(None,), chunks=(4096,)).attrs["unit"] = \
                "s" if c == "t" else "m"
    track = tf.read_track(path)
    np.testing.assert_array_equal(track.data["x"], cols["x"])
    with tf.TrackWriter(path, "a") as w:            # appending keeps it a version-1 file
        w.append("tracer", **sample_columns(3, t0=1.0))
    assert len(tf.read_track(path).data) == 15


def test_flipped_bit_in_a_sample_is_caught_by_the_checksum(tmp_path):
    path = tmp_path / "flip.h5"
    tf.write_track(path, "tracer", sample_columns(500), make_meta())
    with h5py.File(path, "r") as f:
        ds = f["tracks/tracer/y"]
        info = ds.id.get_chunk_info(0)       # chunked: get_offset() is for contiguous data
        offset = info.byte_offset + 8 * 123 + 3     # a byte of sample 123
    tf.read_track(path)
    _flip_byte(path, offset)
    with pytest.raises(TrackFileError,
                       match=r"flip\.h5: track 'tracer': column 'y', samples 0\.\.499 "
                             r"cannot be read \(file damaged"):
        tf.read_track(path)


def test_flipped_bit_in_the_metadata_is_caught(tmp_path):
    import struct

    path = tmp_path / "meta.h5"
    tf.write_track(path, "tracer", sample_columns(20), make_meta(tumbler_radius_m=0.0713))
    raw = path.read_bytes()
    offset = raw.find(struct.pack("<d", 0.0713))
    assert offset > 0 and raw.count(struct.pack("<d", 0.0713)) == 1
    _flip_byte(path, offset + 2)
    with pytest.raises(TrackFileError, match=r"meta\.h5.*damaged HDF5 file .*checksum"):
        tf.read_track(path)


def _overwrite(path, dataset, index, value):
    """Change a stored value behind the writer's back (another program, an older writer)."""
    import h5py

    with h5py.File(path, "r+") as f:
        if index is None:
            f[dataset[0]].attrs[dataset[1]] = value
        else:
            f[dataset][index] = value


def test_sample_far_outside_the_tumbler_is_refused_when_written(tmp_path):
    cols = sample_columns(40)
    cols["z"][17] = 1e6
    path = tmp_path / "far.h5"
    with pytest.raises(TrackFileError, match=r"far\.h5: track 'tracer': sample 17 "
                                             r"\(t = 0\.17 s\).*outside the tumbler "
                                             r"\(tumbler_radius_m = 0\.07 m \+ 25%\); 1 "
                                             r"sample\(s\) outside, nothing written"):
        tf.write_track(path, "tracer", cols, make_meta())
    # appending: the sample number counts from the track's start; the track keeps its length
    good = sample_columns(40)
    tf.write_track(path, "tracer", good, make_meta())
    later = {k: v.copy() for k, v in good.items()}
    later["t"] = later["t"] + 1.0
    later["x"][3] = -0.2                         # 0.2 m > 0.07 m * 1.25
    with tf.TrackWriter(path, "a") as w:
        with pytest.raises(TrackFileError, match=r"track 'tracer': sample 43 "):
            w.append("tracer", **later)
    assert len(tf.read_track(path).data) == 40
    # the margin is the reader's: 25 % beyond the radius is written and read
    edge = {k: v.copy() for k, v in good.items()}
    edge["x"], edge["y"], edge["z"] = np.zeros(40), np.zeros(40), np.full(40, -0.087)
    tf.write_track(tmp_path / "edge.h5", "tracer", edge, make_meta())
    tf.read_track(tmp_path / "edge.h5")


def test_sample_far_outside_the_tumbler_is_named(tmp_path):
    cols = sample_columns(40)
    path = tmp_path / "far.h5"
    tf.write_track(path, "tracer", cols, make_meta())
    _overwrite(path, "tracks/tracer/z", 17, 1e6)
    with pytest.raises(TrackFileError, match=r"far\.h5: track 'tracer': column 'z' at sample 17 "
                                             r"\(t = 0\.17 s\).*outside the tumbler"):
        tf.read_track(path)


def test_radius_too_small_for_the_samples_is_named(tmp_path):
    cols = sample_columns(40)
    cols["x"], cols["y"], cols["z"] = np.zeros(40), np.zeros(40), np.full(40, -0.055)
    tf.write_track(tmp_path / "ok.h5", "tracer", cols, make_meta(tumbler_radius_m=0.07))
    tf.read_track(tmp_path / "ok.h5")
    # the stated margin: up to 25 % beyond the radius is a measurement's scatter
    r_edge = 0.055 / (1 + tf.RADIUS_MARGIN_FRACTION)
    tf.write_track(tmp_path / "edge.h5", "tracer", cols, make_meta(tumbler_radius_m=r_edge * 1.001))
    tf.read_track(tmp_path / "edge.h5")
    tf.write_track(tmp_path / "small.h5", "tracer", cols, make_meta(tumbler_radius_m=0.07))
    _overwrite(tmp_path / "small.h5", ("tracks/tracer", "tumbler_radius_m"), None, 0.03)
    with pytest.raises(TrackFileError, match=r"column 'z' at sample 0 .*0\.055 m from the centre, "
                                             r"outside the tumbler \(tumbler_radius_m = 0\.03 m"
                                             r" \+ 25%\); 40 sample\(s\) outside"):
        tf.read_track(tmp_path / "small.h5")


@pytest.mark.parametrize("value, shown", [(-5, "-5"), ("abc", "'abc'"), (2.5, "2.5"),
                                          (True, "True")])
def test_bad_n_samples_is_refused_everywhere(tmp_path, value, shown):
    path = tmp_path / "n.h5"
    tf.write_track(path, "tracer", sample_columns(10), make_meta())
    with h5py.File(path, "r+") as f:
        f["tracks/tracer"].attrs["n_samples"] = value
    message = (rf"n\.h5: track 'tracer': attribute 'n_samples' is {shown}; expected a "
               rf"non-negative integer")
    for reader in (tf.read_track, tf.time_spans, tf.read_tracks):
        with pytest.raises(TrackFileError, match=message):
            reader(path)
    with pytest.raises(TrackFileError, match=message):
        with tf.TrackWriter(path, "a") as w:
            w.append("tracer", **sample_columns(2, t0=5.0))


def test_time_not_increasing_names_the_sample(tmp_path):
    path = tmp_path / "t.h5"
    tf.write_track(path, "tracer", sample_columns(10), make_meta())
    with h5py.File(path, "r+") as f:
        f["tracks/tracer/t"][6] = 0.01
    with pytest.raises(TrackFileError, match=r"track 'tracer': column 't' is not strictly "
                                             r"increasing at sample 6 \(0\.05 s, then 0\.01 s\)"):
        tf.read_track(path)


def test_invalid_metadata_leaves_an_existing_file_untouched(tmp_path):
    path = tmp_path / "keep.h5"
    tf.write_track(path, "tracer", sample_columns(10), make_meta())
    before = path.read_bytes()
    bad = make_meta(wall_kind="rough", wall_particle_diameter_m=0.0)
    with pytest.raises(TrackFileError, match="a rough wall needs 'wall_particle_diameter_m' > 0"):
        tf.TrackWriter(path, "w", file_metadata=bad)
    assert path.read_bytes() == before


def test_unwritable_target_is_named_as_a_write_failure(tmp_path):
    (tmp_path / "afile").write_text("x")
    for target, why in [(tmp_path / "nofolder" / "t.h5", "folder .*nofolder does not exist"),
                        (tmp_path / "afile" / "t.h5", ".*afile is a file, not a folder"),
                        (tmp_path, "it is a folder")]:
        with pytest.raises(TrackFileError, match=rf"cannot write the track file \({why}\)"):
            tf.TrackWriter(target, "w")
