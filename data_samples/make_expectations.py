"""Derive the demo's expected verdicts from the truth, from the repository root.

    nice -n 5 env NUMBA_NUM_THREADS=1 python data_samples/make_expectations.py [--reuse]

Writes ``data_samples/expected_verdicts.csv``, which ``tumbler demo`` reads: for every
comparison the demo makes (a pair of cases and a quantity) what it should say, and why.

The evidence, all through ``compare.stats.block_intervals`` and ``block_difference``
(the intervals of ``tumbler compare``) and the demo's circulation options
(``DEMO_CIRCULATION``):

* **truth runs**, one per wall, circulations starting in the first :data:`SPINUP_S`
  left out: rough, the demo's rough scene run with :data:`TRUTH_SEED` for
  :data:`TRUTH_DURATION_S` with the scene's share of the bed tracked (into ``--work``,
  git-ignored; ``--reuse`` keeps a finished run); smooth, every bed bead of the run behind
  the smooth recordings (:data:`SMOOTH_RUN` of ``make_samples.py``, from its snapshots).
  They give the scenes' smooth-minus-rough differences, with intervals;
* **the recordings' truth**: ``truth_<name>_circulations.csv``, the circulations of the
  simulated paths behind the bundled recordings at the frames' mid-exposure, split as the
  demo splits a tracked recording and pooled per wall as it pools them: what a perfect
  tracker would give at the recordings' n.

The expected verdict per quantity (power: the t test's, noncentral t, of a 95 % interval
excluding 0; :data:`POWER` required):

* experiment against simulation: ``agree`` (the recordings are the demo's scenes run with
  other seeds);
* smooth against rough, recordings: ``differ`` where the truth runs resolve the
  difference and it has :data:`POWER` at the recordings' truth's standard error and
  degrees of freedom, else ``cannot decide``;
* smooth against rough, simulations: the same with the truth runs' standard errors scaled
  to each scene's rotation time in the demo (``sim_<wall>.toml``'s ``duration_s``; a block
  standard error falls as one over the root of the time; the degrees of freedom are the
  demo's whole blocks less one, Welch-Satterthwaite).

``cannot decide`` comes with the n that would decide (the smallest multiple with
:data:`POWER`): more recordings like these (standard error over the root of the multiple,
degrees of freedom times it), or seconds of rotation for the simulations. A ``cannot
decide`` verdict is met by "no difference".
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: The rough wall's truth run: the demo's rough scene with this seed (the demo's is 7, the
#: recordings' 101-103) and this rotation time [s] (the demo's rough scene rotates 10.5 s),
#: the scene's share of the bed tracked.
TRUTH_SEED = 201
TRUTH_DURATION_S = 18.0
#: The smooth wall's truth run: make_samples.py's run behind the smooth recordings (seed
#: 103, 19 s, a snapshot of every particle every 1/60 s), every bed bead's path from its
#: snapshots, taken every :data:`SNAPSHOT_STEP` th snapshot (0.05 s, the demo's track
#: interval).
SMOOTH_RUN = "smooth_b"
SNAPSHOT_STEP = 3
#: Circulations starting before this [s] (the spin-up from rest) are left out of the truth.
SPINUP_S = 1.0

#: Power required for a 'differ', the confidence of every interval, the resamples and seed.
POWER = 0.8
CONFIDENCE = 0.95
N_RESAMPLES = 2000
RNG_SEED = 0

QUANTITIES = ("drift_m", "displacement_m", "period_s")
SCALE = {"drift_m": (1e3, "mm"), "displacement_m": (1e3, "mm"), "period_s": (1.0, "s")}
OUTPUT = HERE / "expected_verdicts.csv"


def simulate(work: Path, reuse: bool, wall: str = "rough") -> Path:
    """Run the demo's ``wall`` scene with :data:`TRUTH_SEED`; return the output path."""
    from sim.scene import resolve_scene
    from sim.tumbler import run_scene
    from tumblerlab import config
    from tumblerlab.trackfile import read_track

    out = work / f"truth_run_{wall}.h5"
    if reuse and out.is_file():
        try:
            if float(read_track(out, "tracer0").data["t"].max()) >= TRUTH_DURATION_S - 0.1:
                return out
        except Exception:                                   # unfinished or another run
            pass
    path = HERE / f"sim_{wall}.toml"
    _, data = config.read_toml(path, "scene file")
    data["seed"] = TRUTH_SEED
    scene = resolve_scene(data, f"{path} (truth run, seed {TRUTH_SEED})")
    for stale in (out, Path(str(out) + ".checkpoint")):
        stale.unlink(missing_ok=True)
    run_scene(scene, out, duration_s=TRUTH_DURATION_S, threads=1, progress=True)
    return out


