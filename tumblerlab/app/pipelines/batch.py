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
    [compare.options]               # see `tumbler compare --help`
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
import math
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from tumblerlab.errors import ConfigError

__all__ = ["Job", "BatchSpec", "load_batch", "run_jobs", "execute_job", "toml_dumps",
           "job_is_up_to_date", "job_argv", "sim_can_resume", "write_summary"]

_KINDS = ("track", "sim", "compare", "command")
_SAFE = re.compile(r"[^A-Za-z0-9_.\-]+")
_COMPARE_OPTIONS = {
    "smoothing_s": float, "experiment_smoothing_s": float, "bed_tolerance_m_s": float,
    "max_gap_s": float,
    "abs_x_range_m": list, "depth_range_m": list, "wall_distance_range_m": list,
    "x_bin_m": float, "depth_bin_m": float, "n_resamples": int, "confidence": float,
    "segments_per_case": int, "seed": int, "title": str,
}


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


# ------------------------------------------------------------------ TOML writing

def _toml_value(v, where):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(f"{where}: cannot write {v!r} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, where) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x, where)}"
                               for k, x in v.items()) + "}"
    raise ConfigError(f"{where}: cannot write a {type(v).__name__} to TOML")


def _toml_key(k):
    return k if re.fullmatch(r"[A-Za-z0-9_\-]+", k) else json.dumps(k)


