"""``tumbler batch``: many track, sim, compare (and command) jobs from one TOML file.

Batch file
----------
::

    [batch]
    workers = 2                     # parallel local jobs (default: the cores)
    scheduler = ""                  # Dask scheduler address: run there instead

    [[track]]                       # one job per stack matched by the globs
    name = "xray"
    stacks = ["data/smooth/*.tif"]  # relative to the batch file
    geometry = "geometry.toml"
    args = ["--flat", "flat.tif"]   # extra arguments of `tumbler track` (run in this
                                    # file's folder, so relative paths work)
    [track.options]                 # tracking.TrackOptions, as `tumbler track --help`
    min_snr = 6.0
    polarity = "normal"

    [[sim]]                         # one job per variant: the product of `vary`
    name = "std"
    scene = "scene.toml"
    duration_s = 10.0               # optional: `tumbler sim --duration`
    threads = 1                     # optional: `tumbler sim --threads`
    [sim.vary]                      # dotted scene keys; a table value sets several keys
    wall = [{kind = "smooth", particle_diameter_m = 0.0},
            {kind = "rough", particle_diameter_m = 0.002}]
    "tumbler.fill_fraction" = [0.2, 0.3]

    [[compare]]                     # a report over job outputs and/or track files
    name = "walls"
    inputs = ["std", "xray", "extra/*.h5"]   # job names, or globs relative to the batch file
    [compare.options]               # compare.CirculationOptions and ReportOptions, keyed
                                    # by field name (`tumbler compare --help`)
    abs_x_range_m = [0.025, 0.035]
    smoothing_s = 0.0
    experiment_smoothing_s = 0.15

    [[command]]                     # any other program, e.g. `tumbler import`
    name = "convert"
    argv = ["tumbler", "import", "dump.liggghts", "-o", "{output}"]
    outputs = ["imported/run.h5"]   # relative to the output directory; {output} is the first
    inputs = ["dump.liggghts"]      # relative to the batch file

Outputs go under ``OUT/``: ``track/<name>/<stack>.h5``, ``sim/<name>/<variant>.h5`` (with
the variant's scene ``<variant>.toml``), ``compare/<name>/`` (a report), and the commands'
declared paths. Track and sim jobs call the other packages only through their command
line, ``python -m tumblerlab.app.cli track|sim ...``.

Every key is declared (:mod:`tumblerlab.config`); the option tables and the sim jobs'
``duration_s`` and ``threads`` are the option sets of
:mod:`tumblerlab.app.pipelines.options`, the same mapping that builds the command-line
flags, so a batch file and a command line accept the same values. A wrong key or value
is one line naming the file, the table, the key, the value and what was expected.

Execution
---------
An interrupted sim job resumes from its checkpoint (``tumbler sim --resume``) when the
checkpoint belongs to the same specification.

Jobs run in parallel on local processes or, given a scheduler address, on a Dask
distributed cluster; a job starts once the jobs it reads from have finished. Each job
writes its outputs under a temporary name and renames them when it succeeds, then
records a stamp ``OUT/.batch/<job>.json`` (its specification hash, status, reason and
run time). A job is *up to date*, and skipped, when its stamp says done for the same
specification, its outputs exist and none is older than an input; so a batch resumes
after an interruption where it stopped. A failed job is reported with its reason and
does not stop the others (jobs that read from it are not run). The run ends with
``OUT/summary.csv``, ``summary.md`` and ``summary.html``.
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from tumblerlab import config
from tumblerlab.config import check_table, integer, number, strings, text
from tumblerlab.errors import ConfigError

from . import options as opts

__all__ = ["Job", "BatchSpec", "load_batch", "run_jobs", "execute_job",
           "job_is_up_to_date", "job_argv", "sim_can_resume", "write_summary"]

_KINDS = ("track", "sim", "compare", "command")
_SAFE = re.compile(r"[^A-Za-z0-9_.\-]+")

_TABLE = config.table()
_TIMEOUT = number(0.0, None, lo_open=True, unit="s", doc="longest run time of one job")
#: The keys of each table of a batch file (``required`` first in messages).
_SETTINGS = {"workers": integer(1, None, doc="parallel local jobs"),
             "scheduler": text(doc="Dask scheduler address")}
_TRACK_KEYS = {"name": config.name(), "stacks": strings(min_length=1), "geometry": text(),
               "args": strings(), "timeout_s": _TIMEOUT, "options": _TABLE}
_SIM_KEYS = {"name": config.name(), "scene": text(), "duration_s": opts.RUN["duration_s"].meta,
             "threads": opts.RUN["threads"].meta, "vary": _TABLE, "args": strings(),
             "timeout_s": _TIMEOUT}
_COMMAND_KEYS = {"name": config.name(), "argv": strings(min_length=1),
                 "outputs": strings(min_length=1), "inputs": strings(), "timeout_s": _TIMEOUT}
_COMPARE_JOB_KEYS = {"name": config.name(), "inputs": strings(min_length=1), "options": _TABLE}


@dataclass
class Job:
    """One unit of work.

    Attributes
    ----------
    name : str
        Unique name (``group/item`` for track and sim jobs).
    kind : {"track", "sim", "compare", "command"}
    inputs : list of str
        Files read (absolute paths).
    outputs : list of str
        Files or directories written (absolute paths).
    params : dict
        Kind-specific, JSON-serialisable parameters.
    depends : list of str
        Names of the jobs whose outputs are read.
    """

    name: str
    kind: str
    inputs: list
    outputs: list
    params: dict
    depends: list = field(default_factory=list)

    def spec_hash(self) -> str:
        text = json.dumps({"kind": self.kind, "inputs": self.inputs, "outputs": self.outputs,
                           "params": self.params}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class BatchSpec:
    """A loaded batch: its jobs, output directory and default execution settings."""

    path: Path
    out_dir: Path
    jobs: list
    workers: int | None = None
    scheduler: str | None = None


# ------------------------------------------------------------------ loading

def _jobs(doc, kind, where):
    tables = doc.get(kind, [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"{where}: {kind} must be an array of tables [[{kind}]]")
    return tables


def _globs(patterns, base: Path, where):
    if isinstance(patterns, str):
        patterns = [patterns]
    files = []
    for pat in patterns:
        full = pat if os.path.isabs(pat) else str(base / pat)
        found = sorted(glob.glob(full))
        if not found:
            raise ConfigError(f"{where}: pattern {pat!r} matches no file (relative to {base})")
        files.extend(Path(f).resolve() for f in found)
    return files


def _set_dotted(doc, key, value):
    parts = key.split(".")
    node = doc
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"scene key {key!r}: {p!r} is not a table")
    last = parts[-1]
    if isinstance(value, dict):
        target = node.setdefault(last, {})
        if not isinstance(target, dict):
            raise ConfigError(f"scene key {key!r} is not a table")
        target.update(value)
    else:
        node[last] = value


def _variant_tag(values):
    parts = []
    for v in values:
        if isinstance(v, dict):
            parts.append("-".join(str(x) for x in v.values()))
        else:
            parts.append(str(v))
    return _SAFE.sub("-", "_".join(parts)) or "base"


def _write_if_changed(path: Path, text: str):
    if path.exists() and path.read_text(encoding="utf-8") == text:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def load_batch(path, out_dir) -> BatchSpec:
    """Read a batch file and expand it into jobs (writing the sim variants' scenes).

    Raises
    ------
    ConfigError
        Naming the file, the table and the key, for anything missing or wrong.
    """
    path = Path(path).resolve()
    out = Path(out_dir).resolve()
    _, doc = config.read_toml(path, "batch file")
    base = path.parent
    where = str(path)
    for key in doc:
        if key not in ("batch",) + _KINDS:
            raise ConfigError(f"{where}: unknown key '{key}' (allowed: "
                              f"{', '.join(('batch',) + _KINDS)})")
    settings = check_table(doc.get("batch", {}), _SETTINGS, f"{where}: [batch]")
    jobs: list[Job] = []
    groups: dict[str, list[Job]] = {}

    def add(group, new):
        if group in groups:
            raise ConfigError(f"{where}: job name {group!r} is used twice")
        groups[group] = new
        jobs.extend(new)

    for t in _jobs(doc, "track", where):
        t = check_table(t, _TRACK_KEYS, f"{where}: [[track]]", required=("name", "stacks",
                                                                     "geometry"))
        g = t["name"]
        w = f"{where}: [[track]] {g}"
        stacks = _globs(t["stacks"], base, w)
        geometry = _globs(t["geometry"], base, w)[0]
        options = opts.TRACK.check(t.get("options", {}), f"{where}: [track.options] {g}:")
        new = []
        for stack in stacks:
            stem = _SAFE.sub("-", stack.stem if stack.is_file() else stack.name)
            output = out / "track" / g / f"{stem}.h5"
            new.append(Job(f"{g}/{stem}", "track", [str(stack), str(geometry)], [str(output)],
                           {"stack": str(stack), "geometry": str(geometry),
                            "options": options, "args": t.get("args", []),
                            "timeout_s": t.get("timeout_s"), "cwd": str(base)}))
        add(g, new)

    for s in _jobs(doc, "sim", where):
        s = check_table(s, _SIM_KEYS, f"{where}: [[sim]]", required=("name", "scene"))
        g = s["name"]
        scene_path = _globs(s["scene"], base, f"{where}: [[sim]] {g}")[0]
        _, scene = config.read_toml(scene_path, "scene file")
        vary = s.get("vary", {})
        if any(not isinstance(v, list) or not v for v in vary.values()):
            raise ConfigError(f"{where}: [[sim]] {g}: 'vary' must map scene keys to "
                              "non-empty lists of values")
        keys = list(vary)
        new = []
        for values in itertools.product(*(vary[k] for k in keys)) if keys else [()]:
            variant = json.loads(json.dumps(scene))
            for k, v in zip(keys, values):
                _set_dotted(variant, k, v)
            tag = _variant_tag(values) if keys else "base"
            variant_path = out / "sim" / g / f"{tag}.toml"
            _write_if_changed(variant_path, config.dumps_toml(variant, str(variant_path)))
            output = out / "sim" / g / f"{tag}.h5"
            params = {"scene": str(variant_path), "duration_s": s.get("duration_s"),
                      "threads": s.get("threads"), "args": s.get("args", []),
                      "overrides": dict(zip(keys, values)), "timeout_s": s.get("timeout_s"),
                      "cwd": str(base)}
            new.append(Job(f"{g}/{tag}", "sim", [str(variant_path)], [str(output)], params))
        add(g, new)

    for c in _jobs(doc, "command", where):
        c = check_table(c, _COMMAND_KEYS, f"{where}: [[command]]", required=("name", "argv",
                                                                         "outputs"))
        g = c["name"]
        outputs = [str(out / o) for o in c["outputs"]]
        inputs = [str(p) for p in _globs(c["inputs"], base, f"{where}: [[command]] {g}")] \
            if c.get("inputs") else []
        add(g, [Job(g, "command", inputs, outputs, {"argv": c["argv"], "cwd": str(base),
                                                     "timeout_s": c.get("timeout_s")})])

    for c in _jobs(doc, "compare", where):
        c = check_table(c, _COMPARE_JOB_KEYS, f"{where}: [[compare]]",
                        required=("name", "inputs"))
        g = c["name"]
        options = check_table(c.get("options", {}),
                              {**opts.CIRCULATION.declared, **opts.REPORT.declared},
                              f"{where}: [compare.options] {g}:")
        options = {k: list(v) if isinstance(v, tuple) else v for k, v in options.items()}
        inputs, depends = [], []
        for e in c["inputs"]:
            if e in groups:
                produced = [o for j in groups[e] for o in j.outputs if o.endswith(".h5")]
                inputs.extend(produced)
                depends.extend(j.name for j in groups[e])
            else:
                inputs.extend(str(p) for p in _globs(e, base, f"{where}: [[compare]] {g}"))
        if not inputs:
            raise ConfigError(f"{where}: [[compare]] {g}: 'inputs' yield no track file")
        add(g, [Job(g, "compare", inputs, [str(out / "compare" / g)], {"options": options},
                    depends)])

    if not jobs:
        raise ConfigError(f"{where}: no jobs ([[track]], [[sim]], [[compare]] or [[command]])")
    return BatchSpec(path, out, jobs, settings.get("workers"), settings.get("scheduler") or None)


# ------------------------------------------------------------------ running one job

def _stamp_path(out_dir: Path, name: str) -> Path:
    return Path(out_dir) / ".batch" / (name.replace("/", "__") + ".json")


def _marker(output: str) -> Path:
    p = Path(output)
    return p / "report.html" if p.suffix == "" else p


def job_is_up_to_date(job: Job, out_dir) -> bool:
    """Whether ``job`` finished before for the same specification and nothing is newer."""
    stamp = _stamp_path(out_dir, job.name)
    try:
        record = json.loads(stamp.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return False
    if record.get("status") != "done" or record.get("spec_hash") != job.spec_hash():
        return False
    markers = [_marker(o) for o in job.outputs]
    if not all(m.exists() for m in markers):
        return False
    oldest_output = min(m.stat().st_mtime for m in markers)
    inputs = [Path(i) for i in job.inputs if Path(i).exists()]
    return all(i.stat().st_mtime <= oldest_output for i in inputs)


def _partial(path: Path) -> Path:
    return path.with_name(path.stem + ".partial" + path.suffix)


def _run_cli(argv, timeout_s, cwd=None):
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, cwd=cwd)
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr or proc.stdout).strip().splitlines() if ln.strip()]
        tail = lines[-1] if lines else "no output"
        raise RuntimeError(f"exit status {proc.returncode}: {tail}")


def job_argv(job: Job, output, *, resume: bool = False) -> list[str]:
    """Command line of a track or sim job writing ``output`` (the other packages' CLI).

    ``resume`` adds ``--resume`` to a sim job (continue from ``output.checkpoint``).
    """
    p = job.params
    cli = [sys.executable, "-m", "tumblerlab.app.cli"]
    if job.kind == "track":
        argv = cli + ["track", p["stack"], "--geometry", p["geometry"], "-o", str(output)]
        argv += opts.option_argv(opts.TRACK, p.get("options", {}))
    elif job.kind == "sim":
        argv = cli + ["sim", p["scene"], "-o", str(output)]
        if p.get("duration_s") is not None:
            argv += ["--duration", str(p["duration_s"])]
        if p.get("threads") is not None:
            argv += ["--threads", str(p["threads"])]
        if resume:
            argv += ["--resume"]
    else:
        raise ValueError(f"job {job.name}: no command line for kind {job.kind!r}")
    return argv + list(p.get("args", []))


def sim_can_resume(job: Job, partial: Path) -> bool:
    """Whether an interrupted sim job left a checkpoint of the same specification.

    The job records its specification hash next to its partial output when it starts;
    a checkpoint ``partial.checkpoint`` is resumed only if that record matches, so a
    changed scene never continues a stale run.
    """
    spec = Path(f"{partial}.spec")
    return (Path(f"{partial}.checkpoint").exists() and spec.exists()
            and spec.read_text().strip() == job.spec_hash())


def _execute(job: Job):
    p = job.params
    timeout = p.get("timeout_s")
    if job.kind in ("track", "sim"):
        out = Path(job.outputs[0])
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = _partial(out)
        resume = job.kind == "sim" and sim_can_resume(job, tmp)
        if job.kind == "sim":
            Path(f"{tmp}.spec").write_text(job.spec_hash())
        _run_cli(job_argv(job, tmp, resume=resume), timeout, cwd=p.get("cwd"))
        if not tmp.exists():
            raise RuntimeError(f"the {job.kind} command wrote no {tmp.name}")
        os.replace(tmp, out)
        if Path(f"{tmp}.checkpoint").exists():      # kept: `tumbler sim --resume` extends
            os.replace(f"{tmp}.checkpoint", f"{out}.checkpoint")
        Path(f"{tmp}.spec").unlink(missing_ok=True)
    elif job.kind == "command":
        outputs = [Path(o) for o in job.outputs]
        for o in outputs:
            o.parent.mkdir(parents=True, exist_ok=True)
        argv = [a.replace("{output}", str(outputs[0])) for a in p["argv"]]
        _run_cli(argv, timeout, cwd=p.get("cwd"))
        missing = [str(o) for o in outputs if not o.exists()]
        if missing:
            raise RuntimeError(f"the command did not write {', '.join(missing)}")
    elif job.kind == "compare":
        _execute_compare(job)
    else:
        raise ConfigError(f"job {job.name}: unknown kind {job.kind!r}")


def _execute_compare(job: Job):
    from compare.report import build_report
    from compare.tracks import load_circulations

    values = {k: tuple(v) if isinstance(v, list) else v
              for k, v in job.params.get("options", {}).items()}
    copts, eopts = opts.circulation_options(values, f"job {job.name}")
    ropts = opts.report_options(values)
    out = Path(job.outputs[0])
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    data = load_circulations(job.inputs, copts, experiment_options=eopts,
                             segments_per_case=ropts.segments_per_case, rng=ropts.seed)
    build_report(data, tmp, ropts)
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)


def execute_job(job_dict: dict, out_dir: str) -> dict:
    """Run one job (in a worker process or on a Dask worker) and record its stamp.

    Never raises for a job's own failure: the returned record has ``status`` "done" or
    "failed" and, for a failure, a one-line ``reason``.
    """
    job = Job(**job_dict)
    start = time.perf_counter()
    record = {"name": job.name, "kind": job.kind, "spec_hash": job.spec_hash(),
              "status": "done", "reason": "", "outputs": job.outputs}
    try:
        _execute(job)
    except subprocess.TimeoutExpired as exc:
        record.update(status="failed", reason=f"timed out after {exc.timeout} s")
    except Exception as exc:  # noqa: BLE001 - a job's failure is reported, not raised
        msg = str(exc).strip().splitlines()
        record.update(status="failed",
                      reason=f"{type(exc).__name__}: {msg[0] if msg else ''}".strip())
    record["elapsed_s"] = round(time.perf_counter() - start, 3)
    record["finished_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    stamp = _stamp_path(Path(out_dir), job.name)
    stamp.parent.mkdir(parents=True, exist_ok=True)
    tmp = stamp.with_name(stamp.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, stamp)
    return record


# ------------------------------------------------------------------ running the batch

class _LocalPool:
    def __init__(self, workers):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(max_workers=workers,
                                         mp_context=multiprocessing.get_context("spawn"))

    def submit(self, job, out_dir):
        return self._pool.submit(execute_job, asdict(job), str(out_dir))

    @staticmethod
    def wait(futures):
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(futures, return_when=FIRST_COMPLETED)[0]

    @staticmethod
    def result(future):
        return future.result()

    def close(self, cancel=False):
        if cancel:
            # an interrupted batch must not wait for running jobs: stop their workers
            for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
                proc.terminate()
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)


class _DaskPool:
    def __init__(self, address):
        from distributed import Client

        try:
            self._client = Client(address, timeout="10s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"Dask scheduler {address!r}: cannot connect ({exc})") from None

    def submit(self, job, out_dir):
        return self._client.submit(execute_job, asdict(job), str(out_dir), pure=False,
                                   key=f"tumbler-batch-{job.name}-{time.time_ns()}")

    @staticmethod
    def wait(futures):
        while True:                 # the client is not the default one: poll its futures
            done = {f for f in futures if f.done()}
            if done:
                return done
            time.sleep(0.05)

    @staticmethod
    def result(future):
        return future.result()

    def close(self, cancel=False):
        self._client.close()


def run_jobs(spec: BatchSpec, *, workers: int | None = None, scheduler: str | None = None,
             force: bool = False, progress: bool = True):
    """Run the jobs of a batch; write and return the summary table.

    Parameters
    ----------
    spec : BatchSpec
    workers : int, optional
        Parallel local jobs (default: the batch file's, else ``os.cpu_count()``).
    scheduler : str, optional
        Dask scheduler address (default: the batch file's); local processes if none.
    force : bool
        Rerun up-to-date jobs too.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    pandas.DataFrame
        One row per job: ``name, kind, status`` ("done", "skipped", "failed",
        "not run"), ``reason, elapsed_s, outputs``.
    """
    from tqdm import tqdm

    out = spec.out_dir
    out.mkdir(parents=True, exist_ok=True)
    records = {}
    pending = {}
    for job in spec.jobs:            # dependencies come before the jobs that read them
        waits = any(d in pending for d in job.depends)
        if not force and not waits and job_is_up_to_date(job, out):
            records[job.name] = {"name": job.name, "kind": job.kind, "status": "skipped",
                                 "reason": "up to date", "elapsed_s": 0.0,
                                 "outputs": job.outputs}
        else:
            pending[job.name] = job
    address = scheduler or spec.scheduler
    n_workers = workers or spec.workers or os.cpu_count() or 1
    pool = None
    running = {}
    bar = tqdm(total=len(spec.jobs), initial=len(records), desc="batch", unit="job",
               disable=not progress)
    try:
        if pending:
            pool = _DaskPool(address) if address else _LocalPool(n_workers)
        while pending or running:
            for name, job in list(pending.items()):
                states = [records.get(d, {}).get("status") for d in job.depends]
                if any(s in ("failed", "not run") for s in states):
                    bad = [d for d, s in zip(job.depends, states) if s in ("failed", "not run")]
                    records[name] = {"name": name, "kind": job.kind, "status": "not run",
                                     "reason": f"input job failed: {', '.join(bad[:3])}",
                                     "elapsed_s": 0.0, "outputs": job.outputs}
                    del pending[name]
                    bar.update(1)
                elif all(s in ("done", "skipped") for s in states):
                    # a dependency that reran makes this job's inputs newer: run it
                    running[pool.submit(job, out)] = job
                    del pending[name]
            if not running:
                for name, job in pending.items():    # unreachable dependencies
                    records[name] = {"name": name, "kind": job.kind, "status": "not run",
                                     "reason": "dependencies never finished",
                                     "elapsed_s": 0.0, "outputs": job.outputs}
                pending.clear()
                break
            for fut in pool.wait(running):
                job = running.pop(fut)
                try:
                    records[job.name] = pool.result(fut)
                except Exception as exc:  # noqa: BLE001 - a crashed worker fails one job
                    records[job.name] = {"name": job.name, "kind": job.kind,
                                         "status": "failed",
                                         "reason": f"worker crashed: {type(exc).__name__}: {exc}",
                                         "elapsed_s": 0.0, "outputs": job.outputs}
                bar.update(1)
    except KeyboardInterrupt:
        for job in list(pending.values()) + list(running.values()):
            records.setdefault(job.name, {"name": job.name, "kind": job.kind,
                                          "status": "not run", "reason": "interrupted",
                                          "elapsed_s": 0.0, "outputs": job.outputs})
        if pool is not None:
            pool.close(cancel=True)
            pool = None
        write_summary(spec, records)
        raise
    finally:
        bar.close()
        if pool is not None:
            pool.close()
    return write_summary(spec, records)


def write_summary(spec: BatchSpec, records: dict):
    """Write ``summary.csv``, ``summary.md`` and ``summary.html``; return the table."""
    import html

    import pandas as pd

    from compare.report import markdown_table

    rows = []
    for job in spec.jobs:
        r = records.get(job.name, {"status": "not run", "reason": "", "elapsed_s": 0.0})
        rows.append({"name": job.name, "kind": job.kind, "status": r["status"],
                     "reason": r.get("reason", ""), "elapsed_s": r.get("elapsed_s", 0.0),
                     "outputs": ";".join(str(Path(o).relative_to(spec.out_dir))
                                         if Path(o).is_relative_to(spec.out_dir) else o
                                         for o in job.outputs)})
    table = pd.DataFrame(rows, columns=["name", "kind", "status", "reason", "elapsed_s",
                                        "outputs"])
    out = spec.out_dir
    table.to_csv(out / "summary.csv", index=False)
    counts = ", ".join(f"{v} {k}" for k, v in table["status"].value_counts().items())
    title = f"Batch {spec.path.name}: {len(table)} job(s), {counts}"
    reports = [j for j in spec.jobs if j.kind == "compare"
               and (Path(j.outputs[0]) / "report.html").exists()]
    md = [f"# {title}", "", markdown_table(table), ""]
    if reports:
        md += ["## Reports", ""] + [f"- [{j.name}](compare/{j.name}/report.html)"
                                    for j in reports]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in row) + "</tr>"
                   for row in table.itertuples(index=False))
    head = "".join(f"<th>{c}</th>" for c in table.columns)
    links = "".join(f"<li><a href='compare/{html.escape(j.name)}/report.html'>"
                    f"{html.escape(j.name)}</a></li>" for j in reports)
    (out / "summary.html").write_text(
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>batch summary</title>"
        "<style>table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:3px 6px}"
        "</style></head><body>"
        f"<h1>{html.escape(title)}</h1><table><thead><tr>{head}</tr></thead><tbody>{body}"
        f"</tbody></table>" + (f"<h2>Reports</h2><ul>{links}</ul>" if links else "")
        + "</body></html>\n")
    return table