def _options():
    from tumblerlab.app.pipelines.demo import DEMO_CIRCULATION
    from tumblerlab.app.pipelines.options import circulation_options

    return circulation_options(DEMO_CIRCULATION, "demo options")


def _complete(circ: pd.DataFrame) -> pd.DataFrame:
    """Complete circulations that start after the spin-up (:data:`SPINUP_S`)."""
    keep = (circ["status"] == "complete") & (circ["start_time_s"] >= SPINUP_S)
    return circ[keep].reset_index(drop=True)


def run_circulations(path: Path) -> pd.DataFrame:
    """Circulations of every track of a truth run (the demo's simulated options)."""
    from compare import load_circulations

    options, experiment_options = _options()
    data = load_circulations([path], options, experiment_options=experiment_options)
    return _complete(data.circulations)


def snapshot_circulations(path: Path) -> pd.DataFrame:
    """Circulations of every bed bead's path from a run's snapshots (see :data:`SMOOTH_RUN`)."""
    import dataclasses

    import h5py

    from compare import track_circulations
    from tumblerlab.trackfile import Track, read_track

    options, _ = _options()
    meta = read_track(path, "tracer0").meta
    with h5py.File(path, "r") as f:
        bed = ~f["sim/particles/is_tracer"][:]
        t = f["sim/snapshots/t_s"][::SNAPSHOT_STEP]
        pos = f["sim/snapshots/positions_m"][::SNAPSHOT_STEP][:, bed, :]
    tables = []
    for i in range(pos.shape[1]):
        data = pd.DataFrame({"t": t, "x": pos[:, i, 0], "y": pos[:, i, 1], "z": pos[:, i, 2]})
        track = Track(f"bed_{i}", data, dataclasses.replace(meta))
        tables.append(track_circulations(track, options).table.assign(track=f"bed_{i}"))
    return _complete(pd.concat(tables, ignore_index=True).assign(file=path.name))


def recording_circulations(wall: str) -> pd.DataFrame:
    """Complete true circulations of a wall's recordings, one run (``file``) each."""
    from tumblerlab.app.pipelines.demo import recordings

    frames = []
    for name, w in recordings(HERE).items():
        if w != wall:
            continue
        c = pd.read_csv(HERE / f"truth_{name}_circulations.csv")
        frames.append(c[c["status"] == "complete"].assign(file=name))
    return pd.concat(frames, ignore_index=True)


def intervals(circ: pd.DataFrame, rng) -> dict:
    """Quantity -> ``block_intervals`` row of a circulation table (blocks, runs by file)."""
    from compare.stats import block_intervals, circulation_blocks

    rows = block_intervals(circ[list(QUANTITIES)].to_numpy(float).T,
                           **circulation_blocks(circ), n_resamples=N_RESAMPLES,
                           confidence=CONFIDENCE, rng=rng)
    return dict(zip(QUANTITIES, rows))


def power(diff: float, se: float, dof: float) -> float:
    """Probability that a 95 % t interval (``se``, ``dof``) excludes 0 when the truth is ``diff``.

    The t test's power: the statistic is noncentral t with ``dof`` degrees of freedom and
    noncentrality ``diff / se`` (the standard error itself estimated with ``dof``).
    """
    from scipy import stats

    if not (math.isfinite(se) and se > 0 and math.isfinite(dof) and dof >= 1):
        return 0.0
    q = stats.t.ppf(0.5 + CONFIDENCE / 2, dof)
    ncp = abs(diff) / se
    upper, lower = stats.nct.sf(q, dof, ncp), stats.nct.cdf(-q, dof, ncp)
    return float(upper + (lower if np.isfinite(lower) else 0.0))   # lower: underflows to NaN


