"""Do the circulation statistics move at the "auto" time step? (issue 20 item 4)

Compares two runs of one scene that differ only in ``dt`` (``tumbler study sim SCENE
--dt-divisors K`` writes ``run_dt_tcK.h5``): the tracers' mean circulation period, drift and
displacement (95 % bootstrap half-widths) and the mean free-surface angle (block standard
error), each over the rotation time both runs reached (``--t-max``: shorter), and the
difference against the two runs' combined uncertainty. Runs still being written are read
from a copy (their samples up to the last checkpoint)::

    python bench/dt_auto_study.py /tmp/study dt_tc50 dt_tc30 [--t-max 30]
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # the tree, not an installed copy


def _scene_tracers(path):
    from tumblerlab.trackfile import list_tracks

    return [k for k in list_tracks(path) if not k.startswith("bed_")]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folder", type=Path)
    p.add_argument("reference", help="case label of the reference run (e.g. dt_tc50)")
    p.add_argument("other", help="case label of the run compared (e.g. dt_tc30)")
    p.add_argument("--t-max", type=float, default=None,
                   help="last rotation time compared [s] (default: the shorter run's)")
    p.add_argument("--discard-s", type=float, default=1.0)
    p.add_argument("--smoothing-s", type=float, default=0.1)
    a = p.parse_args(argv)
    tmp = Path(tempfile.mkdtemp())
    paths = {}
    for label in (a.reference, a.other):
        paths[label] = tmp / f"run_{label}.h5"
        shutil.copy(a.folder / f"run_{label}.h5", paths[label])
    import tumblerlab.app.pipelines.timestep_study as ts
    from sim.output import read_diagnostics

    reached = min(float(read_diagnostics(q).query("phase == 1")["t_s"].max())
                  for q in paths.values())
    t_max = reached if a.t_max is None else min(a.t_max, reached)
    rows = {}
    for label, q in paths.items():
        names = _scene_tracers(q)
        from sim.output import read_results

        res = read_results(q)
        diag = read_diagnostics(q)
        rot = diag[diag["phase"] == 1]
        settings = ts.StudySettings(circulation_smoothing_s=a.smoothing_s)
        rows[label] = {"surface_angle_rad": ts._surface_angle(diag, a.discard_s,
                                                               t_max_s=t_max),
                       **ts._circulation_stats(q, names, settings, t_max_s=t_max),
                       "steps_per_s": float(rot["steps_per_s"].median()),
                       "dt_s": float(res["dt_s"]), "n_tracers": len(names)}
    ref, oth = rows[a.reference], rows[a.other]
    print(f"rotation time compared: 0 to {t_max:.2f} s; {ref['n_tracers']} tracers; "
          f"dt {ref['dt_s']:.4g} s vs {oth['dt_s']:.4g} s")
    print(f"| observable | {a.reference} | {a.other} | difference | combined 95 % "
          f"uncertainty | difference / uncertainty |")
    print("| --- | --- | --- | --- | --- | --- |")
    scale = {"surface_angle_rad": (1.0, "rad"), "period_s": (1.0, "s"),
             "drift_m": (1e3, "mm"), "displacement_m": (1e3, "mm")}
    for name, (k, unit) in scale.items():
        r, o = ref[name], oth[name]
        # the angle's block standard error -> a 95 % half-width (t, 4 dof: 2.78)
        f = 2.776 if name == "surface_angle_rad" else 1.0
        ur, uo = f * r["uncertainty"], f * o["uncertainty"]
        comb = math.hypot(ur, uo)
        diff = o["value"] - r["value"]
        n = f" ({r.get('count')} / {o.get('count')} circulations)" if name != \
            "surface_angle_rad" else ""
        print(f"| {name}{n} | {k * r['value']:.4g} +- {k * ur:.2g} {unit} | "
              f"{k * o['value']:.4g} +- {k * uo:.2g} {unit} | {k * diff:+.3g} {unit} | "
              f"{k * comb:.2g} {unit} | {abs(diff) / comb if comb > 0 else math.nan:.2f} |")
    wr = 1 / (ref["dt_s"] * ref["steps_per_s"])
    wo = 1 / (oth["dt_s"] * oth["steps_per_s"])
    print(f"wall seconds per simulated second (median steps/s of the rotation, same machine, "
          f"same time): {a.reference} {wr:.4g}, {a.other} {wo:.4g}: {wr / wo:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
