"""The cross-validation pipeline (tumblerlab.app.pipelines.crossval): LIGGGHTS' logs read
across continued jobs, and (when LIGGGHTS is installed) a comparison job that ended early
goes on from its restart file; the comparison's measures on synthetic beds and tracks of
known truth; the command line's usage errors."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tumblerlab.app.pipelines import crossval as cv
from tumblerlab.errors import TumblerError

ROOT = Path(__file__).resolve().parents[1]


def _thermo(steps, cpu_per_step):
    return "".join(f"{s:10d} {100:8d} 1.0e-05 {s * cpu_per_step:.4f}\n" for s in steps)


def _write_deck(deck, n_settle=1000, n_steps=4000):
    deck.mkdir(parents=True, exist_ok=True)
    (deck / "deck.json").write_text(f'{{"n_settle_steps": {n_settle}, "n_steps": {n_steps}}}')


def test_totals_over_a_killed_job_and_its_continuation(tmp_path):
    deck = tmp_path / "liggghts"
    _write_deck(deck)
    # first job: settling (ended, Loop time), then the rotation killed at step 2500
    (deck / "log.txt").write_text(
        "run 1000\nStep Atoms KinEng CPU\n" + _thermo(range(0, 1001, 500), 0.01) +
        "Loop time of 10.5 on 1 procs for 1000 steps with 100 atoms\n"
        "reset_timestep 0\nrun 4000\nStep Atoms KinEng CPU\n" +
        _thermo(range(0, 2501, 500), 0.02))
    t = cv.liggghts_totals(deck)
    assert t["steps"] == 1000 + 2500 and not t["finished"]
    assert t["seconds"] == pytest.approx(10.5 + 50.0)     # Loop time, then the last cpu
    # the continuation from the restart at step 2000 runs up to 4000
    (deck / "log.part2.txt").write_text(
        "read_restart restart.tumbler.b\nrun 4000 upto\nStep Atoms KinEng CPU\n" +
        "".join(f"{s:10d} {100:8d} 1.0e-05 {(s - 2000) * 0.02:.4f}\n"
                for s in range(2000, 4001, 500)) +
        "Loop time of 41.0 on 2 procs for 2000 steps with 100 atoms\n")
    t = cv.liggghts_totals(deck)
    assert t["steps"] == 1000 + 2500 + 2000 and t["finished"] and t["procs"] == 2
    assert t["seconds"] == pytest.approx(10.5 + 50.0 + 41.0)
    assert [p.name for p in cv.part_logs(deck)] == ["log.txt", "log.part2.txt"]


def test_the_newest_restart_includes_the_one_a_signal_forced(tmp_path):
    import os

    assert cv.newest_restart(tmp_path) is None
    for age_s, name in ((300, "restart.tumbler.a"), (200, "restart.tumbler.b"),
                        (100, "restart_forced_liggghts_438315.data")):
        (tmp_path / name).write_bytes(b"")
        os.utime(tmp_path / name, (1e9 - age_s, 1e9 - age_s))
    assert cv.newest_restart(tmp_path).name == "restart_forced_liggghts_438315.data"
    os.utime(tmp_path / "restart.tumbler.a", (1e9, 1e9))   # the deck wrote one since
    assert cv.newest_restart(tmp_path).name == "restart.tumbler.a"


def test_a_settling_job_is_not_a_finished_rotation(tmp_path):
    deck = tmp_path / "liggghts"
    _write_deck(deck, n_settle=5000, n_steps=4000)
    (deck / "log.txt").write_text("run 5000\n" + _thermo(range(0, 4501, 500), 0.01))
    assert not cv.liggghts_totals(deck)["finished"]      # step 4500 of the settling
    assert not cv.liggghts_totals(tmp_path / "none")["finished"]


SCENE = """seed = 3
title = "crossval continuation"
[tumbler]
radius_m = 0.02
fill_fraction = 0.3
rpm = 15.0
[wall]
kind = "rough"
particle_diameter_m = 0.004
backing_shell = false
[bed]
diameter_m = 0.004
[time]
duration_s = 0.004
[settle]
rms_speed_m_s = 1e-9
max_duration_s = 0.002
[output]
tracer_interval_s = 0.0005
bed_track_fraction = 1.0
bed_track_interval_s = 0.0005
diagnostics_interval_s = 0.0005
[[tracer]]
name = "tracer0"
diameter_m = 0.004
"""


@pytest.mark.skipif(shutil.which("liggghts") is None or shutil.which("mpirun") is None,
                    reason="LIGGGHTS is not installed")
def test_a_job_that_ended_early_goes_on_from_its_restart(tmp_path, monkeypatch):
    from sim.scene import parse_scene
    from tumblerlab.trackfile import read_track

    scene = parse_scene(SCENE, "scene.toml")
    real = cv.mpirun
    calls = []

    def first_job_ends_at_half(deck, n_proc, args, log_path):
        calls.append(args[1])
        if args[1] == "in.tumbler":   # the job's time limit: half the rotation, then gone
            text = (deck / "in.tumbler").read_text().rstrip("\n").split("\n")
            assert text[-1] == "run 2000"
            (deck / "in.tumbler").write_text("\n".join(text[:-1] + ["run 1100"]) + "\n")
        real(deck, n_proc, args, log_path)

    monkeypatch.setattr(cv, "mpirun", first_job_ends_at_half)
    track, _ = cv.run_liggghts(scene, tmp_path, 1, restart_interval_s=0.001,
                               max_sag_fraction=0.05)
    assert calls == ["in.tumbler", "in.continue"]
    deck = tmp_path / "liggghts"
    assert (deck / "log.part2.txt").exists() and (deck / "tracks.2.dump").exists()
    totals = cv.liggghts_totals(deck)
    # settling 1000 steps, 1100 of rotation, then 1000 -> 2000 from the restart at step 1000
    assert totals["finished"] and totals["steps"] == 1000 + 1100 + 1000
    t = read_track(track).data["t"].to_numpy()
    assert t[-1] == pytest.approx(0.004) and (t[1:] > t[:-1]).all()
    # a second call finds the imported track and runs nothing
    calls.clear()
    cv.run_liggghts(scene, tmp_path, 1)
    assert calls == []


R_M, D_BED_M, OMEGA = 0.035, 0.002, np.pi / 2


def _tilted_bed_track_file(path, angle_deg, layer_m, n_times=5, seed=0):
    """Beds in a 3.5 cm sphere below the plane z = -0.015 + y tan(angle); those within
    ``layer_m`` (vertically) of it flow at 0.5 m/s down the slope, the rest turn with the
    tumbler. One track per bed, sampled at 20 Hz."""
    from compare.kinematic import kinematic_metadata
    from tumblerlab.frame import solid_body_velocity
    from tumblerlab.trackfile import TrackWriter

    rng = np.random.default_rng(seed)
    slope = np.tan(np.radians(angle_deg))
    # a skin of beds just under the whole surface (what the plane fit sees) and the
    # equatorial slab filled from the surface down (what the layer measure sees)
    xy = rng.uniform(-R_M, R_M, (300, 2))
    skin = np.column_stack([xy, -0.015 + xy[:, 1] * slope - rng.uniform(0, 5e-4, len(xy))])
    slab = rng.uniform((-D_BED_M, -2 * D_BED_M, -R_M), (D_BED_M, 2 * D_BED_M, 0.0), (250, 3))
    slab = slab[slab[:, 2] < -0.015 + slab[:, 1] * slope]
    pts = np.concatenate([skin, slab])
    pts = pts[np.linalg.norm(pts, axis=1) < R_M - D_BED_M / 2]
    depth = -0.015 + pts[:, 1] * slope - pts[:, 2]
    vel = solid_body_velocity(pts, OMEGA)
    vel[depth < layer_m, 1] -= 0.5
    t = np.arange(n_times) * 0.05
    with TrackWriter(path, file_metadata=kinematic_metadata(radius_m=R_M)) as w:
        batch = {}
        for i, (p, v) in enumerate(zip(pts, vel)):
            w.create_track(f"p{i}", columns=["vx", "vy", "vz"], flush=False)
            batch[f"p{i}"] = dict(t=t, x=np.full(t.size, p[0]), y=np.full(t.size, p[1]),
                                  z=np.full(t.size, p[2]), vx=np.full(t.size, v[0]),
                                  vy=np.full(t.size, v[1]), vz=np.full(t.size, v[2]))
        w.append_many(batch)


@pytest.fixture(scope="module")
def tilted_beds(tmp_path_factory):
    """surface_and_layer of beds at 30 deg (two random fills) and at 33 deg, layer 6 mm."""
    folder = tmp_path_factory.mktemp("beds")
    got = {}
    for name, angle, seed in (("a", 30.0, 0), ("b", 30.0, 1), ("steep", 33.0, 0)):
        _tilted_bed_track_file(folder / f"{name}.h5", angle, 0.006, seed=seed)
        got[name] = cv.surface_and_layer(folder / f"{name}.h5", R_M, OMEGA, D_BED_M)
    got["cut"] = cv.surface_and_layer(folder / "a.h5", R_M, OMEGA, D_BED_M, t_max=0.1)
    got["wall_rotation"] = cv.wall_rotation(folder / "a.h5", R_M, OMEGA, D_BED_M, 0.2)
    return got


def test_surface_angle_and_layer_of_a_known_bed(tilted_beds):
    got = tilted_beds["a"]
    # a plane fit of the highest beds' tops: the angle within 1 deg of the bed's 30 deg
    assert got["angle_deg"] == pytest.approx(30.0, abs=1.0)
    assert tilted_beds["steep"]["angle_deg"] == pytest.approx(33.0, abs=1.0)
    # the deepest flowing bed of the equatorial slab lies 6 mm (vertically, at y = 0)
    # below the surface, which the slab's highest bed nearly touches
    assert got["layer_m"] == pytest.approx(0.006, abs=0.0015)
    assert got["window_s"] == [0.1, 0.2] and got["n_snapshots"] == 3
    assert len(got["angle_series"]["t_s"]) == 5
    # t_max cuts the window: the second half of what is left
    assert tilted_beds["cut"]["window_s"] == [0.05, 0.1]
    # the fixed bed at the wall below the axis turns with the tumbler
    assert tilted_beds["wall_rotation"] == pytest.approx(1.0, abs=1e-9)


def test_circulation_stats_recover_known_drifts_and_cut_at_t_max(tmp_path):
    from compare.kinematic import kinematic_metadata, kinematic_track

    a = kinematic_track(6, drift_m=1e-3, meta=kinematic_metadata(wall_kind="smooth"))
    b = kinematic_track(6, drift_m=3e-3, meta=kinematic_metadata(wall_kind="smooth"))
    a.write(tmp_path / "a.h5", "tracer0")
    b.write(tmp_path / "b.h5", "tracer0")
    paths = [tmp_path / "a.h5", tmp_path / "b.h5"]
    got = cv.circulation_stats(paths)
    drift = got["drift_m"]
    assert drift["n"] == [6, 6]
    assert drift["tumblerlab"] == pytest.approx(1e-3, abs=2e-4)
    assert drift["liggghts"] == pytest.approx(3e-3, abs=2e-4)
    assert drift["difference"] == pytest.approx(-2e-3, abs=3e-4)
    period = got["period_s"]["tumblerlab"]
    cut = cv.circulation_stats(paths, t_max=3.5 * period)["drift_m"]["n"]
    assert 1 <= cut[0] < 6 and 1 <= cut[1] < 6


def test_table_rows_judge_each_quantity_against_its_tolerance(tilted_beds):
    wall_s = {"tumblerlab_s": 10.0, "tumblerlab_M_steps_s": 5.0, "tumblerlab_threads": 1,
              "liggghts_s": 20.0, "liggghts_M_steps_s": 2.5, "liggghts_procs": 1,
              "liggghts_stopped_early": False}
    same = {"tumblerlab": tilted_beds["a"], "liggghts": tilted_beds["b"], "circulations": {},
            "wall_s": wall_s, "rotation_compared_s": 0.2, "wall_rotation": [0.82, 0.79]}
    rows = cv.table_rows("smooth", same)
    assert "| 0.820 | 0.790 | +0.030 |" in next(r for r in rows if "bed rotation" in r)
    assert next(r for r in rows if "free-surface angle [deg]" in r).endswith("| agrees |")
    steeper = dict(same, liggghts=tilted_beds["steep"])
    rows = cv.table_rows("smooth", steeper)
    assert not next(r for r in rows if "free-surface angle [deg]" in r).endswith("| agrees |")
    assert next(r for r in rows if "RMS difference" in r).endswith("| differs |")


def test_yardstick_compares_two_runs_of_one_engine(tmp_path, tilted_beds):
    from compare.kinematic import kinematic_metadata, kinematic_track

    paths = []
    for name, drift in (("a", 1e-3), ("b", 3e-3)):
        tr = kinematic_track(6, drift_m=drift, meta=kinematic_metadata(wall_kind="smooth"))
        tr.write(tmp_path / f"{name}.h5", "tracer0")
        paths.append(tmp_path / f"{name}.h5")
    with pytest.raises(TumblerError, match="short of"):
        cv.yardstick(paths[0], paths[1], R_M, OMEGA, D_BED_M, t_max=1e3)
    # the statistics themselves: circulation_stats and surface_and_layer, tested above
    y = {"surface": [tilted_beds["a"], tilted_beds["steep"]],
         "circulations": cv.circulation_stats(paths)}
    rows = cv.yardstick_rows("smooth", y)
    assert len(rows) == 4 and all("yardstick, two initial beds" in r for r in rows)
    diff = y["circulations"]["drift_m"]["difference"]
    assert diff == pytest.approx(-2e-3, abs=3e-4)
    assert f"| {1e3 * diff:+.3f} (" in next(r for r in rows if "drift [mm] (n = 6, 6)" in r)
    angle = tilted_beds["a"]["angle_deg"] - tilted_beds["steep"]["angle_deg"]
    assert angle == pytest.approx(-3.0, abs=1.0) and f"| {angle:+.2f} (" in rows[0]


def test_snapshots_leave_out_a_track_that_lacks_later_times(tmp_path):
    from compare.kinematic import kinematic_metadata
    from tumblerlab.trackfile import TrackWriter

    t = np.arange(6) * 0.05
    with TrackWriter(tmp_path / "run.h5", file_metadata=kinematic_metadata()) as w:
        for name, n in (("p1", 3), ("p2", 6), ("p3", 6)):   # p1: only the first part's
            w.create_track(name, columns=["vx", "vy", "vz"])
            w.append(name, t=t[:n], x=np.full(n, 0.01), y=np.zeros(n), z=np.full(n, -0.03),
                     vx=np.zeros(n), vy=np.zeros(n), vz=np.zeros(n))
    times, P, V = cv.snapshots(tmp_path / "run.h5")
    assert P.shape == V.shape == (6, 2, 3) and times[-1] == pytest.approx(0.25)
    assert cv.last_time(tmp_path / "run.h5") == pytest.approx(0.25)
    times, P, _ = cv.snapshots(tmp_path / "run.h5", t_max=0.1)   # all three reach 0.1 s
    assert P.shape == (3, 3, 3)


def test_results_are_written_as_a_table_raw_numbers_and_a_figure(tilted_beds, tmp_path):
    import json

    wall_s = {"tumblerlab_s": 10.0, "tumblerlab_M_steps_s": 5.0, "tumblerlab_threads": 1,
              "liggghts_s": 20.0, "liggghts_M_steps_s": 2.5, "liggghts_procs": 1,
              "liggghts_stopped_early": True}
    results = {"smooth": {"tumblerlab": tilted_beds["a"], "liggghts": tilted_beds["steep"],
                          "circulations": {}, "wall_s": wall_s, "rotation_compared_s": 0.2}}
    table = cv.write_results(results, tmp_path, "crossval_smooth")
    assert table.splitlines()[0].startswith("| wall | quantity | tumblerlab | LIGGGHTS |")
    assert "stopped early" in table and table == cv.results_markdown(results)
    assert (tmp_path / "crossval_smooth.md").read_text() == table + "\n"
    raw = json.loads((tmp_path / "crossval_smooth.json").read_text())
    assert raw["smooth"]["tumblerlab"]["angle_deg"] == pytest.approx(
        tilted_beds["a"]["angle_deg"])
    assert (tmp_path / "crossval_smooth_angle.png").stat().st_size > 10_000


def test_the_script_refuses_a_malformed_yardstick(tmp_path):
    script = ROOT / "bench" / "crossval_liggghts.py"
    for item, message in (("rough=x.h5", "WALL one of smooth"),
                          (f"smooth={tmp_path / 'none.h5'}", "is not a file")):
        got = subprocess.run([sys.executable, str(script), "-o", str(tmp_path), "--wall",
                              "smooth", "--yardstick", item], capture_output=True, text=True)
        assert got.returncode == 2 and message in got.stderr, got.stderr


# ---------------------------------------------- tumblerlab's half against committed numbers

def test_the_committed_reference_is_the_committed_table():
    import json

    table = (ROOT / "docs" / "figures" / "peers" / "crossval.md").read_text()
    parsed = cv.reference_from_table(table)
    assert set(parsed) == {"smooth", "rough"}
    smooth = parsed["smooth"]
    assert smooth["window_s"] == 4.0
    assert smooth["liggghts"]["angle_deg"] == 30.53 and smooth["liggghts"]["cores"] == 1
    assert smooth["tumblerlab_before"]["layer_m"] == pytest.approx(0.0300)
    assert smooth["circulations"]["drift_m"]["n"] == [2506, 2358]
    assert smooth["circulations"]["drift_m"]["ci_low"] == pytest.approx(-0.457e-3)
    assert parsed["rough"]["liggghts"]["wall_rotation"] == 0.979
    # the JSON the --no-liggghts mode reads holds the same 4 s windows
    ref = json.loads((ROOT / "docs/figures/peers/crossval_reference.json").read_text())
    for wall in ("smooth", "rough"):
        four = next(w for w in ref["walls"][wall] if w["window_s"] == 4.0)
        assert four["liggghts"] == pytest.approx(parsed[wall]["liggghts"], rel=1e-5)
        assert four["circulations"]["period_s"] == pytest.approx(
            parsed[wall]["circulations"]["period_s"], rel=1e-5)


def test_reference_errors_recover_the_scatter_behind_a_bootstrap_interval():
    from compare import two_sample

    rng = np.random.default_rng(3)
    a, b = rng.normal(0.0, 5e-3, 900), rng.normal(1e-3, 5e-3, 1200)
    res = two_sample(a, b, rng=0)
    c = {"n": [900, 1200], "ci_low": res["ci_low"], "ci_high": res["ci_high"]}
    got = cv.reference_errors(c)
    assert got["sd"] == pytest.approx(5e-3, rel=0.1)
    assert got["se"][0] == pytest.approx(5e-3 / np.sqrt(900), rel=0.1)
    assert got["se"][1] == pytest.approx(5e-3 / np.sqrt(1200), rel=0.1)


def test_the_longest_committed_window_reached_is_chosen():
    windows = [{"window_s": 4.0}, {"window_s": 2.6}, {"window_s": 0.85}]
    assert cv.choose_reference(windows, 3.0)["window_s"] == 2.6
    assert cv.choose_reference(windows, 4.0)["window_s"] == 4.0
    assert cv.choose_reference(windows, 0.5) is None


def _reference_entry(surface, period_s, n):
    circ = {q: {"tumblerlab_before": m, "liggghts": m, "n": [n, n], "difference": 0.0,
                "ci_low": -h, "ci_high": h}
            for q, m, h in (("period_s", period_s, 0.02), ("drift_m", -1e-3, 3e-4),
                            ("displacement_m", 5e-3, 5e-4))}
    side = dict(surface, wall_rotation=0.8, wall_s=100.0, M_steps_s=5.0, cores=1)
    return {"window_s": 0.2, "tumblerlab_before": side, "liggghts": dict(side),
            "circulations": circ}


def _new_run(surface, shift_s, n):
    circ = {"period_s": {"mean": 2.5 + shift_s, "sd": 0.3, "n": n, "se": 0.3 / np.sqrt(n)},
            "drift_m": {"mean": -1e-3, "sd": 5e-3, "n": n, "se": 5e-3 / np.sqrt(n)},
            "displacement_m": {"mean": 5e-3, "sd": 8e-3, "n": n, "se": 8e-3 / np.sqrt(n)}}
    return {"window_s": 0.2, "reached_s": 0.2, "surface": surface, "circulations": circ,
            "wall_rotation": 0.81, "wall_s": 50.0, "threads": 1, "M_steps_s": 4.0}


def test_before_after_rows_judge_both_differences(tilted_beds):
    ref = _reference_entry(tilted_beds["a"], 2.5, 2000)
    rows = cv.before_after_rows("smooth", _new_run(tilted_beds["b"], 0.0, 2000), ref)
    angle = next(r for r in rows if "free-surface angle [deg]" in r)
    assert angle.count("agrees") == 2
    period = next(r for r in rows if r.startswith("| smooth | period"))
    assert "(n = 2000, 2000, 2000)" in period and period.endswith("| 3 % | agrees |")
    # a period 10 % longer, well resolved by 2,000 circulations, differs from both
    moved = cv.before_after_rows("smooth", _new_run(tilted_beds["b"], 0.25, 2000), ref)
    period = next(r for r in moved if r.startswith("| smooth | period"))
    assert period.count("differs") == 2
    # a steeper bed: the angle differs from before and from LIGGGHTS
    steep = cv.before_after_rows("smooth", _new_run(tilted_beds["steep"], 0.0, 2000), ref)
    assert "agrees" not in next(r for r in steep if "free-surface angle [deg]" in r)
    few = cv.before_after_rows("smooth", _new_run(tilted_beds["b"], 0.25, 10), ref)
    assert next(r for r in few if "| drift" in r).endswith("too few circulations |")
    assert "+0.010" in next(r for r in rows if "bed rotation" in r)
    alone = cv.before_after_rows("smooth", _new_run(tilted_beds["b"], 0.0, 10), None)
    assert "no committed window" in alone[0]
