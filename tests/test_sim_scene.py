"""Scene files: defaults are the paper's standard case; every field validated; round trip."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sim.scene import (default_scene, example_scene_text, load_scene, parse_scene,
                       scene_to_toml)
from tumblerlab.app.cli import main
from tumblerlab.errors import ConfigError


def _strip(scene):
    return dataclasses.replace(scene, source="")


def test_defaults_are_the_papers_standard_case():
    s = default_scene()
    assert s.tumbler.radius_m == 0.07 and s.tumbler.fill_fraction == 0.30
    assert s.tumbler.omega_rad_s == pytest.approx(15 * 2 * math.pi / 60)
    assert s.tumbler.gravity_m_s2 == 9.81
    assert s.bed.diameter_m == 2e-3 and s.bed.diameter_spread == 0.05
    assert s.bed.density_kg_m3 == 1308.0
    c = s.contact
    assert (c.restitution, c.mu_particle, c.mu_wall, c.collision_time_s) == (0.87, 0.7, 0.7, 1e-4)
    assert s.dt_s == pytest.approx(2e-6)
    assert len(s.tracers) == 1 and s.tracers[0].diameter_m == 3e-3
    assert s.tracers[0].density_kg_m3 == 1308.0 and s.tracers[0].start_position_m is None
    assert s.output.snapshot_interval_s == 0.0 and s.output.bed_track_fraction == 0.0


def test_example_text_parses_to_the_defaults():
    assert _strip(parse_scene(example_scene_text())) == _strip(default_scene())


def test_resolved_toml_round_trips_exactly():
    s = parse_scene("""
seed = 3
[tumbler]
omega_rad_s = 0.7
[wall]
kind = "rough"
particle_diameter_m = 0.004
[[tracer]]
name = "a"
start_position_m = [0.01, 0.0, -0.05]
[[tracer]]
name = "b"
diameter_m = 0.002
density_kg_m3 = 2500
""")
    again = parse_scene(scene_to_toml(s))
    assert _strip(again) == _strip(s)
    assert again.tracers[1].density_kg_m3 == 2500.0 and again.wall_particle_diameter_m == 0.004


@pytest.mark.parametrize("text, words", [
    ("[tumbler]\nradius_m = 0.0\n", ["[tumbler]", "radius_m", "[0.001, 10] m"]),
    ("[tumbler]\nfill_fraction = 0.95\n", ["fill_fraction", "0.95", "[0.02, 0.8]"]),
    ("[tumbler]\nfill_fraction = \"high\"\n", ["fill_fraction", "'high'"]),
    ("[tumbler]\nrpm = 15\nomega_rad_s = 1.0\n", ["either omega_rad_s or rpm"]),
    ("[tumbler]\nrpm = 400\n", ["Froude", "centrifuges"]),
    ("[bed]\ncolour = 1\n", ["unknown key 'colour'", "diameter_m"]),
    ("extra = 1\n", ["unknown key 'extra'"]),
    ("[wall]\nkind = \"bumpy\"\n", ["kind", "'smooth', 'rough'"]),
    ("[wall]\nkind = \"rough\"\n", ["particle_diameter_m", "[0.00025, 0.006] m"]),
    ("[wall]\nkind = \"rough\"\nparticle_diameter_m = 0.01\n", ["particle_diameter_m"]),
    ("[wall]\nparticle_diameter_m = 0.002\n", ["smooth wall has no particles"]),
    ("[contact]\nrestitution = 1.5\n", ["restitution", "[0.01, 1]"]),
    ("[time]\ntime_step_s = 1e-4\n", ["time_step_s", "collision_time_s / 10"]),
    ("[output]\ntracer_interval_s = 1e-7\n", ["tracer_interval_s", "time step"]),
    ("[wall]\nbacking_shell = 1\n", ["backing_shell", "true or false"]),
    ("seed = -1\n", ["seed", "integer"]),
    ("[[tracer]]\nstart_position_m = [0.0, 0.0]\n", ["start_position_m", "[x, y, z]"]),
    ("[[tracer]]\nstart_position_m = [0.0, 0.0, -0.0695]\n", ["inside the sphere"]),
    ("[[tracer]]\nname = \"a\"\n[[tracer]]\nname = \"a\"\n", ["unique"]),
    ("[[tracer]]\nname = \"bed_1\"\n", ["'bed_'"]),
    ("[tumbler\n", ["not valid TOML"]),
])
def test_bad_values_name_file_key_and_range(text, words):
    with pytest.raises(ConfigError) as info:
        parse_scene(text, "case.toml")
    msg = str(info.value)
    assert msg.startswith("case.toml")
    for w in words:
        assert w in msg


def test_load_scene_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such scene file"):
        load_scene(tmp_path / "absent.toml")


def test_cli_example_and_one_line_errors(tmp_path, capsys):
    assert main(["sim", "--example"]) == 0
    out = capsys.readouterr().out
    assert out == example_scene_text()
    bad = tmp_path / "bad.toml"
    bad.write_text("[bed]\ndensity_kg_m3 = 0\n")
    assert main(["sim", str(bad), "-o", str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "density_kg_m3" in err and str(bad) in err
    # -o into a missing folder creates it (as every subcommand does), then the scene's
    # mistake is reported
    assert main(["sim", str(bad), "-o", str(tmp_path / "no" / "r.h5")]) == 2
    assert (tmp_path / "no").is_dir() and "density_kg_m3" in capsys.readouterr().err
