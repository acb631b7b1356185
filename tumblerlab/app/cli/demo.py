"""``tumbler demo [-o OUT]``: track the samples, simulate, compare, report."""

from __future__ import annotations

from .options import add_output, add_progress, add_run_options, run_values


def register(sub):
    p = sub.add_parser("demo", help="run the whole validation on the bundled samples",
                       description="Track the sample X-ray recordings (three tracer runs "
                                   "against the smooth wall, one against the rough wall), "
                                   "run the two matching (scaled-down) simulations, split "
                                   "every path into circulations (a wall's recordings pooled "
                                   "into one case) and write the comparison report; print "
                                   "its path, headline numbers, each verdict against what "
                                   "the truth behind the samples says it should be "
                                   "(data_samples/expected_verdicts.csv) and each job's and "
                                   "stage's time.")
    add_output(p, "folder", "output folder (default demo-out)", metavar="OUT", required=False,
               default="demo-out")
    p.add_argument("--samples", metavar="DIR",
                   help="sample folder (default ./data_samples, or the source tree's)")
    add_run_options(p, duration="simulated rotation time of each simulation [s] (default: "
                                "the scene's)",
                    threads="engine threads of each simulation (default: 1 with --jobs 2 "
                            "or more, else all cores)")
    p.add_argument("--jobs", type=int, metavar="N",
                   help="processes for the queue of jobs: each recording and each simulation "
                        "is one job, the longer simulation first (default 2, or 1 on a "
                        "one-core machine); each job's wall and CPU time is printed")
    add_progress(p)
    p.set_defaults(func=run)


def run(args):
    from tumblerlab.app.pipelines.demo import DemoSettings, find_samples, run_demo
    from tumblerlab.errors import TumblerError

    given = run_values(args)
    if args.jobs is not None and args.jobs < 1:
        raise TumblerError(f"--jobs {args.jobs}: expected a positive integer")
    settings = DemoSettings(samples_dir=find_samples(args.samples),
                            sim_duration_s=given.get("duration_s"), threads=given.get("threads"),
                            progress=not args.no_progress, jobs=args.jobs)
    result = run_demo(args.output, settings)
    print()
    for line in result.summary_lines():
        print(line)
    return 0
