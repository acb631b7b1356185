"""Reproduce the smooth-versus-rough findings of d'Ortona et al. (2015) with sim and compare.

The study runs one DEM case per wall (smooth, and rough walls of two bead sizes) through
:func:`sim.tumbler.run_scene`, one case at a time, and analyses the runs with the
validation pipeline (:mod:`tumblerlab.app.pipelines.validation`) over ``compare``'s
analyses (circulations, near-wall statistics, surface and layer, slip, separation power,
tracer depths, mean trajectories). This script holds the scales and the command line.

::

    python bench/validate_paper.py --scale pilot -o OUT       # about 40 min on one core
    python bench/validate_paper.py --scale full -o OUT --threads 16   # days of CPU (2 mm)
    python bench/validate_paper.py --scale smoke -o OUT       # seconds: the plumbing

Resumable: a case whose output is finished is not run again; an interrupted case (Ctrl-C,
SIGTERM, a crash) resumes from its checkpoint (``OUT/<case>.h5.checkpoint``). The wall
time of every session of every case is appended to ``OUT/manifest.json``. ``--analyse``
only re-analyses what is there. Scenes: ``bench/validation_scenes/<scale>_<case>.toml``;
the 2 mm scales (``full``, ``full22``: the paper's case, seeds 21 and 22; ``exp2mm``: the
experiment's conditions) use the scenes of ``bench/paper_runs/``.

Outputs (``OUT/``): ``<case>.h5`` (runs), ``manifest.json`` (run times, scenes, status),
``tables/*.csv`` and ``summary.md`` (the tables of docs/validation.md), ``figures/*.png``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENES = HERE / "validation_scenes"
#: The 2 mm scenes of issue 21 (the paper's scale): one set, used by the full scales.
PAPER_RUNS = HERE / "paper_runs"

#: Cases per scale: (case name, scene file in SCENES, or in PAPER_RUNS for the 2 mm
#: scales). The first case is the smooth reference. The 2 mm scales run for days: run them
#: over sessions with ``tumbler sim --continue-from`` (docs/validation.md, section 13).
SCALES = {
    "smoke": (("smooth", "smoke_smooth.toml"), ("rough6", "smoke_rough6.toml")),
    "pilot": (("smooth", "pilot_smooth.toml"), ("rough6", "pilot_rough6.toml"),
              ("rough4", "pilot_rough4.toml")),
    "mid": (("smooth", "mid_smooth.toml"), ("rough2", "mid_rough2.toml"),
            ("rough4", "mid_rough4.toml")),
    "exp": (("smooth", "exp_smooth.toml"), ("rough4", "exp_rough4.toml")),
    "full": (("smooth", "paper_smooth_seed21.toml"), ("rough2", "paper_rough2_seed21.toml")),
    "full22": (("smooth", "paper_smooth_seed22.toml"), ("rough2", "paper_rough2_seed22.toml")),
    "exp2mm": (("smooth", "exp2mm_smooth.toml"), ("rough2", "exp2mm_rough2.toml")),
}
#: Scales whose scenes are in PAPER_RUNS.
PAPER_SCALES = ("full", "full22", "exp2mm")

#: Rotation time [s] discarded before circulations count, per scale, for every case (the
#: run's own ``steady_time_s`` is reported, not used: with 965 beads it fires at random).
#: The pilot's surface angle reaches its plateau within 0.5-1 s (0.5 s window means of the
#: diagnostics), but its kinetic energy fluctuates by +-15 % between windows (965 beads).
SPIN_UP_S = {"smoke": 0.5, "pilot": 1.0, "mid": 1.5, "exp": 2.0, "full": 3.0, "full22": 3.0,
             "exp2mm": 2.0}

#: Near-wall selection per scale, where it differs from the paper's (|x| in 2.5-3.5 cm,
#: within 1.5 bed diameters of the wall): the smoke scene's 3 cm sphere has no |x| = 3 cm.
SELECTIONS = {"smoke": {"abs_x_range_m": (0.0, 0.02), "wall_layers": 3.0}}


def scale_cases(scale: str) -> list:
    """``[(case name, scene path), ...]`` of a scale, the smooth reference first."""
    folder = PAPER_RUNS if scale in PAPER_SCALES else SCENES
    return [(name, folder / f) for name, f in SCALES[scale]]


def settings_for(scale: str, args):
    """The analysis settings of a scale and the command line's overrides."""
    from compare.meanpaths import MEAN_FIELD
    from tumblerlab.app.pipelines.validation import ValidationSettings

    cell = args.mean_field_cell_d
    return ValidationSettings(
        spin_up_s=SPIN_UP_S.get(scale, 1.0) if args.spin_up_s is None else args.spin_up_s,
        window_end_s=args.window_end_s,
        mean_field=dict(MEAN_FIELD, cell_diameters=cell,
                        min_count=round(MEAN_FIELD["min_count"] * cell ** 3)),
        **SELECTIONS.get(scale, {}))


