"""``tumbler sim --match TRACK.h5``: the scene of an experiment's track file."""

import numpy as np
import pytest

from compare import CirculationOptions, track_circulations
from compare.kinematic import kinematic_metadata, kinematic_track
from sim.scene import parse_scene
from tumblerlab.app.cli import main
from tumblerlab.app.pipelines.match import match_scene
from tumblerlab.trackfile import read_track


@pytest.fixture
def track(tmp_path):
    meta = kinematic_metadata(source="experiment", wall_kind="rough", fill_fraction=0.35,
                              omega_rad_s=1.2)
    meta.bed_particle_density_kg_m3 = 2500.0
    meta.tracer_diameter_m = 4e-3
    meta.tracer_density_kg_m3 = 2400.0
    path = tmp_path / "exp.h5"
    kinematic_track(4, meta=meta, sample_rate_hz=30.0, noise_m=1e-4, rng=2,
                    omega_rad_s=1.2, fill_fraction=0.35).write(path, "tracer")
    return path, meta


def test_scene_matches_the_metadata_and_the_first_start(track):
    path, meta = track
    m = match_scene(path)
    s = parse_scene(m.text)                               # what is printed runs
    assert s.tumbler.radius_m == meta.tumbler_radius_m
    assert s.tumbler.fill_fraction == meta.fill_fraction
    assert s.tumbler.omega_rad_s == meta.omega_rad_s
    assert s.wall.kind == "rough" and s.wall.particle_diameter_m == meta.wall_particle_diameter_m
    assert s.bed.diameter_m == meta.bed_particle_diameter_m
    assert s.bed.density_kg_m3 == 2500.0
    (tracer,) = s.tracers
    assert tracer.diameter_m == 4e-3 and tracer.density_kg_m3 == 2400.0
    # the start of the first complete circulation, split as compare splits it
    tr = read_track(path, "tracer")
    table = track_circulations(tr, CirculationOptions(smoothing_s=2 / 30)).table
    first = table[table["status"] == "complete"].iloc[0]
    np.testing.assert_allclose(tracer.start_position_m,
                               [first["start_x_m"], first["start_y_m"], first["start_z_m"]])
    assert s.time.duration_s == pytest.approx(tr.duration_s)
    # every matched value says where it came from
    lines = m.text.splitlines()
    for key in ("radius_m", "fill_fraction", "omega_rad_s", "kind", "particle_diameter_m",
                "diameter_m", "density_kg_m3", "start_position_m"):
        line = next(x for x in lines if x.startswith(f"{key} ="))
        assert "# from exp.h5, track 'tracer'" in line
    assert "rpm" in next(x for x in lines if x.startswith("omega_rad_s"))
    from sim.fill import bed_particle_count

    n = bed_particle_count(0.07, 0.35, 2e-3, s.bed.diameter_spread, s.bed.packing_fraction,
                           np.pi / 6 * 4e-3 ** 3)
    assert f"About {n:,} bed particles" in m.text


def test_start_moved_inside_and_no_circulation(tmp_path):
    meta = kinematic_metadata(source="simulation", wall_kind="smooth")
    meta.tracer_diameter_m = 0.012                        # does not fit where the path starts
    path = tmp_path / "big.h5"
    kinematic_track(3, meta=meta, wall_gap_m=1e-3).write(path, "tracer0")
    m = match_scene(path)
    p = np.asarray(m.scene.tracers[0].start_position_m)
    assert np.linalg.norm(p) + 0.006 <= meta.tumbler_radius_m
    assert "towards the centre" in m.sources["tracer.start_position_m"]
    short = tmp_path / "short.h5"                          # half a turn: no complete circulation
    k = kinematic_track(1, meta=kinematic_metadata())
    cols = {c: v[: len(v) // 4] for c, v in k.columns().items()}
    from tumblerlab.trackfile import write_track

    write_track(short, "tracer0", cols, k.meta)
    m = match_scene(short)
    assert m.start is None and m.scene.tracers[0].start_position_m is None
    assert "no complete circulation" in m.text


def test_cli_prints_the_scene(track, capsys, tmp_path):
    path, _ = track
    assert main(["sim", "--match", str(path)]) == 0
    out = capsys.readouterr().out
    assert out == match_scene(path).text
    assert main(["sim", "--match", str(tmp_path / "nope.h5")]) == 2
    err = capsys.readouterr().err
    assert "nope.h5" in err and "Traceback" not in err


def test_warns_when_the_recording_turns_at_another_rate(tmp_path, capsys):
    """A fixed bed turning 30 % slower than the recorded omega: one line, both rates."""
    meta = kinematic_metadata(source="experiment", wall_kind="smooth", omega_rad_s=1.2)
    meta.extra = {"omega_estimate_rad_s": 0.84, "omega_estimate_err_rad_s": 0.01}
    path = tmp_path / "slip.h5"
    kinematic_track(3, meta=meta, sample_rate_hz=30.0, omega_rad_s=1.2).write(path, "tracer")
    m = match_scene(path)
    (line,) = m.warnings
    assert "1.2 rad/s (11.46 rpm)" in line and "0.84 +- 0.01 rad/s (8.021 rpm)" in line
    assert "-30 %" in line and "\n" not in line
    assert m.scene.tumbler.omega_rad_s == 1.2                  # the recorded omega is kept
    assert "WARNING" in next(x for x in m.text.splitlines() if x.startswith("omega_rad_s"))
    assert main(["sim", "--match", str(path)]) == 0
    captured = capsys.readouterr()
    assert captured.err.strip() == f"tumbler sim: warning: {line}"
    assert captured.out == m.text
    # within 5 % (or 3 errors of the estimate), or no estimate at all: no warning
    for extra in ({"omega_estimate_rad_s": 1.17, "omega_estimate_err_rad_s": 0.01},
                  {"omega_estimate_rad_s": 0.9, "omega_estimate_err_rad_s": 0.2}, {}):
        meta.extra = extra
        ok = tmp_path / f"ok{len(extra)}_{extra.get('omega_estimate_rad_s', 0)}.h5"
        kinematic_track(3, meta=meta, sample_rate_hz=30.0, omega_rad_s=1.2).write(ok, "tracer")
        assert match_scene(ok).warnings == []
