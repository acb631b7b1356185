"""No traceback for any input a user can produce (issue 23, items 4 and 5).

Each case ends with one line on stderr and exit status 2 (a user's mistake, a damaged
file, an unwritable output), or with a warning line and status 3 when the command ran but
its output cannot serve (no frame found, no complete circulation); a closed pipe stops the
command quietly with status 1, as Python's documentation on SIGPIPE recommends.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tumblerlab import trackfile as tf
from tumblerlab.app.cli import EXIT_USELESS, main

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data_samples"


def run_cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", *map(str, args)],
                          capture_output=True, text=True, **kw)


def meta(**over):
    kw = dict(source="experiment", wall_kind="smooth", wall_particle_diameter_m=0.0,
              tumbler_radius_m=0.07, fill_fraction=0.3, omega_rad_s=0.68,
              bed_particle_diameter_m=2e-3, bed_particle_density_kg_m3=2500.0,
              tracer_diameter_m=3e-3, tracer_density_kg_m3=2500.0)
    kw.update(over)
    return tf.TrackMetadata(**kw)


@pytest.fixture
def track_file(tmp_path):
    path = tmp_path / "T.h5"
    t = np.arange(3000) / 50.0
    tf.write_track(path, "tracer", dict(t=t, x=0 * t - 0.03, y=0 * t, z=0 * t - 0.05), meta())
    return path


def one_error_line(err, command, *needles):
    """stderr is exactly one line, ``tumbler COMMAND: error: ...``, holding the needles."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"tumbler {command}: error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, err)
    return lines[0]


def in_process(capsys, *args):
    code = main([str(a) for a in args])
    return code, capsys.readouterr()


def writable_by_us(folder: Path) -> bool:
    try:
        probe = folder / ".probe"
        probe.write_text("x")
        probe.unlink()
        return True
    except OSError:
        return False


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder this process cannot write into (for root, chmod does not bind: /sys)."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        if writable_by_us(folder):
            folder = Path("/sys")
            if not folder.is_dir() or writable_by_us(folder):
                pytest.skip("no folder this process cannot write to")
        yield folder
    finally:
        (tmp_path / "ro").chmod(0o755)


# ------------------------------------------------------------------ damaged HDF5

def test_truncated_track_file(track_file, capsys):
    size = track_file.stat().st_size
    with open(track_file, "r+b") as fh:
        fh.truncate(size // 3)
    code, out = in_process(capsys, "info", track_file)
    assert code == 2
    one_error_line(out.err, "info", str(track_file), "not a readable HDF5 track file")


def test_garbage_bytes(tmp_path, capsys):
    path = tmp_path / "garbage.h5"
    path.write_bytes(np.random.default_rng(1).bytes(5000))
    for command in (["info", path], ["export", path, "--csv", tmp_path / "out"],
                    ["compare", path, "-o", tmp_path / "rep", "--no-progress"]):
        code, out = in_process(capsys, *command)
        assert code == 2, command
        one_error_line(out.err, command[0], str(path), "not a readable HDF5 track file")
    assert not (tmp_path / "out").exists()      # nothing written from an unreadable input


def test_damaged_sample_and_damaged_metadata(track_file, capsys):
    import h5py

    with h5py.File(track_file, "r") as f:
        offset = f["tracks/tracer/x"].id.get_chunk_info(0).byte_offset + 100
    with open(track_file, "r+b") as fh:
        fh.seek(offset)
        b = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([b[0] ^ 1]))
    code, out = in_process(capsys, "info", track_file)
    assert code == 2
    one_error_line(out.err, "info", "track 'tracer': column 'x', samples 0..2999",
                   "file damaged")
    # a header block overwritten in the middle of the file
    path = track_file.with_name("hdr.h5")
    tf.write_track(path, "tracer", dict(t=np.arange(5.0), x=np.zeros(5), y=np.zeros(5),
                                        z=np.zeros(5)), meta())
    raw = bytearray(path.read_bytes())
    at = raw.find(b"OHDR", 200)                 # a v2 object header (checksummed)
    assert at > 0
    raw[at + 40:at + 48] = b"\xff" * 8
    path.write_bytes(bytes(raw))
    code, out = in_process(capsys, "info", path)
    assert code == 2
    one_error_line(out.err, "info", str(path))


