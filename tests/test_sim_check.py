"""dt = "auto" (the largest t_c/n whose binary-collision probes meet the tolerance) and
``tumbler sim --check`` / ``--example`` / ``--quick-example`` (issue 20 items 4 and 5)."""

from __future__ import annotations

import math

import pytest

from sim.collision_probe import (ProbePair, choose_time_step, probe_pair,
                                 scene_impact_speed_m_s, scene_probe_pairs)
from sim.scene import parse_scene, quick_scene_text, scene_to_toml
from tumblerlab.app.cli import main
from tumblerlab.errors import ConfigError

#: A small smooth-wall scene (bed and tracer alike: two probe pairs), t_c = 1 ms.
TINY = """
seed = 2
[tumbler]
radius_m = 0.012
fill_fraction = 0.1
rpm = 30.0
[bed]
diameter_m = 0.003
[contact]
collision_time_s = 0.001
[time]
time_step_s = "auto"
max_collision_error = {tol}
duration_s = 0.05
[settle]
max_duration_s = 0.05
[output]
diagnostics_interval_s = 0.01
[steady]
window_s = 0.04
[[tracer]]
diameter_m = 0.003
"""


def _worst(scene, n):
    c = scene.contact
    return max(max(p.restitution_worst_rel_error, p.contact_time_worst_rel_error)
               for p in (probe_pair(c.collision_time_s, c.restitution, c.collision_time_s / n,
                                    pair, speed_m_s=scene_impact_speed_m_s(scene),
                                    energy=False)
                         for pair in scene_probe_pairs(scene)))


def test_auto_meets_the_tolerance_and_a_tighter_one_gives_a_smaller_step():
    loose = parse_scene(TINY.format(tol=3e-3), "loose.toml")
    tight = parse_scene(TINY.format(tol=1e-3), "tight.toml")
    for scene in (loose, tight):
        choice = scene.time_step_choice
        n, tol = choice.divisor, scene.time.max_collision_error
        assert scene.dt_s == pytest.approx(scene.contact.collision_time_s / n, rel=1e-12)
        # measured again, independently of the choice: within the tolerance at t_c/n ...
        assert _worst(scene, n) <= tol
        # ... and not at the next larger step t_c/(n-1): it is the largest that meets it
        assert _worst(scene, n - 1) > tol
        assert choice.speedup_vs_paper == pytest.approx(50 / n)
        assert set(choice.errors) == {"bed-bed", "bed-wall"}
    assert tight.dt_s < loose.dt_s
    # e = 0.87: the error falls as n^-2, 0.99 % at t_c/10 (worst phase): about t_c/18, t_c/30
    assert 16 <= loose.time_step_choice.divisor <= 20
    assert 28 <= tight.time_step_choice.divisor <= 32
    # the resolved scene holds the chosen number and parses back without probing
    again = parse_scene(scene_to_toml(tight), "again.toml")
    assert again.dt_s == tight.dt_s and again.time_step_choice is None


def test_auto_at_a_loose_tolerance_is_the_scenes_limit():
    scene = parse_scene(TINY.format(tol=0.02), "loose.toml")
    assert scene.time_step_choice.divisor == 10
    assert "largest admissible step" in scene.time_step_choice.summary()


def test_probe_errors_do_not_depend_on_pair_or_speed():
    """The law scales k_n with the pair's mass: every pair (unequal beads, a bead on a fixed
    wall particle or on the sphere wall) and every speed gives the same relative errors."""
    dt = 1e-3 / 20
    pairs = [ProbePair("bed-bed", 1e-3, 1308, 1e-3, 1308),
             ProbePair("tracer-bed", 1.5e-3, 2500, 1e-3, 1308),
             ProbePair("bed-wall", 1e-3, 1308, 3e-3, 0.0, "particle"),
             ProbePair("bed-wall", 1e-3, 1308, 0.07, 0.0, "sphere")]
    ref = probe_pair(1e-3, 0.87, dt, pairs[0], n_phases=2, energy=False)
    assert 1e-3 < ref.restitution_worst_rel_error < 3e-3
    for pair in pairs:
        for speed in (0.01, 0.3, None):
            p = probe_pair(1e-3, 0.87, dt, pair, speed_m_s=speed, n_phases=2, energy=False)
            assert p.restitution_worst_rel_error == pytest.approx(
                ref.restitution_worst_rel_error, rel=1e-6)
            assert p.contact_time_worst_rel_error == pytest.approx(
                ref.contact_time_worst_rel_error, rel=1e-6)
            assert p.max_overlap_ratio <= 0.05 + 1e-9


