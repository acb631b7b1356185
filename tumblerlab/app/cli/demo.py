"""``tumbler demo [-o OUT]``: track the samples, simulate, compare, report."""

from __future__ import annotations

from .options import add_output, add_progress, add_run_options, run_values


def register(sub):
    p = sub.add_parser("demo", help="run the whole validation on the bundled samples",
                       description="Track the two sample X-ray recordings (smooth and rough "
                                   "wall), run the two matching (scaled-down) simulations, "
                                   "split every path into circulations and write the "
                                   "comparison report; print its path and headline numbers.")
    add_output(p, "folder", "output folder (default demo-out)", metavar="OUT", required=False,
               default="demo-out")
    p.add_argument("--samples", metavar="DIR",
                   help="sample folder (default ./data_samples, or the source tree's)")
    add_run_options(p, duration="simulated rotation time of each simulation [s] (default: "
                                "the scene's)",
                    threads="engine threads (default: all cores)")
    add_progress(p)
    p.set_defaults(func=run)


def run(args):
    from tumblerlab.app.pipelines.demo import DemoSettings, find_samples, run_demo

    given = run_values(args)
    settings = DemoSettings(samples_dir=find_samples(args.samples),
                            sim_duration_s=given.get("duration_s"), threads=given.get("threads"),
                            progress=not args.no_progress)
    result = run_demo(args.output, settings)
    print()
    for line in result.summary_lines():
        print(line)
    return 0
