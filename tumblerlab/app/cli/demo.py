"""``tumbler demo [-o OUT]``: track the samples, simulate, compare, report."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("demo", help="run the whole validation on the bundled samples",
                       description="Track the two sample X-ray recordings (smooth and rough "
                                   "wall), run the two matching (scaled-down) simulations, "
                                   "split every path into circulations and write the "
                                   "comparison report; print its path and headline numbers.")
    p.add_argument("-o", "--output", default="demo-out", metavar="OUT",
                   help="output folder (default demo-out)")
    p.add_argument("--samples", metavar="DIR",
                   help="sample folder (default ./data_samples, or the source tree's)")
    p.add_argument("--sim-duration-s", type=float,
                   help="simulated rotation time of each simulation [s] (default: the scene's)")
    p.add_argument("--threads", type=int, help="engine threads (default: all cores)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.set_defaults(func=run)


def run(args):
    from tumblerlab.errors import TumblerError
    from tumblerlab.app.pipelines.demo import DemoSettings, find_samples, run_demo

    if args.sim_duration_s is not None and not args.sim_duration_s > 0:
        raise TumblerError(f"--sim-duration-s must be > 0; got {args.sim_duration_s}")
    settings = DemoSettings(samples_dir=find_samples(args.samples),
                            sim_duration_s=args.sim_duration_s, threads=args.threads,
                            progress=not args.no_progress)
    result = run_demo(args.output, settings)
    print()
    for line in result.summary_lines():
        print(line)
    return 0