# ------------------------------------------------------------------ pipes and outputs

def test_closed_pipe_stops_quietly(tmp_path):
    import fcntl

    path = tmp_path / "many.h5"
    z = np.zeros(3)
    with tf.TrackWriter(path, file_metadata=meta()) as w:
        for i in range(400):        # `info --all`: ~18 kB, more than stdout's buffer and the pipe
            w.create_track(f"p{i:04d}", flush=False, chunk_samples=4)
        w.append_many({f"p{i:04d}": dict(t=np.arange(3.0), x=z, y=z, z=z) for i in range(400)})
    proc = subprocess.Popen([sys.executable, "-m", "tumblerlab.app.cli", "info", "--all",
                             str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    if hasattr(fcntl, "F_SETPIPE_SZ"):
        fcntl.fcntl(proc.stdout.fileno(), fcntl.F_SETPIPE_SZ, 4096)
    first = proc.stdout.readline()                  # like `| head -1`
    proc.stdout.close()
    err = proc.stderr.read()
    code = proc.wait(timeout=120)
    assert "400 track(s)" in first
    assert code == 1 and err == "", err         # no BrokenPipeError, no "Exception ignored"


def test_export_onto_an_existing_file(track_file, tmp_path, capsys):
    target = tmp_path / "existing.csv"
    target.write_text("keep me\n")
    code, out = in_process(capsys, "export", track_file, "--csv", target)
    assert code == 2
    one_error_line(out.err, "export", f"--csv {target}: exists and is not a folder")
    assert target.read_text() == "keep me\n"


def test_export_replaces_an_earlier_export_whole(track_file, tmp_path, capsys):
    out_dir = tmp_path / "csv"
    out_dir.mkdir()
    (out_dir / "tracer.csv").write_text("old\n")
    code, _ = in_process(capsys, "export", track_file, "--csv", out_dir)
    assert code == 0
    assert (out_dir / "tracer.csv").read_text().count("\n") == 3000 + 3
    assert sorted(p.name for p in out_dir.iterdir()) == ["tracer.csv", "tracer.json"]


def test_export_into_a_read_only_folder(track_file, read_only_folder, capsys):
    code, out = in_process(capsys, "export", track_file, "--csv", read_only_folder / "sub")
    assert code == 2
    line = one_error_line(out.err, "export", str(read_only_folder / "sub"), "cannot")
    assert "not a readable" not in line


def test_track_into_a_read_only_folder_is_a_write_failure(read_only_folder, capsys):
    out_path = read_only_folder / "run.h5"
    code, out = in_process(capsys, "track", SAMPLES / "xray_smooth.tif", "--geometry",
                           SAMPLES / "geometry_smooth.toml", "--flat",
                           SAMPLES / "xray_smooth_flat.tif", "-o", out_path, "--no-progress")
    assert code == 2
    line = one_error_line(out.err, "track", str(out_path), "cannot write the track file")
    assert "not a readable" not in line


def test_bad_rough_wall_geometry_leaves_the_existing_output_whole(track_file, tmp_path,
                                                                  capsys):
    geometry = tmp_path / "geom.toml"
    import re

    text, n = re.subn(r"(?m)^wall_particle_diameter_m = .*$", "wall_particle_diameter_m = 0.0",
                      (SAMPLES / "geometry_rough.toml").read_text())
    assert n == 1
    geometry.write_text(text)
    before = track_file.read_bytes()
    code, out = in_process(capsys, "track", SAMPLES / "xray_rough.tif", "--geometry", geometry,
                           "--flat", SAMPLES / "xray_rough_flat.tif", "-o", track_file,
                           "--no-progress")
    assert code == 2
    one_error_line(out.err, "track", "a rough wall needs 'wall_particle_diameter_m' > 0")
    assert track_file.read_bytes() == before
    tf.read_track(track_file)


# ------------------------------------------------------------------ useless results

def _frames(n=10):
    import tifffile

    return tifffile.imread(SAMPLES / "xray_smooth.tif")[:n]


@pytest.mark.parametrize("kind", ["black", "float scaled unlike the flat"])
def test_no_frame_found_warns_and_exits_3(tmp_path, capsys, kind):
    import tifffile

    frames = _frames()
    stack = np.zeros_like(frames) if kind == "black" else \
        (frames.astype(np.float32) / 65535.0)       # flat in counts, frames in [0, 1]
    tifffile.imwrite(tmp_path / "stack.tif", stack)
    out_path = tmp_path / "t.h5"
    code, out = in_process(capsys, "track", tmp_path / "stack.tif", "--geometry",
                           SAMPLES / "geometry_smooth.toml", "--flat",
                           SAMPLES / "xray_smooth_flat.tif", "-o", out_path, "--no-progress")
    assert "Traceback" not in out.err
    assert code == EXIT_USELESS == 3, out.err
    assert "tumbler track: warning: the tracer was found in none of the 10 frames" in out.err
    assert len(tf.read_track(out_path).data) == 10        # every frame kept, flagged lost


def test_corrupt_png_in_a_folder_is_named(tmp_path, capsys):
    import cv2

    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(_frames(12)):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), frame)
    bad = folder / "f005.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 20)
    code, out = in_process(capsys, "track", folder, "--geometry",
                           SAMPLES / "geometry_smooth.toml", "--flat",
                           SAMPLES / "xray_smooth_flat.tif", "-o", tmp_path / "t.h5",
                           "--no-progress")
    assert code == 0, out.err
    assert "(1 unreadable)" in out.out
    named = [line for line in out.err.splitlines() if "unreadable" in line]
    assert len(named) == 1 and str(bad) in named[0] and "frame 5" in named[0], out.err
    flags = tf.read_track(tmp_path / "t.h5").data["flags"].to_numpy()
    assert flags[5] & tf.FLAG_LOST


