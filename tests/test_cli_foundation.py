"""The ``tumbler`` command: help, version, info, export, one-line errors."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from tumblerlab import __version__, trackfile as tf
from tumblerlab.app.cli import main


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "tumblerlab.app.cli", *args],
                          capture_output=True, text=True)


@pytest.fixture
def track_file(tmp_path):
    meta = tf.TrackMetadata(source="experiment", wall_kind="smooth", wall_particle_diameter_m=0.0,
                            tumbler_radius_m=0.07, fill_fraction=0.3, omega_rad_s=0.68,
                            bed_particle_diameter_m=2e-3, bed_particle_density_kg_m3=2500.0,
                            tracer_diameter_m=3e-3, tracer_density_kg_m3=2500.0)
    path = tmp_path / "exp.h5"
    t = np.arange(200) / 50.0
    flags = np.zeros(200, np.uint8)
    flags[10] = tf.FLAG_LOST
    x = np.full(200, -0.03)
    x[10] = np.nan
    tf.write_track(path, "tracer", dict(t=t, x=x, y=0 * t, z=0 * t - 0.05, flags=flags), meta)
    return path


def test_help_and_version():
    out = run_cli("--help")
    assert out.returncode == 0 and "info" in out.stdout and "export" in out.stdout
    out = run_cli("--version")
    assert out.returncode == 0 and __version__ in out.stdout


def test_info(track_file, capsys):
    assert main(["info", str(track_file)]) == 0
    text = capsys.readouterr().out
    assert "1 track(s)" in text and "200 samples" in text and "50 Hz" in text
    assert "lost 1" in text and "smooth wall" in text


def test_export(track_file, tmp_path, capsys):
    out_dir = tmp_path / "csv"
    assert main(["export", str(track_file), "--csv", str(out_dir)]) == 0
    df = pd.read_csv(out_dir / "tracer.csv", comment="#")
    assert list(df.columns) == ["t", "x", "y", "z", "flags"]
    assert len(df) == 200 and np.isnan(df["x"][10])
    meta = json.loads((out_dir / "tracer.json").read_text())
    assert meta["tracer_diameter_m"] == 3e-3 and meta["source"] == "experiment"


def test_user_errors_are_one_line(tmp_path):
    out = run_cli("info", str(tmp_path / "nope.h5"))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().count("\n") == 0 and "no such file" in out.stderr
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"this is not hdf5")
    out = run_cli("export", str(bad), "--csv", str(tmp_path / "o"))
    assert out.returncode == 2 and "Traceback" not in out.stderr and "bad.h5" in out.stderr
