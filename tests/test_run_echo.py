"""Every ``tumbler sim`` and ``tumbler track`` run first echoes omega (rad/s, rpm), the
Froude number and the particle count; ``tumbler sim`` then the counts, dt, steps, memory
and estimated wall time that ``--check`` prints."""

from pathlib import Path

from sim.fill import bed_particle_count
from sim.scene import load_scene
from tumblerlab.app.cli import main
from tumblerlab.errors import TumblerError
from tumblerlab.frame import froude_number

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"

SCENE = """
title = "echo"
[tumbler]
radius_m = 0.07
rpm = 6.5
[wall]
kind = "rough"
particle_diameter_m = 0.006
[bed]
diameter_m = 0.008
density_kg_m3 = 2500.0
[contact]
collision_time_s = 0.001
[time]
duration_s = 2.0
[[tracer]]
diameter_m = 0.012
"""


def _stop(*args, **kwargs):
    raise TumblerError("stopped by the test")


def test_sim_echoes_rotation_and_count(tmp_path, capsys, monkeypatch):
    import sim.tumbler

    monkeypatch.setattr(sim.tumbler, "run_scene", _stop)
    scene_path = tmp_path / "echo.toml"
    scene_path.write_text(SCENE)
    assert main(["sim", str(scene_path), "-o", str(tmp_path / "run.h5"), "--no-progress",
                 "--threads", "1"]) == 2
    out = capsys.readouterr().out
    s = load_scene(scene_path)
    n = bed_particle_count(0.07, 0.3, 0.008, s.bed.diameter_spread, s.bed.packing_fraction,
                           3.141592653589793 / 6 * 0.012 ** 3)
    lines = out.splitlines()
    line = next(x for x in lines if x.startswith("tumbler sim: omega"))
    assert "0.6807 rad/s = 6.5 rpm" in line
    assert f"Froude number {froude_number(s.tumbler.omega_rad_s, 0.07):.3g}" in line
    assert f"{n:,} bed particles of 8 mm + 1 tracer(s)" in line
    # the run's first lines are --check's (the probe's rate and memory aside)
    assert main(["sim", str(scene_path), "--check", "--threads", "1"]) == 0
    check = capsys.readouterr().out.splitlines()
    assert len(check) == len(lines) == 4
    assert check[:2] == lines[:2]
    for a, b in zip(check[2:], lines[2:]):
        assert a.split(":")[0] == b.split(":")[0]


def test_track_echoes_rotation_and_count(tmp_path, capsys, monkeypatch):
    import tracking.pipeline

    monkeypatch.setattr(tracking.pipeline, "track", _stop)
    assert main(["track", str(SAMPLES / "xray_smooth.tif"), "--geometry",
                 str(SAMPLES / "geometry_smooth.toml"), "-o", str(tmp_path / "t.h5"),
                 "--no-progress"]) == 2
    line = next(x for x in capsys.readouterr().out.splitlines()
                if x.startswith("tumbler track: omega"))
    from tumblerlab.config import read_toml
    from tumblerlab.frame import rad_s_to_rpm

    geo = read_toml(SAMPLES / "geometry_smooth.toml")[1]
    omega = _find(geo, "omega_rad_s")
    d = _find(geo, "bed_particle_diameter_m")
    assert f"{float(rad_s_to_rpm(omega)):.4g} rpm" in line
    assert f"Froude number {froude_number(omega, _find(geo, 'radius_m')):.3g}" in line
    count = bed_particle_count(_find(geo, "radius_m"), _find(geo, "fill_fraction"), d, 0.0, 0.6)
    assert f"about {count:,} beads of {d * 1e3:g} mm" in line


def _find(table, key):
    """The value of ``key`` in a nested TOML table (the sample geometry's)."""
    if key in table:
        return table[key]
    for value in table.values():
        if isinstance(value, dict):
            try:
                return _find(value, key)
            except KeyError:
                pass
    raise KeyError(key)


def test_rotation_line_without_omega():
    from tumblerlab.app.cli.options import rotation_line

    line = rotation_line("track", None, 0.07, "1 tracer")
    assert "estimated from the recording" in line and line.endswith("(R = 70 mm); 1 tracer")
