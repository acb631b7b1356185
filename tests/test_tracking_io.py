"""tracking.io on real acquisition defects (issue 19 item 5).

Every defective file is built here independently of the readers: tifffile writes the
stacks (OME-XML, Micro-Manager tags, per-page DateTime), their bytes are cut to make a
truncated file, cv2.VideoWriter writes a video, and a CSV with a gap stands for a
camera that dropped frames. The checks are on the time base and the counts.
"""

from __future__ import annotations

import datetime
import json

import numpy as np
import pytest
import tifffile

from tumblerlab.errors import TumblerError

from tracking.forward import circulation_path, render_stack
from tracking.geometry import paper_like_geometry
from tracking.io import dropped_frames, open_stack, read_timestamps_csv
from tracking.pipeline import track

RATE = 30.0


def _frames(n=10, shape=(48, 64), seed=0):
    return (np.random.default_rng(seed).random((n, *shape)) * 60000).astype(np.uint16)


def _cut(src_path, dst_path, fraction):
    data = src_path.read_bytes()
    dst_path.write_bytes(data[:int(len(data) * fraction)])
    return len(data)


# --------------------------------------------------------------- timestamps

def test_timestamps_from_tiff_metadata(tmp_path):
    a = _frames(5)
    t = np.array([0.0, 0.1, 0.3, 0.4, 0.5])
    tifffile.imwrite(tmp_path / "o.ome.tif", a, ome=True,
                     metadata={"axes": "TYX", "Plane": {"DeltaT": list(t * 1e3),
                                                        "DeltaTUnit": ["ms"] * 5}})
    with tifffile.TiffWriter(tmp_path / "mm.tif") as w:
        for i in range(5):
            w.write(a[i], contiguous=False, extratags=[
                (51123, "s", 0, json.dumps({"ElapsedTime-ms": 1e3 * t[i] + 7.0}), True)])
    base = datetime.datetime(2026, 1, 1, 10, 0, 59, 950000)
    with tifffile.TiffWriter(tmp_path / "dt.tif") as w:
        for i in range(5):
            stamp = (base + datetime.timedelta(seconds=t[i])).strftime("%Y:%m:%d %H:%M:%S.%f")
            w.write(a[i], contiguous=False, extratags=[(306, "s", 0, stamp, True)])
    for name, word in (("o.ome.tif", "OME"), ("mm.tif", "Micro-Manager"), ("dt.tif", "DateTime")):
        with open_stack(tmp_path / name) as src:
            assert word in src.timestamps_from
            np.testing.assert_allclose(src.timestamps_s - src.timestamps_s[0], t, atol=1e-6)
            drops = dropped_frames(src.timestamps_s)
            assert drops.n_dropped == 1 and drops.gaps[0][:2] == (1, 1)
    # whole-second DateTime tags tell nothing at frame rates: no timestamps
    tifffile.imwrite(tmp_path / "plain.tif", a, datetime=base)
    with open_stack(tmp_path / "plain.tif") as src:
        assert src.timestamps_s is None


def test_timestamps_csv_beside_named_and_bad(tmp_path):
    a = _frames(6)
    tifffile.imwrite(tmp_path / "s.tif", a)
    (tmp_path / "s.tif.timestamps.csv").write_text("t_s\n# camera clock\n0\n0.1\n0.2\n0.5\n0.6\n"
                                                   "0.7\n")
    with open_stack(tmp_path / "s.tif") as src:
        np.testing.assert_allclose(src.timestamps_s, [0, 0.1, 0.2, 0.5, 0.6, 0.7])
        assert src.timestamps_from.endswith("s.tif.timestamps.csv")
        drops = dropped_frames(src.timestamps_s, period_s=0.1)
        assert drops.n_dropped == 2 and drops.gaps == [(2, 2, pytest.approx(0.2))]
        assert "2 dropped frames" in drops.summary("s.tif") and "after frame 2" in \
            drops.summary("s.tif")
    (tmp_path / "other.csv").write_text("\n".join(str(0.05 * k) for k in range(6)))
    with open_stack(tmp_path / "s.tif", timestamps=tmp_path / "other.csv") as src:
        assert dropped_frames(src.timestamps_s).n_dropped == 0
    (tmp_path / "short.csv").write_text("0\n0.1\n")
    with pytest.raises(TumblerError, match=r"short\.csv: 2 timestamps but .*s\.tif has 6 frames"):
        open_stack(tmp_path / "s.tif", timestamps=tmp_path / "short.csv")
    (tmp_path / "back.csv").write_text("0\n0.1\n0.2\n0.15\n0.3\n0.4\n")
    with pytest.raises(TumblerError, match=r"back\.csv: the timestamp of frame 3 .* not after"):
        open_stack(tmp_path / "s.tif", timestamps=tmp_path / "back.csv")
    (tmp_path / "two.csv").write_text("0,1\n")
    with pytest.raises(TumblerError, match=r"two\.csv: line 1: expected one column"):
        read_timestamps_csv(tmp_path / "two.csv")
    (tmp_path / "word.csv").write_text("t\n0\nabc\n")
    with pytest.raises(TumblerError, match=r"word\.csv: line 3: 'abc' is not a time"):
        read_timestamps_csv(tmp_path / "word.csv")


