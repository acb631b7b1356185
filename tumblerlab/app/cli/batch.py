"""``tumbler batch BATCH.toml -o OUT/``: many track, sim and compare jobs, local or on Dask."""

from __future__ import annotations

from pathlib import Path

from .options import add_output, add_progress


def register(sub):
    p = sub.add_parser("batch", help="run many track, sim and compare jobs from one TOML "
                                     "file, in parallel or on a Dask cluster")
    p.add_argument("batch_file", help="batch file (.toml)")
    add_output(p, "folder", "output folder", metavar="OUT")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel local jobs (default: the batch file's, else the cores)")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address (tcp://host:8786); default local processes")
    p.add_argument("--force", action="store_true", help="rerun jobs even if up to date")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and exit")
    add_progress(p)
    p.set_defaults(func=run_batch)


def run_batch(args):
    from tumblerlab.app.pipelines.batch import load_batch, run_jobs

    spec = load_batch(args.batch_file, args.output)
    if args.dry_run:
        for job in spec.jobs:
            print(f"{job.name}\t{job.kind}\t{', '.join(str(o) for o in job.outputs)}")
        return 0
    if args.workers is not None and args.workers < 1:
        from tumblerlab.errors import TumblerError

        raise TumblerError(f"--workers {args.workers}: expected a positive integer")
    summary = run_jobs(spec, workers=args.workers, scheduler=args.scheduler, force=args.force,
                       progress=not args.no_progress)
    failed = summary[summary["status"] == "failed"]
    print(f"{Path(args.output) / 'summary.html'}: {len(summary)} job(s), "
          + ", ".join(f"{v} {k}" for k, v in summary["status"].value_counts().items()))
    for row in failed.itertuples():
        print(f"  failed {row.name}: {row.reason}")
    return 1 if len(failed) else 0