def welch(se_a: float, dof_a: float, se_b: float, dof_b: float) -> tuple:
    """Standard error and Welch-Satterthwaite dof of a difference (as ``block_difference``)."""
    se = math.hypot(se_a, se_b)
    if min(dof_a, dof_b) < 1:
        return se, 0.0
    return se, se ** 4 / (se_a ** 4 / dof_a + se_b ** 4 / dof_b)


def first_deciding(diff: float, at) -> float:
    """Smallest scale ``k`` (1, 1.25, ... up to 400) with ``power(diff, *at(k)) >= POWER``."""
    for k in np.arange(1.0, 400.0, 0.25):
        if power(diff, *at(float(k))) >= POWER:
            return float(k)
    return math.inf


def _fmt(q: str, v: float) -> str:
    scale, unit = SCALE[q]
    return f"{v * scale:+.3g} {unit}"


def _interval_text(q: str, d: dict) -> str:
    return (f"{_fmt(q, d['difference'])} [{_fmt(q, d['ci_low'])}, {_fmt(q, d['ci_high'])}]"
            f" (se {_fmt(q, d['se'])}, dof {d['dof']:.3g})")


def _row(q, source, expected, d, pw, decides_at, why):
    return {"kind": "smooth - rough", "source": source, "quantity": q, "expected": expected,
            "truth_difference": d["difference"], "truth_ci_low": d["ci_low"],
            "truth_ci_high": d["ci_high"], "truth_se": d["se"], "truth_dof": d["dof"],
            "demo_power": pw, "decides_at": decides_at, "why": why}


def _resolved(d: dict) -> bool:
    return math.isfinite(d["ci_low"]) and not (d["ci_low"] <= 0 <= d["ci_high"])


def truth_spans_s() -> dict:
    """Rotation time [s] each wall's truth covers (after the spin-up)."""
    import make_samples

    return {"smooth": make_samples.RUNS[SMOOTH_RUN]["duration_s"] - SPINUP_S,
            "rough": TRUTH_DURATION_S - SPINUP_S}


def simulation_rows(truth: dict, demo_rotation_s: dict) -> list[dict]:
    """Expected smooth-minus-rough verdicts of the demo's simulations (see module).

    ``demo_rotation_s``: wall -> the demo's rotation time [s] of that wall's scene.
    """
    from compare.stats import block_difference

    spans = truth_spans_s()
    rows = []
    for q in QUANTITIES:
        a, b = truth["smooth"][q], truth["rough"][q]
        d = block_difference(a, b, CONFIDENCE)

        def at(k, a=a, b=b):
            """se and dof at k times the demo's rotation times."""
            out = []
            for r, wall in ((a, "smooth"), (b, "rough")):
                shrink = spans[wall] / (k * demo_rotation_s[wall])
                out += [r["se"] * math.sqrt(shrink),
                        max(math.floor(r["blocks"] / shrink + 1e-9) - 1, 0)]
            return welch(*out)

        se, dof = at(1.0)
        pw = power(d["difference"], se, dof)
        k = first_deciding(d["difference"], at)
        expected = "differ" if _resolved(d) and pw >= POWER else "cannot decide"
        decides = (f"{k * demo_rotation_s['smooth']:.3g} s (smooth) and "
                   f"{k * demo_rotation_s['rough']:.3g} s (rough) of rotation"
                   if math.isfinite(k) else "over 400 times the demo's rotation")
        demo = f"{demo_rotation_s['smooth']:g} s smooth, {demo_rotation_s['rough']:g} s rough"
        why = (f"truth runs ({spans['smooth']:g} s smooth, {spans['rough']:g} s rough): smooth - rough "
               f"{_interval_text(q, d)}; at the demo's {demo}: se "
               f"{_fmt(q, se)}, dof {dof:.2g}, power {pw:.2f}")
        if not _resolved(d):
            why += "; not resolved even by the truth runs"
        rows.append(_row(q, "simulation", expected, d, pw, decides, why))
    return rows