def test_video_presentation_times_and_csv_beside_it(tmp_path):
    import cv2

    for name, codec in (("v.mp4", "mp4v"), ("v.avi", "MJPG")):
        vw = cv2.VideoWriter(str(tmp_path / name), cv2.VideoWriter_fourcc(*codec), 25.0,
                             (48, 32))
        for k in range(8):
            vw.write(np.full((32, 48, 3), 20 * k, np.uint8))
        vw.release()
    with open_stack(tmp_path / "v.avi") as src:     # AVI: no per-frame times to read
        assert src.timestamps_s is None and len(src) == 8
    with open_stack(tmp_path / "v.mp4") as src:
        assert "presentation times" in src.timestamps_from
        np.testing.assert_allclose(src.timestamps_s - src.timestamps_s[0], np.arange(8) / 25.0,
                                   atol=1e-6)
        assert dropped_frames(src.timestamps_s).n_dropped == 0
        assert abs(int(src.read(5).mean()) - 100) <= 3
    # cv2.VideoWriter writes a constant rate: a camera's dropped frames are told by a CSV
    (tmp_path / "v.avi.timestamps.csv").write_text(
        "\n".join(str(t) for t in np.r_[0:4, 7:11] / 25.0))
    with open_stack(tmp_path / "v.avi") as src:
        d = dropped_frames(src.timestamps_s, 1 / 25.0)
        assert d.n_dropped == 3 and d.gaps[0][:2] == (3, 3)


# -------------------------------------------------------------- truncated TIFF

@pytest.mark.parametrize("kind", ["description", "shaped", "imagej", "page_by_page"])
def test_truncated_tiff_yields_every_complete_page(tmp_path, kind):
    a = _frames(10)
    full = tmp_path / "full.tif"
    if kind == "page_by_page":       # each page's index before its data (libtiff's order)
        with tifffile.TiffWriter(full) as w:
            for f in a:
                w.write(f, contiguous=False)
    else:                            # tifffile and ImageJ: the data first, the index after
        kw = {"description": dict(description='{"frame_rate_hz": 30}', metadata=None),
              "shaped": {}, "imagej": dict(imagej=True)}[kind]
        tifffile.imwrite(full, a, **kw)
    _cut(full, tmp_path / "cut.tif", 0.75)
    with tifffile.TiffFile(full) as tif:
        ends = [p.dataoffsets[0] + p.databytecounts[0] for p in tif.pages]
    size = (tmp_path / "cut.tif").stat().st_size
    expected = sum(e <= size for e in ends)
    assert expected == 7
    with open_stack(tmp_path / "cut.tif") as src:
        assert len(src) == expected
        assert src.damaged and f"{expected}" in src.damaged and "truncated" in src.damaged
        for i in range(len(src)):
            np.testing.assert_array_equal(src.read(i), a[i])
    with open_stack(full) as src:
        assert len(src) == 10 and src.damaged is None


# ----------------------------------------------------------- through the pipeline

def _geometry():
    return paper_like_geometry((256, 256), pixel_size_m=1.2e-3, frame_rate_hz=RATE)


