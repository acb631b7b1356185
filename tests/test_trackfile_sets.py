"""Track sets: many tracks of one time base in one 2-D dataset per column (format 3).

The truth for every read is the same tracks written alone, one group each (the layout
of format 2, read by the unchanged group reader): a set must read back identical.
"""

import h5py
import numpy as np
import pytest

from tumblerlab import trackfile as tf
from tumblerlab.errors import TrackFileError

from test_trackfile import make_meta

COLUMNS = ("frame", "vx", "vy", "vz")


def set_columns(n_samples, n_tracks, t0=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = t0 + 0.05 * np.arange(n_samples)
    cols = {c: rng.uniform(-0.04, 0.04, (n_samples, n_tracks)) for c in
            ("x", "y", "z", "vx", "vy", "vz")}
    return dict(t=t, frame=np.round(t / 1e-5).astype(np.int64), **cols)


def per_track(n_tracks):
    return {"tracer_diameter_m": np.linspace(1.9e-3, 2.1e-3, n_tracks),
            "extra.particle_id": np.arange(10, 10 + n_tracks)}


def write_both(tmp_path, n_tracks=37, chunks=((5, 0.0), (7, 0.25))):
    """The same tracks as one set (file a) and as groups (file b), plus a lone tracer."""
    names = [f"bed_{i:07d}" for i in range(n_tracks)]
    meta = make_meta(wall_kind="smooth", wall_particle_diameter_m=0.0)
    pt = per_track(n_tracks)
    parts = [set_columns(n, n_tracks, t0, seed=k) for k, (n, t0) in enumerate(chunks)]
    tracer = dict(t=np.arange(4) * 0.1, x=np.zeros(4), y=np.zeros(4), z=np.full(4, -0.05))
    a, b = tmp_path / "set.h5", tmp_path / "groups.h5"
    with tf.TrackWriter(a, file_metadata=meta) as w:
        w.create_track("tracer0")
        w.append("tracer0", **tracer)
        w.create_set("beds", names, per_track=pt, columns=COLUMNS, shared_columns=("frame",),
                     chunk_samples=4)
        for cols in parts:
            w.append_set("beds", **cols)
    with tf.TrackWriter(b, file_metadata=meta) as w:
        w.create_track("tracer0")
        w.append("tracer0", **tracer)
        for j, name in enumerate(names):
            w.create_track(name, {k: v[j].item() for k, v in pt.items()}, columns=COLUMNS)
            for cols in parts:
                w.append(name, **{c: v if v.ndim == 1 else v[:, j] for c, v in cols.items()})
    return a, b, names


def test_a_set_reads_back_as_the_same_tracks_stored_alone(tmp_path):
    a, b, names = write_both(tmp_path)
    assert tf.list_tracks(a) == tf.list_tracks(b) == sorted(["tracer0", *names])
    assert tf.list_sets(a) == {"beds": names} and tf.list_sets(b) == {}
    got, want = list(tf.iter_tracks(a)), list(tf.iter_tracks(b))
    assert [t.name for t in got] == [t.name for t in want]
    for g, w in zip(got, want):
        assert list(g.data.columns) == list(w.data.columns)
        for col in w.data.columns:
            np.testing.assert_array_equal(g.data[col].to_numpy(), w.data[col].to_numpy())
            assert g.data[col].dtype == w.data[col].dtype
        assert g.units == w.units
        assert g.meta == w.meta
    one = tf.read_track(a, names[21])
    assert one.meta.tracer_diameter_m == pytest.approx(per_track(37)["tracer_diameter_m"][21])
    assert one.meta.extra["particle_id"] == 31 and one.meta.extra["seed"] == 7
    assert tf.read_metadata(a, names[21]) == one.meta
    assert tf.time_spans(a) == tf.time_spans(b)
    assert tf.committed_counts(a) == {"tracks": {"tracer0": 4}, "sets": {"beds": 12}}


def test_blocks_smaller_than_the_set_read_every_track(tmp_path, monkeypatch):
    monkeypatch.setattr(tf._SetReader, "BLOCK_VALUES", 30)       # 2-track blocks
    a, b, names = write_both(tmp_path, n_tracks=9)
    for g, w in zip(tf.iter_tracks(a), tf.iter_tracks(b)):
        np.testing.assert_array_equal(g.data.to_numpy(), w.data.to_numpy())


def test_uncommitted_rows_are_not_read_and_truncate_cuts_back(tmp_path):
    a, _, names = write_both(tmp_path)
    with h5py.File(a, "a") as f:                      # a writer killed before committing
        g = f["sets/beds"]
        for col in ("t", "frame", "x", "y", "z", "vx", "vy", "vz"):
            g[col].resize((20,) + g[col].shape[1:])
    assert len(tf.read_track(a, names[0]).data) == 12
    with tf.TrackWriter(a, "a") as w:
        w.truncate({"tracks": {}, "sets": {"beds": 5}})
    assert tf.list_tracks(a) == names
    tr = tf.read_track(a, names[3])
    np.testing.assert_array_equal(tr.data["x"], set_columns(5, 37)["x"][:, 3])
    with tf.TrackWriter(a, "a") as w:                 # appending after the cut continues it
        w.append_set("beds", **set_columns(2, 37, t0=1.0))
    assert tf.committed_counts(a)["sets"]["beds"] == 7


def test_a_set_in_a_version_2_file_makes_it_version_3(tmp_path):
    path = tmp_path / "v2.h5"
    tf.write_track(path, "tracer", {"t": [0.0, 1.0], "x": [0, 0], "y": [0, 0], "z": [0, 0]},
                   make_meta())
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 2
    with tf.TrackWriter(path, "a") as w:
        w.create_set("beds", ["b1", "b2"], make_meta())
    with h5py.File(path, "r") as f:
        assert f.attrs["format_version"] == 3


@pytest.mark.parametrize("names, match", [
    (["b2", "b1"], "strictly increasing"),
    (["b1", "b1"], "strictly increasing"),
    (["tracer0", "zz"], "track 'tracer0' already exists"),
    ([], "at least one track"),
    (["b 1"], "letters, digits"),
])
def test_bad_set_names_are_refused(tmp_path, names, match):
    path = tmp_path / "s.h5"
    with tf.TrackWriter(path, file_metadata=make_meta()) as w:
        w.create_track("tracer0")
        with pytest.raises(TrackFileError, match=match):
            w.create_set("beds", names)


def test_bad_per_track_metadata_names_the_track(tmp_path):
    d = np.full(5, 2e-3)
    d[3] = -1.0
    with tf.TrackWriter(tmp_path / "m.h5", file_metadata=make_meta()) as w:
        with pytest.raises(TrackFileError, match=r"set 'beds': track 'b3': 'tracer_diameter_m' "
                                                 r"must be > 0"):
            w.create_set("beds", [f"b{i}" for i in range(5)], per_track={"tracer_diameter_m": d})
        with pytest.raises(TrackFileError, match=r"has shape \(4,\); expected \(5,\)"):
            w.create_set("beds", [f"b{i}" for i in range(5)],
                         per_track={"tracer_diameter_m": d[:4]})


def test_bad_appends_are_refused_before_writing(tmp_path):
    path = tmp_path / "app.h5"
    with tf.TrackWriter(path, file_metadata=make_meta()) as w:
        w.create_set("beds", ["b0", "b1", "b2"], columns=("frame",), shared_columns=("frame",))
        cols = dict(t=np.array([0.0, 0.1]), frame=np.array([0, 1]), x=np.zeros((2, 3)),
                    y=np.zeros((2, 3)), z=np.zeros((2, 3)))
        with pytest.raises(TrackFileError, match=r"column 'x' has shape \(2, 2\); expected "
                                                 r"\(2, 3\)"):
            w.append_set("beds", **{**cols, "x": np.zeros((2, 2))})
        with pytest.raises(TrackFileError, match=r"missing \['frame'\]"):
            w.append_set("beds", **{k: v for k, v in cols.items() if k != "frame"})
        far = np.zeros((2, 3))
        far[1, 2] = 1.0                                      # 1 m from the centre of a 7 cm one
        with pytest.raises(TrackFileError, match=r"set 'beds', track 'b2': sample 1 .* outside "
                                                 r"the tumbler"):
            w.append_set("beds", **{**cols, "y": far})
        w.append_set("beds", **cols)
        with pytest.raises(TrackFileError, match="strictly increasing across appends"):
            w.append_set("beds", **cols)
        with pytest.raises(TrackFileError, match="set 'nope' does not exist"):
            w.append_set("nope", **cols)
    assert tf.committed_counts(path)["sets"] == {"beds": 2}


def test_damage_in_a_set_is_named_on_reading(tmp_path):
    a, _, names = write_both(tmp_path, n_tracks=6)
    with h5py.File(a, "a") as f:                 # NaN without the lost flag, track 4, sample 2
        f["sets/beds/z"][2, 4] = np.nan
    with pytest.raises(TrackFileError, match=r"track 'bed_0000004': column 'z' is NaN at "
                                             r"sample 2"):
        list(tf.iter_tracks(a))
    with h5py.File(a, "a") as f:                 # a flipped bit: the checksum fails
        f["sets/beds/z"][2, 4] = 0.0
        offset = f["sets/beds/y"].id.get_chunk_info(0).byte_offset + 3
    tf.read_track(a, names[0])
    with open(a, "r+b") as fh:
        fh.seek(offset)
        byte = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([byte[0] ^ 0x10]))
    with pytest.raises(TrackFileError, match=r"set 'beds': column 'y', tracks bed_0000000\.\."
                                             r".* cannot be read \(file damaged"):
        tf.read_track(a, names[0])
