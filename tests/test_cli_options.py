"""One CLI: shared flags, options from the option dataclasses, -o into a missing folder."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from tumblerlab.app.cli import build_parser, main
from tumblerlab.app.cli.options import option_values
from tumblerlab.app.pipelines import options as opts


def _subparsers(parser):
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action.choices


def _commands():
    """``{"sim": parser, "study sim": parser, ...}`` for every runnable subcommand."""
    out = {}
    for name, p in _subparsers(build_parser()).items():
        subs = [a for a in p._actions if a.__class__.__name__ == "_SubParsersAction"]
        if subs:
            out.update({f"{name} {n}": q for n, q in subs[0].choices.items()})
        else:
            out[name] = p
    return out


def _flags(p):
    return {s for a in p._actions for s in a.option_strings}


LONG_RUNNING = ["track", "sim", "circulations", "compare", "batch", "demo", "study sim",
                "import"]
COMPUTES = ["track", "sim", "demo", "study sim", "study tracking"]
SIMULATES = ["sim", "demo", "study sim"]


def test_one_vocabulary_of_flags():
    commands = _commands()
    assert {"study sim", "study tracking"} <= set(commands) and "study" not in commands
    for name in LONG_RUNNING:
        assert "--no-progress" in _flags(commands[name]), name
    for name in COMPUTES:
        assert "--threads" in _flags(commands[name]), name
    for name in SIMULATES:
        assert "--duration" in _flags(commands[name]), name
    for name, p in commands.items():
        flags = _flags(p)
        assert not flags & {"--quiet", "--sim-duration-s", "--tracking"}, name
        if "-o" in flags:
            action = next(a for a in p._actions if "-o" in a.option_strings)
            assert "missing folders are created" in action.help, name


@pytest.mark.parametrize("option_set", [opts.CIRCULATION, opts.REPORT, opts.TRACK])
def test_option_sets_are_the_dataclass_fields_with_their_defaults(option_set):
    cls = option_set.dataclass()
    fields = {f.name: f for f in dataclasses.fields(cls)}
    instance = cls()
    for o in option_set.options:
        target = o.field or o.key
        assert target in fields, f"{o.key} is not a field of {cls.__name__}"
        if not o.field:       # experiment_smoothing_s defaults to smoothing_s
            assert o.value(o.default) == getattr(instance, o.key), o.key
    # the defaults build the dataclass's own defaults
    assert option_set is opts.CIRCULATION or \
        option_set.dataclass()(**option_set.kwargs({})) == instance


def test_cli_and_batch_build_the_same_options():
    argv = ["compare", "a.h5", "-o", "rep", "--smoothing-s", "0.1", "--resamples", "300",
            "--abs-x-range-m", "0.025", "0.035", "--experiment-smoothing-s", "0.15",
            "--title", 'a "quoted" title']
    args = build_parser().parse_args(argv)
    given = {**option_values(args, opts.CIRCULATION), **option_values(args, opts.REPORT)}
    batch = {**opts.CIRCULATION.check({"smoothing_s": 0.1, "experiment_smoothing_s": 0.15},
                                      "b.toml: [compare.options] c:"),
             **opts.REPORT.check({"n_resamples": 300, "abs_x_range_m": [0.025, 0.035],
                                  "title": 'a "quoted" title'},
                                 "b.toml: [compare.options] c:")}
    assert given == batch
    c, e = opts.circulation_options(given)
    assert c.smoothing_s == 0.1 and e.smoothing_s == 0.15
    r = opts.report_options(given)
    assert r.n_resamples == 300 and r.abs_x_range_m == (0.025, 0.035) and r.seed == 0


@pytest.mark.parametrize("argv, words", [
    (["compare", "x.h5", "-o", "{tmp}/r", "--confidence", "1.5"],
     "--confidence 1.5: expected a number in (0, 1)"),
    (["compare", "x.h5", "-o", "{tmp}/r", "--resamples", "50"],
     "--resamples 50: expected an integer >= 100"),
    (["circulations", "x.h5", "-o", "{tmp}/c.csv", "--smoothing-s", "-1"],
     "--smoothing-s -1.0: expected a number >= 0 s"),
    (["compare", "x.h5", "-o", "{tmp}/r", "--depth-range-m", "0.02", "0.01"],
     "--depth-range-m 0.02 0.01: expected [low, high] with low <= high"),
])
def test_option_mistakes_are_one_line(tmp_path, capsys, argv, words):
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err


@pytest.mark.parametrize("argv, words", [
    (["sim", "s.toml", "--duration", "-1"], "expected a number > 0 s"),
    (["sim", "s.toml", "--threads", "0"], "expected an integer >= 1"),
    (["demo", "--duration", "0"], "expected a number > 0 s"),
])
def test_run_options_are_checked_when_read(argv, words, capsys):
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(argv)
    assert info.value.code == 2 and words in capsys.readouterr().err


def test_output_into_a_missing_folder_is_created(tmp_path, capsys):
    from compare.kinematic import kinematic_metadata, kinematic_track

    kinematic_track(4, drift_m=0.001, meta=kinematic_metadata()).write(tmp_path / "t.h5")
    out = tmp_path / "new" / "sub" / "circ.csv"
    assert main(["circulations", str(tmp_path / "t.h5"), "-o", str(out), "--no-progress"]) == 0
    assert out.exists() and str(out) in capsys.readouterr().out
    for argv, made in [(["compare", "x.h5", "-o", "{t}/rep/a"], "rep/a"),
                       (["batch", "b.toml", "-o", "{t}/batch/out"], "batch/out"),
                       (["track", "s.tif", "--geometry", "g.toml", "-o", "{t}/tr/t.h5",
                         "--qa", "{t}/qa/x"], "qa/x"),
                       (["import", "d.dump", "--metadata", "c.toml", "-o", "{t}/imp/t.h5"],
                        "imp"),
                       (["sim", "s.toml", "--to-liggghts", "{t}/deck/d"], "deck/d"),
                       (["study", "tracking", "g.toml", "-o", "{t}/st"], "st")]:
        build_parser().parse_args([a.replace("{t}", str(tmp_path)) for a in argv])
        assert (tmp_path / made).is_dir(), argv
    (tmp_path / "afile").write_text("")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["compare", "x.h5", "-o", str(tmp_path / "afile")])
    assert "is a file; expected a folder" in capsys.readouterr().err


def test_help_stays_fast():
    code = ("import sys; from tumblerlab.app.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('numba', 'pandas', 'matplotlib', 'compare.circulations',"
            " 'tracking.pipeline') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_threads_beyond_the_machine_is_one_line(tmp_path, capsys):
    import numba

    from tumblerlab.errors import TumblerError
    from tumblerlab.app.cli.options import use_threads

    most = numba.config.NUMBA_NUM_THREADS
    with pytest.raises(TumblerError, match=rf"--threads {most + 1}: expected an integer in "
                                           rf"\[1, {most}\]"):
        use_threads(most + 1)
    before = numba.get_num_threads()
    use_threads(1)
    assert numba.get_num_threads() == 1
    numba.set_num_threads(before)
