"""tumbler batch: expansion, parallel runs, up-to-date skips, failures, resume, Dask."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import tomllib

import pandas as pd
import pytest

from tumblerlab.app.pipelines.batch import job_argv, load_batch, run_jobs, sim_can_resume
from tumblerlab.config import dumps_toml as toml_dumps
from tumblerlab.errors import ConfigError

PY = sys.executable

# a cheap stand-in for a producer: writes a kinematic track to the path given
MAKE_TRACK = ("import sys; from compare.kinematic import kinematic_track, kinematic_metadata; "
              "kinematic_track(4, drift_m=float(sys.argv[2]), "
              "meta=kinematic_metadata(wall_kind=sys.argv[3])).write(sys.argv[1])")


def write_batch(folder, extra=""):
    text = textwrap.dedent(f"""
        [batch]
        workers = 2

        [[command]]
        name = "smooth"
        argv = [{json.dumps(PY)}, "-c", {json.dumps(MAKE_TRACK)}, "{{output}}", "0.0005", "smooth"]
        outputs = ["made/smooth.h5"]

        [[command]]
        name = "rough"
        argv = [{json.dumps(PY)}, "-c", {json.dumps(MAKE_TRACK)}, "{{output}}", "0.002", "rough"]
        outputs = ["made/rough.h5"]

        [[compare]]
        name = "walls"
        inputs = ["smooth", "rough"]
        [compare.options]
        n_resamples = 200
        segments_per_case = 2
        """) + textwrap.dedent(extra)
    path = folder / "batch.toml"
    path.write_text(text)
    return path


def statuses(summary):
    return dict(zip(summary["name"], summary["status"]))


def test_batch_runs_skips_and_reruns(tmp_path):
    spec = load_batch(write_batch(tmp_path), tmp_path / "out")
    summary = run_jobs(spec, progress=False)
    assert statuses(summary) == {"smooth": "done", "rough": "done", "walls": "done"}
    out = tmp_path / "out"
    assert (out / "compare" / "walls" / "report.html").exists()
    assert {"summary.csv", "summary.md", "summary.html"} <= {p.name for p in out.iterdir()}
    comp = pd.read_csv(out / "compare" / "walls" / "comparisons.csv")
    assert "smooth - rough" in set(comp["kind"])
    # everything up to date: nothing runs again
    again = run_jobs(load_batch(tmp_path / "batch.toml", out), progress=False)
    assert set(again["status"]) == {"skipped"}
    # a changed job reruns, and so does the report that reads it
    write_batch(tmp_path).write_text(
        (tmp_path / "batch.toml").read_text().replace('"0.002", "rough"', '"0.003", "rough"'))
    third = run_jobs(load_batch(tmp_path / "batch.toml", out), progress=False)
    assert statuses(third) == {"smooth": "skipped", "rough": "done", "walls": "done"}


def test_failed_job_is_reported_and_does_not_stop_others(tmp_path):
    extra = f"""
        [[command]]
        name = "broken"
        argv = [{json.dumps(PY)}, "-c", "import sys; sys.exit('no such stack: s.tif')"]
        outputs = ["made/broken.h5"]

        [[compare]]
        name = "needs-broken"
        inputs = ["broken", "smooth"]
        """
    spec = load_batch(write_batch(tmp_path, extra), tmp_path / "out")
    summary = run_jobs(spec, progress=False).set_index("name")
    assert summary.loc["broken", "status"] == "failed"
    assert "no such stack: s.tif" in summary.loc["broken", "reason"]
    assert summary.loc["needs-broken", "status"] == "not run"
    assert "broken" in summary.loc["needs-broken", "reason"]
    assert summary.loc["walls", "status"] == "done"
    # the command line reports the failure with its reason and a non-zero status
    proc = subprocess.run([PY, "-m", "tumblerlab.app.cli", "batch", str(tmp_path / "batch.toml"),
                           "-o", str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 1 and "failed broken" in proc.stdout


def test_resume_after_interruption(tmp_path):
    flag = tmp_path / "go"
    slow = (f"import os, sys, time\n"
            f"for _ in range(2400):\n"
            f"    if os.path.exists({str(flag)!r}): break\n"
            f"    time.sleep(0.05)\n"
            f"open(sys.argv[1], 'w').write('x')\n")
    extra = f"""
        [[command]]
        name = "slow"
        argv = [{json.dumps(PY)}, "-c", {json.dumps(slow)}, "{{output}}"]
        outputs = ["made/slow.txt"]
        """
    batch = write_batch(tmp_path, extra)
    out = tmp_path / "out"
    # a runner started in the background (``cmd &``) ignores SIGINT and its children
    # inherit that; give the batch the default disposition, as an interactive shell does
    proc = subprocess.Popen([PY, "-m", "tumblerlab.app.cli", "batch", str(batch), "-o", str(out),
                             "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    stamps = out / ".batch"
    deadline = time.time() + 120
    while time.time() < deadline and not (stamps / "walls.json").exists():
        time.sleep(0.1)
    assert (stamps / "walls.json").exists()
    os.killpg(proc.pid, signal.SIGINT)                     # Ctrl-C while "slow" runs
    assert proc.wait(timeout=120) == 130   # generous: worker shutdown on a loaded machine
    first = pd.read_csv(out / "summary.csv").set_index("name")["status"].to_dict()
    assert first["slow"] == "not run" and first["walls"] == "done"
    flag.write_text("")
    summary = run_jobs(load_batch(batch, out), progress=False)
    assert statuses(summary) == {"smooth": "skipped", "rough": "skipped", "walls": "skipped",
                                 "slow": "done"}


def test_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = load_batch(write_batch(tmp_path), tmp_path / "out")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        summary = run_jobs(spec, scheduler=cluster.scheduler_address, progress=False)
    assert set(summary["status"]) == {"done"}
    assert (tmp_path / "out" / "compare" / "walls" / "report.html").exists()


def test_sim_variants_and_track_globs(tmp_path):
    scene = {"seed": 1, "tumbler": {"radius_m": 0.07, "fill_fraction": 0.3, "rpm": 15.0},
             "wall": {"kind": "smooth", "particle_diameter_m": 0.0},
             "tracer": [{"name": "tracer0", "diameter_m": 0.003,
                         "start_position_m": [-0.03, 0.0, -0.05]}]}
    (tmp_path / "scene.toml").write_text(toml_dumps(scene))
    assert tomllib.loads(toml_dumps(scene)) == scene
    for name in ("a.tif", "b.tif"):
        (tmp_path / "stacks").mkdir(exist_ok=True)
        (tmp_path / "stacks" / name).write_bytes(b"")
    (tmp_path / "geometry.toml").write_text("[source]\n")
    (tmp_path / "batch.toml").write_text(textwrap.dedent("""
        [[track]]
        name = "xray"
        stacks = "stacks/*.tif"
        geometry = "geometry.toml"

        [[sim]]
        name = "std"
        scene = "scene.toml"
        duration_s = 2.5
        threads = 1
        [sim.vary]
        wall = [{kind = "smooth", particle_diameter_m = 0.0},
                {kind = "rough", particle_diameter_m = 0.002}]
        "tumbler.fill_fraction" = [0.2, 0.3, 0.5]

        [[compare]]
        name = "all"
        inputs = ["std", "xray"]
        """))
    spec = load_batch(tmp_path / "batch.toml", tmp_path / "out")
    kinds = [j.kind for j in spec.jobs]
    assert kinds.count("track") == 2 and kinds.count("sim") == 6 and kinds.count("compare") == 1
    sims = [j for j in spec.jobs if j.kind == "sim"]
    rough = [j for j in sims if j.params["overrides"]["wall"]["kind"] == "rough"]
    variant = tomllib.loads(open(rough[0].params["scene"]).read())
    assert variant["wall"] == {"kind": "rough", "particle_diameter_m": 0.002}
    assert variant["tracer"][0]["start_position_m"] == [-0.03, 0.0, -0.05]
    assert {v["tumbler"]["fill_fraction"] for v in
            (tomllib.loads(open(j.params["scene"]).read()) for j in sims)} == {0.2, 0.3, 0.5}
    argv = job_argv(sims[0], "x.h5")
    assert argv[1:4] == ["-m", "tumblerlab.app.cli", "sim"] and argv[-4:] == [
        "--duration", "2.5", "--threads", "1"]
    track = next(j for j in spec.jobs if j.kind == "track")
    assert job_argv(track, "t.h5")[3:] == ["track", track.params["stack"], "--geometry",
                                           str(tmp_path / "geometry.toml"), "-o", "t.h5"]
    compare = spec.jobs[-1]
    assert len(compare.inputs) == 8 and len(compare.depends) == 8


@pytest.mark.parametrize("text, match", [
    ("[[sim]]\nname = 'a'\n", r"b\.toml: \[\[sim\]\] scene is missing: expected a string"),
    ("[[sim]]\nname = 'a b'\nscene = 's.toml'\n", r"\[\[sim\]\] name = 'a b': expected a name"),
    ("[[sim]]\nname = 'a'\nscene = 's.toml'\nthreads = 0\n",
     r"\[\[sim\]\] threads = 0: expected an integer >= 1"),
    ("[[command]]\nname = 'x'\nargv = ['true']\noutputs = ['o']\n[[compare]]\nname = 'c'\n"
     "inputs = ['x']\n[compare.options]\nconfidence = 1.5\n",
     r"\[compare.options\] c: confidence = 1.5: expected a number in \(0, 1\)"),
    ("[[command]]\nname = 'x'\nargv = ['true']\noutputs = ['o']\n[[compare]]\nname = 'c'\n"
     "inputs = ['x']\n[compare.options]\nabs_x_range_m = [0.03, 0.02]\n",
     r"abs_x_range_m = \[0.03, 0.02\]: expected \[low, high\] with low <= high"),
    ("[[command]]\nname = 'x'\nargv = ['true']\noutputs = ['o']\n[[compare]]\nname = 'c'\n"
     "inputs = ['x']\n[compare.options]\nn_resamples = 5\n",
     r"n_resamples = 5: expected an integer >= 100"),
    ("[[command]]\nname = 'x'\nargv = ['true']\noutputs = ['o']\n[[compare]]\nname = 'c'\n"
     "inputs = ['x']\n[compare.options]\nsmoothing = 0.1\n", r"unknown key 'smoothing'"),
    ("[[compare]]\nname = 'c'\ninputs = ['nothing*.h5']\n", "matches no file"),
    ("[[command]]\nname = 'x'\nargv = ['true']\noutputs = ['o']\nspeed = 1\n", "unknown key"),
    ("[batch]\nworkers = 0\n[[command]]\nname = 'x'\nargv = ['true']\noutputs = ['o']\n",
     "workers"),
    ("title = 'no jobs'\n", "unknown key"),
])
def test_bad_batch_files(tmp_path, text, match):
    (tmp_path / "b.toml").write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_batch(tmp_path / "b.toml", tmp_path / "out")


def test_sim_resume_only_for_the_same_specification(tmp_path):
    (tmp_path / "scene.toml").write_text(toml_dumps({"tumbler": {"rpm": 15.0}}))
    (tmp_path / "b.toml").write_text("[[sim]]\nname = 's'\nscene = 'scene.toml'\n")
    job = load_batch(tmp_path / "b.toml", tmp_path / "out").jobs[0]
    partial = tmp_path / "run.partial.h5"
    assert not sim_can_resume(job, partial)
    (tmp_path / "run.partial.h5.checkpoint").write_bytes(b"")
    (tmp_path / "run.partial.h5.spec").write_text("another spec")
    assert not sim_can_resume(job, partial)
    (tmp_path / "run.partial.h5.spec").write_text(job.spec_hash())
    assert sim_can_resume(job, partial)
    assert job_argv(job, partial, resume=True)[-1] == "--resume"


@pytest.mark.slow
def test_real_sim_job_then_report(tmp_path):
    """A tiny scene through `tumbler sim` (the sim package's command line) and a report."""
    example = subprocess.run([PY, "-m", "tumblerlab.app.cli", "sim", "--example"],
                             capture_output=True, text=True)
    if example.returncode != 0:
        pytest.fail(f"tumbler sim --example failed: {example.stderr.strip()[-300:]}")
    scene = tomllib.loads(example.stdout)
    scene["tumbler"].update(radius_m=0.03, fill_fraction=0.1)
    scene["bed"]["diameter_m"] = 0.006
    scene["tracer"][0]["diameter_m"] = 0.006
    scene["settle"]["max_duration_s"] = 0.05
    (tmp_path / "scene.toml").write_text(toml_dumps(scene))
    (tmp_path / "b.toml").write_text(textwrap.dedent("""
        [[sim]]
        name = "tiny"
        scene = "scene.toml"
        duration_s = 0.03
        threads = 1
        [sim.vary]
        "tumbler.rpm" = [15.0]

        [[compare]]
        name = "tiny-report"
        inputs = ["tiny"]
        [compare.options]
        n_resamples = 100
        """))
    out = tmp_path / "out"
    summary = run_jobs(load_batch(tmp_path / "b.toml", out), workers=1, progress=False)
    assert statuses(summary) == {"tiny/15.0": "done", "tiny-report": "done"}, \
        summary["reason"].tolist()
    assert (out / "sim" / "tiny" / "15.0.h5").exists()
    circ = pd.read_csv(out / "compare" / "tiny-report" / "tracks.csv")
    assert circ["samples"].iat[0] >= 3                  # 0.03 s at 100 Hz


def test_variant_scene_keeps_a_nasty_title_and_track_options_become_flags(tmp_path):
    """Every file the batch writes parses back; [track.options] are TrackOptions' flags."""
    from sim.scene import load_scene

    title = 'walls "A" \\ B\nsecond line é 漢'
    (tmp_path / "scene.toml").write_text(toml_dumps({"title": title, "tumbler": {"rpm": 15.0}}),
                                         encoding="utf-8")
    (tmp_path / "s.tif").write_bytes(b"")
    (tmp_path / "g.toml").write_text("")
    (tmp_path / "b.toml").write_text(textwrap.dedent("""
        [[sim]]
        name = "std"
        scene = "scene.toml"
        [sim.vary]
        title = ['a "quoted" title', "plain"]

        [[track]]
        name = "x"
        stacks = "s.tif"
        geometry = "g.toml"
        [track.options]
        min_snr = 6
        solid_body = false
        polarity = "inverted"
        """), encoding="utf-8")
    spec = load_batch(tmp_path / "b.toml", tmp_path / "out")
    sims = [j for j in spec.jobs if j.kind == "sim"]
    titles = {load_scene(j.params["scene"]).title for j in sims}
    assert titles == {'a "quoted" title', "plain"}
    (tmp_path / "b.toml").write_text("[[sim]]\nname = 'std'\nscene = 'scene.toml'\n")
    base = load_batch(tmp_path / "b.toml", tmp_path / "out2").jobs[0]
    assert load_scene(base.params["scene"]).title == title
    track = next(j for j in spec.jobs if j.kind == "track")
    argv = job_argv(track, "t.h5")
    assert argv[argv.index("-o") + 2:] == ["--min-snr", "6.0", "--no-solid-body",
                                           "--polarity", "inverted"]
    from tumblerlab.app.cli import build_parser
    from tumblerlab.app.cli.options import option_values
    from tumblerlab.app.pipelines.options import TRACK, track_options

    args = build_parser().parse_args(argv[3:])
    assert track_options(option_values(args, TRACK)) == track_options(track.params["options"])
    assert track_options(track.params["options"]).polarity == -1