@pytest.mark.parametrize("text, words", [
    ('[time]\ntime_step_s = "fast"\n', ['time_step_s = \'fast\'', 'or "auto"']),
    ('[time]\ntime_step_s = "AUTO"\n', ['or "auto"']),
    ('[time]\ntime_step_s = true\n', ['or "auto"']),
    ('[time]\nmax_collision_error = 0.5\n', ["max_collision_error", "[1e-05, 0.1]"]),
    ('[time]\nmax_collision_error = "auto"\n', ["max_collision_error"]),
])
def test_invalid_time_step_values_are_one_line_errors(tmp_path, capsys, text, words):
    with pytest.raises(ConfigError) as info:
        parse_scene(text, "case.toml")
    assert str(info.value).startswith("case.toml: [time]")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    assert main(["sim", str(bad), "--check"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(bad) in err
    for w in words:
        assert w in err


def test_check_prints_the_fields_and_runs_nothing(tmp_path, capsys):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(tol=0.02))
    assert main(["sim", str(scene), "--check", "--threads", "1", "--duration", "0.2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("tumbler sim: omega")
    assert lines[1].startswith("dt = auto: t_c/10 = 0.0001 s")
    fields = dict(line.split(": ", 1) for line in lines[2:])
    assert set(fields) == {"particles", "memory", "estimated wall time"}
    s = parse_scene(TINY.format(tol=0.02))
    from sim.fill import bed_particle_count

    n = bed_particle_count(0.012, 0.1, 0.003, s.bed.diameter_spread, s.bed.packing_fraction,
                           math.pi / 6 * 0.003 ** 3)
    assert fields["particles"].startswith(f"{n:,} bed + 1 tracer(s) + 0 wall; dt = 0.0001 s "
                                          f"(t_c/10); steps: ")
    # settling from the free-fall floor sqrt(4 R / g) (0.07 s) capped by max_duration_s
    # (0.05 s: 500 steps), rotation 0.2 s (--duration): 2,000 steps
    assert fields["particles"].endswith("500 to 500 settling + 2,000 rotating")
    assert "MB" in fields["memory"] and "process peak" in fields["memory"]
    assert "M particle-steps/s" in fields["estimated wall time"]
    assert list(tmp_path.iterdir()) == [scene]


def test_estimate_scales_with_steps():
    from sim.run import estimate_run

    scene = parse_scene(TINY.format(tol=0.02))
    est = estimate_run(scene, threads=1, probe_steps=50)
    assert est.particle_steps_per_s > 0 and est.probe_steps == 50
    assert est.wall_s(2000) == pytest.approx(2 * est.wall_s(1000))
    assert est.rotation_steps == 500 and est.n_wall == 0 and est.engine_mb > 0


def test_example_warns_and_names_a_quick_scene(capsys):
    assert main(["sim", "--example"]) == 0
    captured = capsys.readouterr()
    assert "seed = 1" in captured.out
    warning = captured.err.strip()
    assert warning.count("\n") == 0 and "h of rotation" in warning
    assert "--quick-example" in warning and "--check" in warning
    assert main(["sim", "--quick-example"]) == 0
    assert capsys.readouterr().out == quick_scene_text()
    text = quick_scene_text()
    assert 'time_step_s = "auto"' in text


def test_quick_scene_parses_with_an_auto_step():
    scene = parse_scene(quick_scene_text(), "quick.toml")
    assert scene.time_step_choice is not None
    assert scene.time_step_choice.error <= scene.time.max_collision_error
    assert scene.wall.kind == "rough" and len(scene.tracers) == 8


def test_a_declared_number_accepts_only_its_words():
    from tumblerlab.config import check_value, describe, number

    meta = number(0.0, 1.0, unit="s", words=("auto",))
    assert check_value(meta, "auto", "a.toml: [time]", "time_step_s") == "auto"
    assert check_value(meta, 0.5, "a.toml: [time]", "time_step_s") == 0.5
    assert describe(meta) == 'a number in [0, 1] s or "auto"'
    with pytest.raises(ConfigError, match=r"^a.toml: \[time\] time_step_s = 'auto ': expected"):
        check_value(meta, "auto ", "a.toml: [time]", "time_step_s")
    with pytest.raises(ConfigError):
        check_value(number(0.0, 1.0), "auto", "a.toml: [time]", "time_step_s")


def test_a_run_records_what_chose_its_step(tmp_path):
    from sim.output import read_results
    from sim.tumbler import run_scene

    scene = parse_scene(TINY.format(tol=0.02), "tiny.toml")
    res = run_scene(scene, tmp_path / "run.h5", threads=1, progress=False, duration_s=0.01)
    assert res.status == "finished"
    auto = read_results(tmp_path / "run.h5")["time_step_auto"]
    assert auto["divisor"] == 10 and auto["tolerance"] == 0.02
    assert auto["error"] <= 0.02 and auto["speedup_vs_paper"] == 5.0