def recording_rows(truth_rec: dict, truth_runs: dict) -> list[dict]:
    """Expected smooth-minus-rough verdicts of the recordings (see module)."""
    from compare.stats import block_difference

    rows = []
    for q in QUANTITIES:
        a, b = truth_rec["smooth"][q], truth_rec["rough"][q]
        d = block_difference(a, b, CONFIDENCE)
        runs = block_difference(truth_runs["smooth"][q], truth_runs["rough"][q], CONFIDENCE)

        def at(k, a=a, b=b):
            """se and dof with k times the recordings (as many circulations each)."""
            return welch(a["se"] / math.sqrt(k), a["dof"] * k, b["se"] / math.sqrt(k),
                         b["dof"] * k)

        se, dof = at(1.0)
        pw = power(runs["difference"], se, dof)
        k = first_deciding(runs["difference"], at)
        expected = "differ" if _resolved(runs) and pw >= POWER else "cannot decide"
        decides = (f"{k:g} times the recordings (about {k * a['count']:.0f} smooth and "
                   f"{k * b['count']:.0f} rough circulations)" if math.isfinite(k)
                   else "over 400 times the recordings")
        why = (f"recordings' truth ({a['count']} smooth, {b['count']} rough circulations): "
               f"smooth - rough {_interval_text(q, d)}; truth runs: "
               f"{_interval_text(q, runs)}; power at the recordings' se {pw:.2f}")
        rows.append(_row(q, "experiment", expected, d, pw, decides, why))
    return rows


def agreement_rows() -> list[dict]:
    """Experiment against simulation: the same scenes, other seeds."""
    return [{"kind": "experiment - simulation", "source": "both", "quantity": q,
             "expected": "agree", "truth_difference": 0.0, "truth_ci_low": math.nan,
             "truth_ci_high": math.nan, "truth_se": math.nan, "truth_dof": math.nan,
             "demo_power": math.nan, "decides_at": "",
             "why": "the recordings are the demo's scenes run with other seeds"}
            for q in QUANTITIES]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=HERE / "_work",
                    help="folder for the truth runs (default data_samples/_work)")
    ap.add_argument("--reuse", action="store_true", help="keep finished truth runs")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    import make_samples
    from tumblerlab import config

    demo_s = {w: float(config.read_toml(HERE / f"sim_{w}.toml", "scene file")[1]["time"]
                       ["duration_s"]) for w in ("smooth", "rough")}
    args.work.mkdir(parents=True, exist_ok=True)
    runs = {"rough": run_circulations(simulate(args.work, args.reuse)),
            "smooth": snapshot_circulations(make_samples.simulate(SMOOTH_RUN, args.work,
                                                                  args.reuse))}
    rng = np.random.default_rng(RNG_SEED)
    truth_runs, truth_rec = {}, {}
    for wall in ("smooth", "rough"):
        truth_runs[wall] = intervals(runs[wall], rng)
        truth_rec[wall] = intervals(recording_circulations(wall), rng)
        for label, res in (("truth run", truth_runs[wall]), ("recordings", truth_rec[wall])):
            print(f"{wall} {label}: " + "; ".join(
                f"{q} {_fmt(q, r['mean'])} se {_fmt(q, r['se'])} (n {r['count']}, blocks "
                f"{r['blocks']}, dof {r['dof']:.3g})" for q, r in res.items()), flush=True)
    rows = (agreement_rows() + recording_rows(truth_rec, truth_runs)
            + simulation_rows(truth_runs, demo_s))
    table = pd.DataFrame(rows)
    with OUTPUT.open("w") as f:
        f.write("# made by: nice -n 5 env NUMBA_NUM_THREADS=1 python "
                "data_samples/make_expectations.py --reuse (see its docstring)\n")
        table.to_csv(f, index=False, float_format="%.6g")
    print(table[["kind", "source", "quantity", "expected", "decides_at"]].to_string())
    print(f"wrote {OUTPUT}")


if __name__ == "__main__":
    main()