def _runs_argument(ap, items):
    """``NAME=RUN.h5`` items as ``{name: path}``; a malformed item is a usage error."""
    bad = [r for r in items if "=" not in r]
    if bad:
        ap.error(f"--runs expects NAME=RUN.h5, got {bad[0]!r}")
    runs = dict(r.split("=", 1) for r in items)
    missing = [p for p in runs.values() if not Path(p).exists()]
    if missing:
        ap.error(f"--runs: {missing[0]}: no such file")
    return {n: Path(p) for n, p in runs.items()}


def _angles_only(runs: dict, settings, out: Path) -> int:
    from compare.validation_summary import markdown
    from tumblerlab.app.pipelines.validation import angle_table

    spin_up = settings.spin_up_s
    angles, diffs = angle_table(runs, spin_up, settings.window_end_s)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    angles.to_csv(out / "tables" / "angles.csv", index=False)
    diffs.to_csv(out / "tables" / "angle_differences.csv", index=False)
    text = "\n".join([f"# Dynamic angle of repose (spin-up {spin_up:g} s discarded)", "",
                      markdown(angles, 4), "", "## Each run minus the first [deg]", "",
                      markdown(diffs[["a", "b", "measure", "n_a", "n_b", "difference",
                                      "ci_low", "ci_high", "welch_p"]], 3), ""])
    (out / "angles.md").write_text(text)
    print(text, flush=True)
    return 0


def _analyse(args, runs, settings):
    from tumblerlab.app.pipelines import validation as vp

    record = None
    if runs is None:
        runs = vp.finished_runs(args.out, [n for n, _ in SCALES[args.scale]])
        record = {n: e.get("wall_s_total")
                  for n, e in vp.load_manifest(args.out)["cases"].items()}
    t0 = time.perf_counter()
    vp.analyse(args.out, runs, settings, wall_s_record=record, figures=not args.no_figures,
               progress=not args.no_progress)
    print(f"analysis: {time.perf_counter() - t0:.1f} s; tables in {args.out / 'tables'}, "
          f"summary {args.out / 'summary.md'}", flush=True)


def parser() -> argparse.ArgumentParser:
    from compare.meanpaths import MEAN_FIELD

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", choices=sorted(SCALES), default="pilot")
    ap.add_argument("--smoke", action="store_const", const="smoke", dest="scale",
                    help="same as --scale smoke: a tiny scene, seconds")
    ap.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    ap.add_argument("--threads", type=int, default=1, help="engine threads per case (1)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated rotation time per case [s] (default: the scene's)")
    ap.add_argument("--cases", nargs="*", default=None, help="case names to run")
    ap.add_argument("--analyse", action="store_true", help="only analyse what is there")
    ap.add_argument("--run-only", action="store_true", help="run the cases, do not analyse")
    ap.add_argument("--runs", nargs="+", metavar="NAME=RUN.h5", default=None,
                    help="analyse these finished runs (smooth first) instead of running "
                         "the scale's cases")
    ap.add_argument("--spin-up-s", type=float, default=None,
                    help="rotation time discarded before circulations count [s] "
                         "(default: the scale's)")
    ap.add_argument("--window-end-s", type=float, default=math.inf,
                    help="rotation time after which nothing counts [s] (default: the end "
                         "of each run); compares runs of different lengths over one window")
    ap.add_argument("--mean-field-cell-d", type=float, default=MEAN_FIELD["cell_diameters"],
                    help="cell edge of the mean velocity field, in bed diameters (%(default)s)")
    ap.add_argument("--angles-only", action="store_true",
                    help="with --runs: only the dynamic angle of repose of each run and its "
                         "difference to the first (e.g. one wall at two time steps)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv=None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    from tumblerlab.app.pipelines.validation import CaseInterrupted, run_cases
    from tumblerlab.errors import TumblerError

    runs = _runs_argument(ap, args.runs) if args.runs else None
    if args.angles_only and runs is None:
        ap.error("--angles-only needs --runs")
    try:
        settings = settings_for(args.scale, args)
        if args.angles_only:
            return _angles_only(runs, settings, args.out)
        if not args.analyse and runs is None:
            run_cases(scale_cases(args.scale), args.out, scale=args.scale,
                      threads=args.threads, duration_s=args.duration,
                      progress=not args.no_progress, only=args.cases, scene_root=HERE.parent)
            if args.run_only:
                return 0
        _analyse(args, runs, settings)
    except CaseInterrupted as exc:
        print(exc, flush=True)
        return 130
    except TumblerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