@pytest.fixture(scope="module")
def dropped_recording(tmp_path_factory):
    """A 150-frame fixed-bed recording from which frames 50-57 and 100-102 were removed."""
    d = tmp_path_factory.mktemp("drop")
    g = _geometry()
    path = circulation_path(g, 150, RATE, radii_m=(0.05,), x_m=-0.02)
    rs = render_stack(path, g, d / "all.tif", rng=5)
    keep = np.setdiff1d(np.arange(150), np.r_[50:58, 100:103])
    frames = tifffile.imread(d / "all.tif")[keep]
    tifffile.imwrite(d / "kept.tif", frames, description=json.dumps({"frame_rate_hz": RATE}),
                     metadata=None)
    return g, rs, keep, d


def test_dropped_frames_keep_the_time_base(dropped_recording):
    g, rs, keep, d = dropped_recording
    (d / "kept.tif.timestamps.csv").write_text("t_s\n" + "\n".join(f"{k / RATE:.9f}"
                                                                  for k in keep))
    res = track(d / "kept.tif", g, d / "t.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False)
    c = res.calibration
    assert c["n_dropped_frames"] == 11 and c["dropped_after_frames"] == "49:8 91:3"
    line = [w for w in res.warnings if "dropped frames" in w]
    assert len(line) == 1 and "kept.tif" in line[0] and "after frame 49" in line[0]
    # the track's times are the real ones (mid-exposure), not index / rate
    np.testing.assert_allclose(res.columns["t"], keep / RATE + 0.5 / RATE, atol=1e-9)
    found = np.isfinite(res.columns["x"])
    assert found.mean() > 0.95
    err = np.column_stack([res.columns[k] for k in "xyz"]) - rs.positions_m[keep]
    assert np.sqrt(np.nanmean(err[found, :2] ** 2)) < 5e-4


def test_without_timestamps_the_gap_is_invisible(dropped_recording):
    """The control: without timestamps the same frames fall at index / rate."""
    g, rs, keep, d = dropped_recording
    (d / "kept.tif.timestamps.csv").unlink(missing_ok=True)
    res = track(d / "kept.tif", g, d / "u.h5", flat=rs.flat_path, dark=rs.dark_path,
                progress=False)
    assert "n_dropped_frames" not in res.calibration
    np.testing.assert_allclose(res.columns["t"], np.arange(len(keep)) / RATE + 0.5 / RATE)


def test_cli_track_with_a_named_timestamps_csv(dropped_recording):
    import subprocess
    import sys

    g, rs, keep, d = dropped_recording
    (d / "g.toml").write_text(g.to_toml())
    (d / "named.csv").write_text("\n".join(f"{k / RATE:.9f}" for k in keep))
    proc = subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", "track",
                           str(d / "kept.tif"), "--geometry", str(d / "g.toml"), "-o",
                           str(d / "cli.h5"), "--flat", str(rs.flat_path), "--dark",
                           str(rs.dark_path), "--timestamps", str(d / "named.csv"),
                           "--no-progress"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "11 dropped frames (after frame:count 49:8 91:3)" in proc.stdout
    warned = [ln for ln in proc.stderr.splitlines() if "dropped frames" in ln]
    assert len(warned) == 1 and "named.csv" in warned[0]


def test_truncated_tiff_is_tracked_with_one_warning(tmp_path, capsys):
    g = _geometry()
    path = circulation_path(g, 20, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, tmp_path / "s.tif", rng=10)
    total = _cut(tmp_path / "s.tif", tmp_path / "cut.tif", 0.8)
    res = track(tmp_path / "cut.tif", g, tmp_path / "t.h5", flat=rs.flat_path,
                dark=rs.dark_path, progress=False)
    with tifffile.TiffFile(tmp_path / "s.tif") as tif:
        ends = [p.dataoffsets[0] + p.databytecounts[0] for p in tif.pages]
    n = res.n_frames
    assert n == sum(e <= int(total * 0.8) for e in ends) and n >= 14
    err = np.column_stack([res.columns[k] for k in "xy"]) - rs.positions_m[:n, :2]
    assert res.n_found == n and np.max(np.abs(err)) < 1e-3
    lines = [w for w in res.warnings if "truncated" in w]
    assert len(lines) == 1 and "cut.tif" in lines[0] and f"{n} complete pages" in lines[0]
    err_out = capsys.readouterr().err
    assert len([ln for ln in err_out.splitlines() if "cut.tif" in ln]) == 1


# ------------------------------------------------------------ noise-floor detections

def test_noise_floor_of_the_matched_filter():
    """Pure noise: the largest SNR is near the stated floor and rarely clears its margin;
    a faint tracer clears it."""
    from tracking.detect import MatchedFilter

    f = MatchedFilter(6.5)
    gen = np.random.default_rng(0)
    for side in (48, 160):
        best = [f.search(gen.normal(size=(side, side)).astype(np.float32), max_candidates=1)[0]
                for _ in range(100)]
        snr = np.array([c.snr for c in best])
        assert abs(np.median(snr) - best[0].floor) < 0.6
        assert np.mean([c.above_floor() for c in best]) <= 0.05
    img = gen.normal(size=(160, 160)).astype(np.float32)
    vv, uu = np.mgrid[0:160, 0:160]
    img += 1.5 * (np.hypot(uu - 80.3, vv - 70.6) < 3.25)     # SNR about 8
    c = f.search(img, max_candidates=1)[0]
    assert c.above_floor() and abs(c.u - 80.3) < 1 and abs(c.v - 70.6) < 1


def test_hidden_tracer_with_thresholds_at_the_noise_is_lost_with_the_reason(tmp_path):
    """SNR thresholds lowered to the noise (2 and 3): frames without the tracer are lost,
    never a noise peak, and counted as lost at the noise floor."""
    from tracking.pipeline import TrackOptions

    g = _geometry()
    path = circulation_path(g, 60, RATE, radii_m=(0.05,), x_m=-0.02)
    path[25:40, 1:] = np.nan                      # the tracer is not in these frames
    rs = render_stack(path, g, tmp_path / "h.tif", rng=4)
    opt = TrackOptions(min_snr=3.0, min_snr_window=2.0, min_snr_predicted=2.0,
                       solid_body=False)
    res = track(tmp_path / "h.tif", g, tmp_path / "h.h5", flat=rs.flat_path, dark=rs.dark_path,
                options=opt, progress=False)
    found = np.isfinite(res.columns["x"])
    assert not found[25:40].any()
    assert found[:25].mean() > 0.9 and found[40:].mean() > 0.9
    # 4 of the 15: the three window searches under the last prediction and the first
    # whole-frame search after them (the later ones' peaks fall below min_snr)
    assert res.calibration["lost_at_noise_floor"] >= 4


# --------------------------------------------------------------------- QA movie

def test_qa_movie_mp4_from_the_cli(tmp_path):
    import subprocess
    import sys

    import cv2

    from tracking.pipeline import TrackOptions

    g = _geometry()
    path = circulation_path(g, 24, RATE, radii_m=(0.05,))
    rs = render_stack(path, g, tmp_path / "m.tif", rng=8)
    track(tmp_path / "m.tif", g, tmp_path / "m.h5", flat=rs.flat_path, dark=rs.dark_path,
          options=TrackOptions(solid_body=False), progress=False)
    from tumblerlab.trackfile import read_track

    from tracking.io import open_stack
    from tracking.preprocess import Corrector, load_reference_frame
    from tracking.qa import qa_movie_mp4

    data = read_track(tmp_path / "m.h5").data
    with open_stack(tmp_path / "m.tif") as src:
        corr = Corrector(src.shape, load_reference_frame(rs.flat_path, src.shape, "flat"),
                         load_reference_frame(rs.dark_path, src.shape, "dark"))
        qa_movie_mp4({c: data[c].to_numpy() for c in data.columns}, src, corr,
                     tmp_path / "m1.mp4")
    out = tmp_path / "m5.mp4"
    proc = subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", "export",
                           str(tmp_path / "m.h5"), "--movie", str(out), "--recording",
                           str(tmp_path / "m.tif"), "--flat", str(rs.flat_path), "--dark",
                           str(rs.dark_path), "--every", "5"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "5 frames" in proc.stdout
    assert "no fixed-bed sample" in proc.stderr       # solid_body off: said loudly
    for name, n in (("m1.mp4", 24), ("m5.mp4", 5)):
        cap = cv2.VideoCapture(str(tmp_path / name))
        assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == n
        ok, img = cap.read()
        assert ok and img.shape[:2] == (256, 256)
        # the loud caption (no fixed bed) is drawn in red near the bottom
        bottom = img[-40:].astype(int)
        assert np.sum((bottom[..., 2] > 150) & (bottom[..., 0] < 110)) > 50
        cap.release()
    proc = subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", "export",
                           str(tmp_path / "m.h5"), "--movie", str(tmp_path / "x.mp4")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "--movie needs --recording" in proc.stderr