def _is_table_array(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def toml_dumps(doc: dict, _prefix: str = "") -> str:
    """Write a dict (as read by :mod:`tomllib`) back to TOML text."""
    lines, tables = [], []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append((k, v, False))
        elif _is_table_array(v):
            tables.append((k, v, True))
        else:
            lines.append(f"{_toml_key(k)} = {_toml_value(v, _prefix + k)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v, is_array in tables:
        name = f"{_prefix}{_toml_key(k)}"
        if is_array:
            for item in v:
                out += f"\n[[{name}]]\n" + toml_dumps(item, name + ".")
        else:
            out += f"\n[{name}]\n" + toml_dumps(v, name + ".")
    return out


# ------------------------------------------------------------------ loading

def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such batch file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def _need(table, key, kind, where, types):
    if key not in table:
        raise ConfigError(f"{where}: [[{kind}]] needs '{key}'")
    v = table[key]
    if not isinstance(v, types):
        raise ConfigError(f"{where}: [[{kind}]] '{key}' has the wrong type "
                          f"({type(v).__name__})")
    return v


def _check_keys(table, allowed, where):
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; expected "
                          f"{', '.join(sorted(allowed))}")


def _group_name(table, kind, where):
    name = _need(table, "name", kind, where, str)
    if not name or _SAFE.search(name):
        raise ConfigError(f"{where}: [[{kind}]] name {name!r}: use letters, digits, "
                          "'_', '.', '-'")
    return name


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
    if path.exists() and path.read_text() == text:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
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
    doc = _read_toml(path)
    base = path.parent
    where = str(path)
    _check_keys(doc, ("batch",) + _KINDS, where)
    settings = doc.get("batch", {})
    _check_keys(settings, ("workers", "scheduler"), f"{where}: [batch]")
    jobs: list[Job] = []
    groups: dict[str, list[Job]] = {}

    def add(group, new):
        if group in groups:
            raise ConfigError(f"{where}: job name {group!r} is used twice")
        groups[group] = new
        jobs.extend(new)

    for t in doc.get("track", []):
        _check_keys(t, ("name", "stacks", "geometry", "args", "timeout_s"), f"{where}: [[track]]")
        g = _group_name(t, "track", where)
        stacks = _globs(_need(t, "stacks", "track", where, (str, list)), base, f"{where}: [[track]] {g}")
        geometry = _globs(_need(t, "geometry", "track", where, str), base, f"{where}: [[track]] {g}")[0]
        args = [str(a) for a in t.get("args", [])]
        new = []
        for stack in stacks:
            stem = _SAFE.sub("-", stack.stem if stack.is_file() else stack.name)
            output = out / "track" / g / f"{stem}.h5"
            new.append(Job(f"{g}/{stem}", "track", [str(stack), str(geometry)], [str(output)],
                           {"stack": str(stack), "geometry": str(geometry), "args": args,
                            "timeout_s": t.get("timeout_s"), "cwd": str(base)}))
        add(g, new)

    for s in doc.get("sim", []):
        _check_keys(s, ("name", "scene", "duration_s", "threads", "vary", "args", "timeout_s"),
                    f"{where}: [[sim]]")
        g = _group_name(s, "sim", where)
        scene_path = _globs(_need(s, "scene", "sim", where, str), base, f"{where}: [[sim]] {g}")[0]
        scene = _read_toml(scene_path)
        vary = s.get("vary", {})
        if not isinstance(vary, dict) or any(not isinstance(v, list) or not v
                                             for v in vary.values()):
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
            _write_if_changed(variant_path, toml_dumps(variant))
            output = out / "sim" / g / f"{tag}.h5"
            params = {"scene": str(variant_path), "duration_s": s.get("duration_s"),
                      "threads": s.get("threads"), "args": [str(a) for a in s.get("args", [])],
                      "overrides": dict(zip(keys, values)), "timeout_s": s.get("timeout_s"),
                      "cwd": str(base)}
            new.append(Job(f"{g}/{tag}", "sim", [str(variant_path)], [str(output)], params))
        add(g, new)

    for c in doc.get("command", []):
        _check_keys(c, ("name", "argv", "outputs", "inputs", "timeout_s"), f"{where}: [[command]]")
        g = _group_name(c, "command", where)
        argv = [str(a) for a in _need(c, "argv", "command", where, list)]
        outputs = [str(out / o) for o in _need(c, "outputs", "command", where, list)]
        if not argv or not outputs:
            raise ConfigError(f"{where}: [[command]] {g}: 'argv' and 'outputs' must be non-empty")
        inputs = [str(p) for p in _globs(c["inputs"], base, f"{where}: [[command]] {g}")] \
            if c.get("inputs") else []
        add(g, [Job(g, "command", inputs, outputs, {"argv": argv, "cwd": str(base),
                                                     "timeout_s": c.get("timeout_s")})])

    for c in doc.get("compare", []):
        _check_keys(c, ("name", "inputs", "options"), f"{where}: [[compare]]")
        g = _group_name(c, "compare", where)
        entries = _need(c, "inputs", "compare", where, list)
        options = c.get("options", {})
        _check_keys(options, _COMPARE_OPTIONS, f"{where}: [[compare]] {g}: options")
        for k, v in options.items():
            typ = _COMPARE_OPTIONS[k]
            ok = isinstance(v, typ) or (typ is float and isinstance(v, int))
            if not ok or isinstance(v, bool):
                raise ConfigError(f"{where}: [[compare]] {g}: option '{k}' must be a "
                                  f"{typ.__name__}; got {v!r}")
        inputs, depends = [], []
        for e in entries:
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
    workers = settings.get("workers")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"{where}: [batch] workers must be a positive integer; got {workers!r}")
    return BatchSpec(path, out, jobs, workers, settings.get("scheduler") or None)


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
    from compare.circulations import CirculationOptions
    from compare.report import ReportOptions, build_report
    from compare.tracks import load_circulations

    o = dict(job.params.get("options", {}))
    common = dict(bed_tolerance_m_s=o.pop("bed_tolerance_m_s", None),
                  max_gap_s=o.pop("max_gap_s", None))
    copts = CirculationOptions(smoothing_s=float(o.pop("smoothing_s", 0.0)),
                               **common).validate(f"job {job.name}")
    exp = o.pop("experiment_smoothing_s", None)
    eopts = CirculationOptions(smoothing_s=float(exp), **common).validate(f"job {job.name}") \
        if exp is not None else None
    for k in ("abs_x_range_m", "depth_range_m", "wall_distance_range_m"):
        if k in o:
            o[k] = tuple(o[k])
    ropts = ReportOptions(**o)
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
