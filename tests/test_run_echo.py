"""Every ``tumbler sim`` and ``tumbler track`` run first echoes omega (rad/s, rpm), the
Froude number and the particle count."""

from pathlib import Path

from sim.fill import bed_particle_count
from sim.scene import load_scene
from tumblerlab.app.cli import main
from tumblerlab.errors import TumblerError
from tumblerlab.frame import froude_number

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


def _stop(*args, **kwargs):
    raise TumblerError("stopped by the test")


def test_sim_echoes_rotation_and_count(tmp_path, capsys, monkeypatch):
    import sim.tumbler

    monkeypatch.setattr(sim.tumbler, "run_scene", _stop)
    scene_path = SAMPLES / "sim_rough.toml"
    assert main(["sim", str(scene_path), "-o", str(tmp_path / "run.h5"), "--no-progress"]) == 2
    out = capsys.readouterr().out
    s = load_scene(scene_path)
    n = bed_particle_count(0.07, 0.3, 0.008, s.bed.diameter_spread, s.bed.packing_fraction,
                           3.141592653589793 / 6 * 0.012 ** 3)
    line = next(x for x in out.splitlines() if x.startswith("tumbler sim: omega"))
    assert "0.6807 rad/s = 6.5 rpm" in line
    assert f"Froude number {froude_number(s.tumbler.omega_rad_s, 0.07):.3g}" in line
    assert f"{n:,} bed particles of 8 mm + 1 tracer(s)" in line


def test_track_echoes_rotation_and_count(tmp_path, capsys, monkeypatch):
    import tracking.pipeline

    monkeypatch.setattr(tracking.pipeline, "track", _stop)
    assert main(["track", str(SAMPLES / "xray_smooth.tif"), "--geometry",
                 str(SAMPLES / "geometry_smooth.toml"), "-o", str(tmp_path / "t.h5"),
                 "--no-progress"]) == 2
    line = next(x for x in capsys.readouterr().out.splitlines()
                if x.startswith("tumbler track: omega"))
    assert "6.5 rpm" in line and "Froude number 0.00331" in line
    assert f"about {bed_particle_count(0.07, 0.3, 0.002, 0.0, 0.6):,} beads of 2 mm" in line


def test_rotation_line_without_omega():
    from tumblerlab.app.cli.options import rotation_line

    line = rotation_line("track", None, 0.07, "1 tracer")
    assert "estimated from the recording" in line and line.endswith("(R = 70 mm); 1 tracer")
