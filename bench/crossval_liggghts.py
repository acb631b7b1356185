"""Cross-validate tumblerlab against LIGGGHTS on the same tumbler scene.

    python bench/crossval_liggghts.py -o bench/out/crossval [--wall smooth rough]
        [--bed-diameter-m 0.004] [--radius-m 0.07] [--settle-s 0.5] [--duration-s 4.0]
        [--np 2] [--threads 2] [--import-partial] [--yardstick WALL=RUN.h5 ...]
    python bench/crossval_liggghts.py --no-liggghts -o bench/out/crossval_v2 --threads 1
        [--wall smooth rough] [--reference docs/figures/peers/crossval_reference.json]
        [--analyse-only]

For each wall, one scene (the paper's law, 14 cm sphere, 30 % fill, 15 rpm; a rough wall of
particles of the bed's size) is written once; tumblerlab runs it (``sim.tumbler.run_scene``)
and LIGGGHTS runs the deck that ``sim.peers.export`` writes for it, from the *same* random
initial bed, settling for the same time (tumblerlab's early settling stop is switched off)
and rotating for the same simulated time. Every bed particle is tracked at 20 Hz by both
(LIGGGHTS: the deck's ``tracks.dump``); LIGGGHTS' dump is imported with ``sim.peers.dump``
into a track file. Both are then analysed by the same code
(:mod:`tumblerlab.app.pipelines.crossval`):

- free-surface angle (plane fit of the top particles, ``sim.observables.surface_angle_fit``)
  over the second half of the rotation, mean and standard error;
- flowing-layer thickness at the equator: in the slab |x| < d, |y| < 2 d, the depth below
  the highest particle of the deepest particle moving faster than 0.3 omega R relative to
  the solid body;
- mean circulation period, drift and displacement of the complete circulations
  (``compare.load_circulations``), with the difference tumblerlab - LIGGGHTS, its 95 %
  bootstrap interval and a Welch test (``compare.two_sample``);
- each engine's wall time, from its own record (tumblerlab's output, LIGGGHTS' log).

Each difference is judged against the issue's tolerance (1 degree for the angle, 3 % for
the rest; for drift and displacement, whose means are near zero, 3 % of the
per-circulation standard deviation): "agrees" when within it, "within statistics" when
larger but inside the 95 % interval of the difference, "differs" otherwise. Standard
errors of the angle and layer come from 0.25 s block means (consecutive snapshots are
correlated); the bootstrap treats circulations as independent (neighbouring beads'
circulations are not), so its intervals are somewhat optimistic. ``--yardstick`` names a
second tumblerlab run of a wall's scene from another seed: the same statistics between the
two initial beds, over the same window, show how far two realisations of one engine differ
(the engines start from one bed but diverge within the first avalanche).

It prints a Markdown table and writes it with the raw numbers to OUT/crossval.md,
OUT/crossval.json and the angle against time to OUT/crossval_angle.png (``crossval_<wall>``
when one wall is given, so that two walls can run side by side and be tabled together by a
last call naming both). A finished run's outputs are reused (delete OUT/<wall>/ to rerun);
an interrupted tumblerlab run resumes from its checkpoint, an interrupted LIGGGHTS run goes
on from its newer restart file (``in.continue``, part 2, 3, ...: its own log and dumps, joined
on import), so a comparison longer than one sitting is run by repeating the command.

``--no-liggghts`` runs (or resumes) tumblerlab's half only, after a change to tumblerlab's
physics, and sets it beside the committed numbers of both engines (``--reference``: the
JSON that ``pipelines.crossval.reference_from_table`` extracted from the committed table,
with its provenance): tumblerlab before, after, their difference and after minus LIGGGHTS,
each with its 95 % interval and verdict, over the longest committed window the new run
reached (OUT/before_after.md and .json; ``before_after_<wall>`` for one wall).
``--analyse-only`` reads what the runs hold without running on (a run stopped by SIGINT or
SIGTERM writes its checkpoint; the same command without it resumes).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def parse_yardsticks(items, walls, ap) -> dict:
    """``WALL=RUN.h5`` items as ``{wall: Path}``; a malformed item is a usage error."""
    out = {}
    for item in items:
        wall, sep, path = item.partition("=")
        if not sep or wall not in walls or not path:
            ap.error(f"--yardstick {item!r}: expected WALL=RUN.h5 with WALL one of "
                     f"{', '.join(walls)}")
        if not Path(path).is_file():
            ap.error(f"--yardstick {item!r}: {path} is not a file")
        out[wall] = Path(path)
    return out


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--out", default="bench/out/crossval")
    ap.add_argument("--wall", nargs="+", default=["smooth", "rough"])
    ap.add_argument("--bed-diameter-m", type=float, default=0.004)
    ap.add_argument("--radius-m", type=float, default=0.07,
                    help="tumbler radius [m] (0.07: the standard scene; smaller for a pilot)")
    ap.add_argument("--settle-s", type=float, default=0.5)
    ap.add_argument("--duration-s", type=float, default=4.0)
    ap.add_argument("--np", type=int, default=2, dest="n_proc")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--import-partial", action="store_true",
                    help="a LIGGGHTS run was stopped early: import its dump so far and "
                         "compare both engines over the time both reached")
    ap.add_argument("--yardstick", nargs="+", default=[], metavar="WALL=RUN.h5",
                    help="a second tumblerlab run of the wall's scene from another initial "
                         "bed (another seed): the same statistics between the two beds "
                         "measure how far two realisations differ over the same window")
    ap.add_argument("--no-liggghts", action="store_true",
                    help="tumblerlab's half only, compared with the committed numbers of "
                         "both engines (--reference)")
    ap.add_argument("--reference", default=str(ROOT / "docs/figures/peers/crossval_reference.json"),
                    help="committed statistics of both engines (with --no-liggghts)")
    ap.add_argument("--analyse-only", action="store_true",
                    help="with --no-liggghts: analyse what the runs hold, do not run on")
    return ap


def main_no_liggghts(args) -> int:
    """tumblerlab's half of each wall against the committed numbers (--no-liggghts)."""
    import json

    from tumblerlab.app.pipelines.crossval import compare_wall_to_reference, write_before_after
    from tumblerlab.errors import TumblerError

    try:
        reference = json.loads(Path(args.reference).read_text())
    except (OSError, ValueError) as exc:
        print(f"error: --reference {args.reference}: {exc}", file=sys.stderr)
        return 2
    out_root = Path(args.out)
    try:
        results = {wall: compare_wall_to_reference(
            wall, out_root / wall, reference, bed_diameter_m=args.bed_diameter_m,
            radius_m=args.radius_m, settle_s=args.settle_s, duration_s=args.duration_s,
            threads=args.threads, run=not args.analyse_only) for wall in args.wall}
    except TumblerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    name = "before_after" if len(args.wall) > 1 else f"before_after_{args.wall[0]}"
    print(write_before_after(results, out_root, name))
    return 0


def main(argv=None) -> int:
    ap = parser()
    args = ap.parse_args(argv)
    yardsticks = parse_yardsticks(args.yardstick, args.wall, ap)
    if args.no_liggghts:
        return main_no_liggghts(args)
    if shutil.which("liggghts") is None:
        raise SystemExit("crossval: LIGGGHTS is not installed (apt-get install liggghts)")
    from tumblerlab.app.pipelines.crossval import compare_wall, write_results
    from tumblerlab.errors import TumblerError

    out_root = Path(args.out)
    try:
        results = {wall: compare_wall(wall, out_root / wall, bed_diameter_m=args.bed_diameter_m,
                                      radius_m=args.radius_m, settle_s=args.settle_s,
                                      duration_s=args.duration_s, n_proc=args.n_proc,
                                      threads=args.threads, import_partial=args.import_partial,
                                      yardstick_run=yardsticks.get(wall))
                   for wall in args.wall}
    except TumblerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    name = "crossval" if len(args.wall) > 1 else f"crossval_{args.wall[0]}"
    print(write_results(results, out_root, name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
