"""bench/crossval_liggghts.py: LIGGGHTS' logs read across continued jobs, and (when LIGGGHTS is
installed) a comparison job that ended early goes on from its restart file."""

import shutil

import pytest


def _thermo(steps, cpu_per_step):
    return "".join(f"{s:10d} {100:8d} 1.0e-05 {s * cpu_per_step:.4f}\n" for s in steps)


def _write_deck(deck, n_settle=1000, n_steps=4000):
    deck.mkdir(parents=True, exist_ok=True)
    (deck / "deck.json").write_text(f'{{"n_settle_steps": {n_settle}, "n_steps": {n_steps}}}')


def test_totals_over_a_killed_job_and_its_continuation(cv, tmp_path):
    deck = tmp_path / "liggghts"
    _write_deck(deck)
    # first job: settling (ended, Loop time), then the rotation killed at step 2500
    (deck / "log.txt").write_text(
        "run 1000\nStep Atoms KinEng CPU\n" + _thermo(range(0, 1001, 500), 0.01) +
        "Loop time of 10.5 on 1 procs for 1000 steps with 100 atoms\n"
        "reset_timestep 0\nrun 4000\nStep Atoms KinEng CPU\n" +
        _thermo(range(0, 2501, 500), 0.02))
    t = cv._liggghts_totals(deck)
    assert t["steps"] == 1000 + 2500 and not t["finished"]
    assert t["seconds"] == pytest.approx(10.5 + 50.0)     # Loop time, then the last cpu
    # the continuation from the restart at step 2000 runs up to 4000
    (deck / "log.part2.txt").write_text(
        "read_restart restart.tumbler.b\nrun 4000 upto\nStep Atoms KinEng CPU\n" +
        "".join(f"{s:10d} {100:8d} 1.0e-05 {(s - 2000) * 0.02:.4f}\n"
                for s in range(2000, 4001, 500)) +
        "Loop time of 41.0 on 2 procs for 2000 steps with 100 atoms\n")
    t = cv._liggghts_totals(deck)
    assert t["steps"] == 1000 + 2500 + 2000 and t["finished"] and t["procs"] == 2
    assert t["seconds"] == pytest.approx(10.5 + 50.0 + 41.0)
    assert [p.name for p in cv._part_logs(deck)] == ["log.txt", "log.part2.txt"]


def test_the_newest_restart_includes_the_one_a_signal_forced(cv, tmp_path):
    import os

    assert cv._newest_restart(tmp_path) is None
    for age_s, name in ((300, "restart.tumbler.a"), (200, "restart.tumbler.b"),
                        (100, "restart_forced_liggghts_438315.data")):
        (tmp_path / name).write_bytes(b"")
        os.utime(tmp_path / name, (1e9 - age_s, 1e9 - age_s))
    assert cv._newest_restart(tmp_path).name == "restart_forced_liggghts_438315.data"
    os.utime(tmp_path / "restart.tumbler.a", (1e9, 1e9))   # the deck wrote one since
    assert cv._newest_restart(tmp_path).name == "restart.tumbler.a"


def test_a_settling_job_is_not_a_finished_rotation(cv, tmp_path):
    deck = tmp_path / "liggghts"
    _write_deck(deck, n_settle=5000, n_steps=4000)
    (deck / "log.txt").write_text("run 5000\n" + _thermo(range(0, 4501, 500), 0.01))
    assert not cv._liggghts_totals(deck)["finished"]      # step 4500 of the settling
    assert not cv._liggghts_totals(tmp_path / "none")["finished"]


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
def test_a_job_that_ended_early_goes_on_from_its_restart(cv, tmp_path, monkeypatch):
    from sim.scene import parse_scene
    from tumblerlab.trackfile import read_track

    scene = parse_scene(SCENE, "scene.toml")
    real = cv._mpirun
    calls = []

    def first_job_ends_at_half(deck, n_proc, args, log_path):
        calls.append(args[1])
        if args[1] == "in.tumbler":   # the job's time limit: half the rotation, then gone
            text = (deck / "in.tumbler").read_text().rstrip("\n").split("\n")
            assert text[-1] == "run 2000"
            (deck / "in.tumbler").write_text("\n".join(text[:-1] + ["run 1100"]) + "\n")
        real(deck, n_proc, args, log_path)

    monkeypatch.setattr(cv, "_mpirun", first_job_ends_at_half)
    track, _ = cv.run_liggghts(scene, tmp_path, 1, restart_interval_s=0.001,
                               max_sag_fraction=0.05)
    assert calls == ["in.tumbler", "in.continue"]
    deck = tmp_path / "liggghts"
    assert (deck / "log.part2.txt").exists() and (deck / "tracks.2.dump").exists()
    totals = cv._liggghts_totals(deck)
    # settling 1000 steps, 1100 of rotation, then 1000 -> 2000 from the restart at step 1000
    assert totals["finished"] and totals["steps"] == 1000 + 1100 + 1000
    t = read_track(track).data["t"].to_numpy()
    assert t[-1] == pytest.approx(0.004) and (t[1:] > t[:-1]).all()
    # a second call finds the imported track and runs nothing
    calls.clear()
    cv.run_liggghts(scene, tmp_path, 1)
    assert calls == []
