"""The sim run's safety: locks, write failures, old checkpoints, warnings, instabilities.

Most tests drive the run with the numpy stand-in engine of test_sim_tumbler_driver.py;
the two instability tests run the real engine on tiny scenes (too soft, too stiff).
"""

from __future__ import annotations

import errno
import math

import h5py
import numpy as np
import pytest
from test_sim_tumbler_driver import FAKE, TINY

import sim.tumbler
from sim.checkpoint import FORMAT_NAME, checkpoint_path, load_checkpoint
from sim.output import read_results
from sim.run import explain_instability
from sim.scene import parse_scene, scene_to_toml
from sim.state import RunState
from sim.triggers import Periodic, interval_steps
from sim.tumbler import run_scene
from tumblerlab.app.cli import main
from tumblerlab.errors import ConfigError, TumblerError
from tumblerlab.outputs import OutputLock, OutputLockedError, OutputWriteError, lock_path
from tumblerlab.trackfile import list_tracks, read_track

#: TINY, shorter: 0.05 s of rotation, at most 0.15 s of settling, dt = t_c / 10.
SHORT = (TINY.replace("duration_s = 0.2", "duration_s = 0.05\ntime_step_s = 5e-4")
         .replace("max_duration_s = 0.3", "max_duration_s = 0.15"))


def _scene(text=SHORT):
    return parse_scene(text, "tiny.toml")


def _run(path, text=SHORT, **kw):
    kw.setdefault("progress", False)
    return run_scene(_scene(text), path, api=FAKE, **kw)


@pytest.fixture
def fake_cli(monkeypatch, tmp_path):
    """``tumbler sim`` on the stand-in engine; returns (scene file, output)."""
    monkeypatch.setattr(sim.tumbler, "engine_api", lambda: FAKE)

    def write(text=SHORT):
        scene = tmp_path / "scene.toml"
        scene.write_text(text)
        return scene, tmp_path / "run.h5"
    return write


# ------------------------------------------------------------------ triggers

def test_periodic_trigger_fires_on_its_phase_and_period():
    t = Periodic(4, phase=2)
    assert [s for s in range(15) if t(s)] == [2, 6, 10, 14]
    assert [t.next_after(s) for s in (0, 2, 5, 6)] == [2, 6, 6, 10]
    assert Periodic.from_interval(0.01, 0.003).period == 3 == interval_steps(0.01, 0.003)
    assert interval_steps(1e-9, 1.0) == 1
    with pytest.raises(ValueError, match="period >= 1"):
        Periodic(0)


# ------------------------------------------------------------------ the caller's scene

def test_run_scene_leaves_the_callers_scene_as_it_was(tmp_path):
    scene = _scene()
    before = scene_to_toml(scene)
    res = run_scene(scene, tmp_path / "run.h5", api=FAKE, progress=False, duration_s=0.02)
    assert res.status == "finished"
    assert scene_to_toml(scene) == before and scene.time.duration_s == 0.05
    assert read_track(tmp_path / "run.h5", "tracer0").data["t"].iloc[-1] == pytest.approx(0.02)


# ------------------------------------------------------------------ locks

def test_a_second_writer_is_refused_and_the_output_stays_intact(tmp_path):
    """The seed-3 / seed-4 clash: while one run holds the output, another run of another
    scene is refused before it writes anything, and the file keeps the first run's scene."""
    path = tmp_path / "run.h5"
    _run(path)
    before = path.read_bytes(), checkpoint_path(path).read_bytes()
    with OutputLock(path):   # a run in progress on it
        with pytest.raises(OutputLockedError, match="being written by process"):
            _run(path, SHORT.replace("seed = 7", "seed = 4"))
        with pytest.raises(OutputLockedError):
            _run(path, resume=True, duration_s=0.06)
    assert (path.read_bytes(), checkpoint_path(path).read_bytes()) == before
    assert not lock_path(path).exists()
    assert parse_scene(h5py.File(path, "r")["sim"].attrs["scene_toml"]).seed == 7