# ------------------------------------------------------------------ usage errors

@pytest.mark.parametrize("args, command, needles", [
    (["sim", "s.toml", "--threads", "abc"], "sim", ["--threads", "'abc'", "expected an integer"]),
    (["sim", "s.toml", "--threads", "0"], "sim", ["--threads", "'0'", "expected an integer >= 1"]),
    (["sim", "s.toml", "--duration", "-1"], "sim", ["--duration", "'-1'", "expected a number > 0"]),
    (["export", "T.h5", "--every", "x"], "export", ["--every", "'x'", "expected an integer"]),
    (["circulations", "T.h5", "-o", "c.csv", "--smoothing-s", "soon"], "circulations",
     ["--smoothing-s", "'soon'", "expected a number"]),
    (["compare", "T.h5", "-o", "rep", "--depth-range-m", "0", "deep"], "compare",
     ["--depth-range-m", "'deep'", "expected a number"]),
    (["info"], "info", ["required: file"]),
    (["sim", "s.toml", "--bogus"], "", ["unrecognized arguments: --bogus"]),
])
def test_usage_errors_are_one_line_naming_option_and_value(tmp_path, monkeypatch, capsys,
                                                           args, command, needles):
    monkeypatch.chdir(tmp_path)         # -o folders are created as the line is read
    with pytest.raises(SystemExit) as stop:
        main(args)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "usage:" not in err, err        # no usage block
    prefix = f"tumbler {command}: error: " if command else "tumbler: error: "
    assert lines[0].startswith(prefix), err
    for needle in needles:
        assert needle in lines[0], (needle, err)
    assert lines[0].endswith("--help')"), err


def test_stale_lock_is_cleared_with_a_note_naming_pid_and_lock_file(tmp_path):
    out = tmp_path / "run.h5"
    lock_file = tmp_path / "run.h5.lock"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    import socket

    lock_file.write_text(f"{pid} {socket.gethostname()}\n")
    # the scene is missing: the command stops right after the lock check, with its own error
    proc = run_cli("sim", tmp_path / "missing.toml", "-o", out, "--no-progress")
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    notes = [line for line in lines if ": note: " in line]
    assert len(notes) == 1, proc.stderr
    assert notes[0].startswith("tumbler sim: note: cleared the stale lock ")
    assert str(lock_file) in notes[0] and f"process {pid} " in notes[0], notes[0]
    assert not lock_file.exists()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    # no stale lock: no note
    proc = run_cli("sim", tmp_path / "missing.toml", "-o", out, "--no-progress")
    assert ": note: " not in proc.stderr, proc.stderr