def test_cli_refuses_a_locked_output_in_one_line(fake_cli, capsys):
    scene, out = fake_cli()
    with OutputLock(out):
        assert main(["sim", str(scene), "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "being written by process" in err and not out.exists()


def test_stale_lock_of_a_dead_run_is_taken_over_and_noted(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "run.h5"
    code = ("import os, sys; from tumblerlab.outputs import OutputLock; "
            "OutputLock(sys.argv[1]).acquire(); os._exit(1)")
    subprocess.run([sys.executable, "-c", code, str(path)], check=False)
    assert lock_path(path).exists()
    res = _run(path)
    assert res.status == "finished" and not lock_path(path).exists()
    assert any("took over the stale lock of process" in n for n in read_results(path)["notes"])


def test_existing_output_is_untouched_when_the_bed_cannot_be_built(tmp_path):
    path = tmp_path / "run.h5"
    path.write_bytes(b"an earlier result")
    crowded = SHORT.replace("fill_fraction = 0.15", "fill_fraction = 0.8")
    with pytest.raises(ConfigError, match="lower the fill fraction"):
        _run(path, crowded)
    assert path.read_bytes() == b"an earlier result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


# ------------------------------------------------------------------ write failures

def _fail_from_save(monkeypatch, n_good):
    """Make every checkpoint after the first ``n_good`` fail half-written with ENOSPC."""
    import sim.checkpoint as ckpt

    saves = []
    real_write, real_value = RunState.write, ckpt._write_value

    def write(self, group):
        saves.append(self.step)
        real_write(self, group)

    def value(group, key, v):
        if len(saves) > n_good:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_value(group, key, v)

    monkeypatch.setattr(RunState, "write", write)
    monkeypatch.setattr(ckpt, "_write_value", value)
    return saves


def test_disk_full_while_checkpointing_names_the_last_good_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "run.h5"
    saves = _fail_from_save(monkeypatch, n_good=2)
    scene = _scene()
    scene.checkpoint.interval_wall_s = 1e-9     # a checkpoint at every stop
    with pytest.raises(OutputWriteError) as exc:
        run_scene(scene, path, api=FAKE, progress=False)
    msg = str(exc.value)
    good_step = saves[1]
    assert "\n" not in msg and "no space left on the device" in msg
    assert f"the last good checkpoint is {checkpoint_path(path)} (settling step {good_step})" \
        in msg and "--resume" in msg
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5", "run.h5.checkpoint"]
    monkeypatch.undo()
    _, state = load_checkpoint(checkpoint_path(path))
    assert state.phase == "settle" and state.step == good_step
    res = run_scene(_scene(), path, api=FAKE, progress=False, resume=True)
    assert res.status == "finished"
    full = _run(tmp_path / "full.h5")
    assert full.status == "finished"
    for name in ("tracer0", "tracerB"):
        assert np.array_equal(read_track(path, name).data.to_numpy(),
                              read_track(tmp_path / "full.h5", name).data.to_numpy())


def test_disk_full_in_the_cli_is_one_line_without_traceback(fake_cli, monkeypatch, capsys):
    scene, out = fake_cli()
    _fail_from_save(monkeypatch, n_good=0)
    assert main(["sim", str(scene), "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "cannot write the checkpoint (no space left on the device)" in err
    assert "no checkpoint was written" in err
    assert not (out.parent / "run.h5.checkpoint.tmp").exists() and not lock_path(out).exists()


# ------------------------------------------------------------------ old checkpoints

def test_checkpoint_without_versioned_state_is_refused(tmp_path):
    path = tmp_path / "run.h5"
    _run(path)
    with h5py.File(checkpoint_path(path), "w") as f:   # the format before RunState
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = 1
        f.create_dataset("loop", data='{"phase": "rotate"}')
        f.create_group("engine")
    with pytest.raises(TumblerError) as exc:
        _run(path, resume=True)
    msg = str(exc.value)
    assert msg.startswith(str(checkpoint_path(path))) and "\n" not in msg
    assert "format 1" in msg and "run the scene again without --resume" in msg


def test_checkpoint_of_another_state_version_is_refused(tmp_path):
    path = tmp_path / "run.h5"
    _run(path)
    with h5py.File(checkpoint_path(path), "r+") as f:
        f["run"].attrs["state_version"] = 99
    with pytest.raises(TumblerError, match="run state version 99"):
        _run(path, resume=True)


def _flip_a_byte_of(path, dataset, at=8):
    """Flip one bit of a dataset's stored bytes in the file (a damaged sector)."""
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        offset = ds.id.get_offset()
        if offset is None:                      # chunked: the first chunk
            offset = ds.id.get_chunk_info(0).byte_offset
        offset += min(at, ds.id.get_storage_size() - 1)
    with open(path, "r+b") as fh:
        fh.seek(offset)
        b = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([b[0] ^ 0x10]))


def test_damaged_checkpoint_is_refused_on_resume_in_one_line(tmp_path):
    """A flipped bit in the engine's state or in the loop's state: the content digest
    (format 3) no longer matches; the resume is refused with one line naming the
    checkpoint (a TumblerError: ``tumbler sim`` prints it as its one error line), and the
    output is left as it was."""
    path = tmp_path / "run.h5"
    _run(path)
    ckpt = checkpoint_path(path)
    with h5py.File(ckpt, "r") as f:
        assert f.attrs["format_version"] == 3 and len(f.attrs["content_sha256"]) == 64
        big = max((k for k in f["engine"] if isinstance(f["engine"][k], h5py.Dataset)),
                  key=lambda k: f["engine"][k].id.get_storage_size())
    load_checkpoint(ckpt)                       # intact: reads
    pristine = ckpt.read_bytes()
    for dataset in (f"engine/{big}", "run/radii_m"):
        ckpt.write_bytes(pristine)
        _flip_a_byte_of(ckpt, dataset)
        before = path.read_bytes()
        with pytest.raises(TumblerError) as exc:
            _run(path, resume=True, duration_s=0.06)
        msg = str(exc.value)
        assert msg.startswith(f"{ckpt}: the checkpoint is damaged") and "\n" not in msg, msg
        assert "checksum" in msg
        assert path.read_bytes() == before


def test_checkpoint_of_format_2_without_digest_is_still_read(tmp_path):
    path = tmp_path / "run.h5"
    _run(path)
    with h5py.File(checkpoint_path(path), "r+") as f:
        f.attrs["format_version"] = 2
        del f.attrs["content_sha256"]
    engine, state = load_checkpoint(checkpoint_path(path))
    assert state.phase == "rotate" and engine


# ------------------------------------------------------------------ useless results

def test_bed_that_did_not_settle_is_reported(fake_cli, capsys):
    text = SHORT.replace("max_duration_s = 0.15", "max_duration_s = 0.03")
    seen = []
    res = run_scene(_scene(text), fake_cli()[1], api=FAKE, progress=False,
                    on_warning=seen.append)
    assert res.results["settle"]["settled"] is False
    assert len(seen) == 1 and seen == res.warnings == res.results["warnings"]
    assert "did not settle" in seen[0] and "max_duration_s = 0.03" in seen[0]
    # and the command says so
    scene, out = fake_cli(text)
    out.unlink()
    checkpoint_path(out).unlink()
    assert main(["sim", str(scene), "-o", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "tumbler sim: warning: the bed did not settle before rotation" in err


def test_zero_tracers_warn_and_no_track_at_all_exits_3(fake_cli, capsys):
    no_tracer = "tracer = []\n" + SHORT[:SHORT.index("[[tracer]]")]
    scene, out = fake_cli(no_tracer.replace("bed_track_fraction = 0.25",
                                            "bed_track_fraction = 0.0"))
    assert main(["sim", str(scene), "-o", str(out), "--no-progress"]) == 3
    err = capsys.readouterr().err
    assert "warning: the scene has no [[tracer]]" in err and "no bed-particle track" in err
    assert "holds no track" in err and list_tracks(out) == []
    # bed tracks still serve: a warning, exit 0
    scene, out = fake_cli(no_tracer)
    out.unlink()
    checkpoint_path(out).unlink()
    assert main(["sim", str(scene), "-o", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "no [[tracer]]" in err and "bed-particle" not in err and list_tracks(out)


def test_empty_scene_file_is_refused(fake_cli, capsys):
    scene, out = fake_cli("# nothing but a comment\n\n")
    assert main(["sim", str(scene), "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "the scene file is empty" in err and err.count("\n") == 1 and not out.exists()


# ------------------------------------------------------------------ instabilities

REAL = """
[tumbler]
radius_m = 0.012
fill_fraction = 0.3
rpm = 30.0
[bed]
diameter_m = 0.003
[contact]
collision_time_s = {t_c}
restitution = {e}
[time]
duration_s = 0.1
{dt}
[settle]
max_duration_s = 0.15
[output]
diagnostics_interval_s = 0.01
[steady]
window_s = 0.1
[[tracer]]
diameter_m = 0.003
"""


def _unstable(tmp_path, **fmt):
    from sim.engine import InstabilityError

    path = tmp_path / "run.h5"
    with pytest.raises(InstabilityError) as exc:
        run_scene(parse_scene(REAL.format(**fmt), "<scene>"), path, threads=1, progress=False)
    msg = str(exc.value)
    assert "\n" not in msg and str(checkpoint_path(path)) in msg
    assert "t_c_s" not in msg and "dt_s" not in msg and "increase" not in msg
    return msg


def test_too_soft_contact_is_told_to_be_stiffer(tmp_path):
    """t_c = 5 ms: settling beads overlap beyond 10 %; the remedy is a smaller
    collision_time_s (the engine's "increase t_c_s" was backwards)."""
    msg = _unstable(tmp_path, t_c=5e-3, e=0.87, dt="")
    assert "overlap of" in msg and "limit 10 %" in msg and "while the bed settled" in msg
    assert "smaller [contact] collision_time_s (now 0.005 s" in msg
    suggested = float(msg.split("about ")[1].split(" s")[0])
    assert suggested < 5e-3 * 0.5


def test_too_stiff_for_its_step_is_told_a_smaller_time_step(tmp_path):
    """e = 0.01 at dt = t_c / 5 (allowed as a large step): the damping makes the step
    unstable; the remedy is a smaller time_step_s, and not a larger collision_time_s."""
    msg = _unstable(tmp_path, t_c=1e-3, e=0.01,
                    dt="time_step_s = 2e-4\nallow_large_time_step = true")
    assert "[time] time_step_s = 0.0002 s (t_c / 5)" in msg
    assert "at most 2.71e-05 s" in msg and "is no remedy" in msg
    assert "smaller [contact] collision_time_s" not in msg


def test_instability_advice_follows_the_cause():
    """Without running: the same engine report gets the remedy of the scene's cause."""
    overlap = ("DEM unstable at step 9 (t = 0.1 s): an overlap of 20.0 % of the smaller "
               "diameter (limit 10 %); reduce dt_s or the speeds, or decrease t_c_s (a stiffer "
               "contact overlaps less)")
    soft = parse_scene(REAL.format(t_c=5e-3, e=0.87, dt=""))
    msg = explain_instability(overlap, soft, "rotate")
    assert msg.startswith("DEM unstable at step 9 (t = 0.1 s): an overlap of 20.0 % of the "
                          "smaller diameter (limit 10 %), while the tumbler turned. ")
    assert "about 0.00125 s" in msg and "reduce" not in msg
    spring = parse_scene(REAL.format(t_c=1e-3, e=0.87,
                                     dt="time_step_s = 2e-4\nallow_large_time_step = true"))
    msg = explain_instability(overlap, spring, "settle")
    assert "at most 0.0001 s" in msg and "larger [contact] collision_time_s, at least 0.002 s" \
        in msg
    blew = ("DEM blew up at step 3 (t = 6e-05 s): non-finite position or velocity of "
            "particle(s) [4]; reduce dt_s (now 2e-05 s) or check the initial overlaps")
    msg = explain_instability(blew, soft, "settle")
    assert "smaller [time] time_step_s (now 0.0001 s = t_c / 50)" in msg
    assert math.isclose(soft.dt_s, 1e-4)
