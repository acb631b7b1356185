"""Physics of small tumbler scenes on the real engine (sim.engine).

A 0.03 m sphere, 30 % full of 3 mm beads (about 1,430), t_c = 1e-3 s so that
dt = 2e-5 s, 15 rpm, 1.5 s of rotation; smooth and 3 mm rough walls. Checked:

- the deep bed turns as a solid body: below the axis, within two diameters of
  the wall, the particles' azimuthal speed is within 10 % of omega rho with the
  rough wall; with the smooth wall the bed slips (the particles touching it
  roll, without rolling resistance) and turns at 0.7 to 1 of omega rho;
- no particle ever leaves the tumbler (every snapshot);
- the free-surface angle becomes steady, and is the same for smooth and rough
  walls (the paper's Fig. 15: roughness does not change the angle of repose),
  both within tolerances taken from the angle's own scatter (see
  :func:`_mean_and_standard_error`);

A DEM run is chaotic: another CPU (another compiled code path, e.g. AMD
against Intel, or ``NUMBA_CPU_NAME=generic`` as ``.ci/run`` runs this file a
second time) gives another realisation of the same flow. So nothing here
asserts one realisation's exact outcome (when the engine's steady detector
fires, how large the single largest overlap is); every bound is a statistic
with its margin stated, and bit-identity is asserted only within one machine
(the resume test).
- the resumed run reproduces the uninterrupted tracer path bit for bit
  (through the ``tumbler sim`` command, SIGINT and ``--resume``).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from sim.output import read_diagnostics, read_results
from sim.scene import parse_scene
from sim.tumbler import run_scene
from tumblerlab.frame import angle_from_below_axis
from tumblerlab.trackfile import read_track

#: Seed of the scenes. ``.ci/run``'s second run sets ``TUMBLERLAB_PHYSICS_SEED=5`` (with the
#: generic CPU) so that every bound here is checked on a second realisation of the flow.
#: Measured: seed 3 smooth 30.27 +- 0.44, rough 31.84 +- 0.39 deg; seed 5 smooth
#: 30.27 +- 0.65, rough 31.69 +- 0.48 deg. Seed 4 is stopped by the engine's 10 % overlap
#: guard while the bed settles (10.3 % at t_c = 1 ms): this scene's contacts are soft.
SEED = int(os.environ.get("TUMBLERLAB_PHYSICS_SEED", "3"))

SMALL = """
seed = {seed}
title = "small {wall}"
[tumbler]
radius_m = 0.03
fill_fraction = 0.3
rpm = 15.0
[wall]
kind = "{wall}"
particle_diameter_m = {dw}
[bed]
diameter_m = 0.003
[contact]
collision_time_s = 0.001
[time]
duration_s = {duration}
[settle]
rms_speed_m_s = 0.01
max_duration_s = 1.0
[steady]
window_s = 0.25
ke_rel_tol = 0.2
angle_tol_rad = 0.035
[output]
tracer_interval_s = 0.01
diagnostics_interval_s = 0.01
snapshot_interval_s = 0.25
bed_track_fraction = 0.05
bed_track_interval_s = 0.05
[[tracer]]
diameter_m = 0.004
"""


R = 0.03
D_BED = 0.003


def small_scene(wall, duration=1.5):
    dw = D_BED if wall == "rough" else 0.0
    return parse_scene(SMALL.format(seed=SEED, wall=wall, dw=dw, duration=duration),
                       f"small-{wall}.toml")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for wall in ("smooth", "rough"):
        path = tmp_path_factory.mktemp(wall) / "run.h5"
        result = run_scene(small_scene(wall), path, progress=False, threads=1)
        out[wall] = (path, result)
    return out


def _snapshots(path):
    with h5py.File(path, "r") as f:
        s = f["sim"]["snapshots"]
        return (s["t_s"][()], s["positions_m"][()], s["velocities_m_s"][()],
                f["sim"]["particles"]["radii_m"][()], f["sim"]["particles"]["is_tracer"][()])


@pytest.mark.parametrize("wall", ["smooth", "rough"])
def test_no_particle_leaves_the_tumbler(runs, wall):
    path, result = runs[wall]
    assert result.status == "finished"
    t, p, v, r, _ = _snapshots(path)
    reach = np.linalg.norm(p, axis=2) + r[None, :]
    # smooth: the wall overlap stays a small fraction of a diameter; rough: a bed particle
    # may nestle between wall particles (beyond R) but never crosses their centres' sphere
    limit = R + 0.02 * D_BED if wall == "smooth" else R + D_BED / 2
    assert reach.max() <= limit
    if wall == "rough":
        assert np.linalg.norm(p, axis=2).max() < R
    diag = read_diagnostics(path)
    # soft test contacts (t_c = 1 ms): the largest overlap of the whole rotation, an extreme
    # value of one realisation, measured 0.030 (smooth) and 0.047 (rough); 0.075 leaves
    # a margin of 1.6 for another realisation and stays below the engine's 10 % guard
    assert diag["max_overlap_ratio"].max() < 0.075
    tr = read_track(path, "tracer0").data
    assert np.all(np.linalg.norm(tr[["x", "y", "z"]].to_numpy(), axis=1) < R)


def _azimuthal_speed_ratio(path, rho_lo, rho_hi, t_from=0.75):
    """Median of v_phi / (omega rho) below the axis (|angle| < 30 deg) in a band of rho."""
    t, p, v, r, is_tracer = _snapshots(path)
    omega = 15 * 2 * math.pi / 60
    ratios = []
    for k in np.nonzero(t >= t_from)[0]:
        rho = np.hypot(p[k, :, 1], p[k, :, 2])
        sel = (rho > rho_lo) & (rho <= rho_hi) & ~is_tracer.astype(bool) & \
            (np.abs(angle_from_below_axis(p[k])) < math.radians(30))
        v_phi = (-v[k, sel, 1] * p[k, sel, 2] + v[k, sel, 2] * p[k, sel, 1]) / rho[sel]
        ratios.append(np.median(v_phi / (omega * rho[sel])))
    assert len(ratios) >= 3
    return float(np.median(ratios))


def test_deep_bed_turns_as_a_solid_body(runs):
    outer = (R - 1.5 * D_BED, R)
    second = (R - 3 * D_BED, R - 1.5 * D_BED)
    rough_outer = _azimuthal_speed_ratio(runs["rough"][0], *outer)
    rough_second = _azimuthal_speed_ratio(runs["rough"][0], *second)
    assert rough_outer == pytest.approx(1.0, abs=0.10)
    assert rough_second == pytest.approx(1.0, abs=0.15)
    smooth_outer = _azimuthal_speed_ratio(runs["smooth"][0], *outer)
    assert 0.7 < smooth_outer <= 1.05
    # the rough wall drags the bed at least as well as the smooth one
    assert rough_outer >= smooth_outer - 0.02


def _mean_and_standard_error(values):
    """Mean of a correlated time series and its standard error.

    The surface angle swings with the avalanches (about 1 degree rms, a period near
    0.4 s, samples every 0.01 s), so its samples are far from independent: the variance of
    the mean is ``var / n * g`` with ``g = 1 + 2 * sum(rho_k)``, the autocorrelations
    summed up to their first zero (leaving out the negative lobes of the oscillation
    errs on the large side). Measured g = 11 to 12 here: about 7 independent samples in
    the 0.75 s window.
    """
    x = np.asarray(values, float)
    d = x - x.mean()
    n, var = len(d), float(np.mean(d * d))
    g = 1.0
    for k in range(1, n // 3):
        rho = float(np.dot(d[:-k], d[k:])) / (n * var)
        if rho <= 0:
            break
        g += 2 * rho
    return float(x.mean()), math.sqrt(var / n * g)


#: Tolerance of the angle comparisons in standard errors: a true zero difference exceeds
#: it with probability 6e-5 (normal); a difference of 2.5 standard errors fails.
ANGLE_SIGMAS = 4.0


def test_surface_angle_steady_and_same_for_smooth_and_rough(runs):
    """Steady: the angle's mean over the first and the second half of the late window
    (t >= 0.75 s) agree within ANGLE_SIGMAS standard errors of their difference. The same:
    the smooth and rough walls' late means agree within ANGLE_SIGMAS standard errors of
    their difference (Fig. 15 of the paper). Measured (seed 3; seed 5 at SEED): smooth
    30.27 +- 0.44 deg, rough 31.84 +- 0.39 deg, difference 1.57 +- 0.59 deg (2.7 SE;
    the smooth wall lets the bed slip, which may lower its angle a little in a tumbler
    only 10 beads in radius), tolerance 2.4 deg. The engine's steady detector
    (``steady_time_s``) is not asserted: the smooth wall's kinetic energy swings by a
    factor 2 with the avalanches, so whether its 20 % criterion fires within 1.5 s
    depends on the realisation (it did not on an AMD EPYC, nor with the generic CPU)."""
    late = {}
    for wall, (path, result) in runs.items():
        diag = read_diagnostics(path)
        angle = diag[diag["t_s"] >= 0.75]["surface_angle_rad"].to_numpy()
        assert len(angle) >= 70, wall
        mean, se = _mean_and_standard_error(angle)
        assert 0 < se < math.radians(1.0), wall          # a real, resolved scatter
        assert math.radians(10) < mean < math.radians(45), wall
        half = len(angle) // 2
        (m1, se1), (m2, se2) = (_mean_and_standard_error(angle[:half]),
                                _mean_and_standard_error(angle[half:]))
        # steady: no trend between the halves beyond their scatter
        assert abs(m1 - m2) < ANGLE_SIGMAS * math.hypot(se1, se2), \
            (wall, math.degrees(m1), math.degrees(m2), math.degrees(math.hypot(se1, se2)))
        late[wall] = (mean, se)
    (ms, ses), (mr, ser) = late["smooth"], late["rough"]
    # Fig. 15 of the paper: the angle of repose does not depend on the roughness
    tol = ANGLE_SIGMAS * math.hypot(ses, ser)
    assert abs(ms - mr) < tol, (math.degrees(ms), math.degrees(mr), math.degrees(tol))


def test_settling_and_fill_reached(runs):
    for wall, (path, result) in runs.items():
        res = read_results(path)
        assert res["settle"]["settled"], wall
        assert res["settle"]["fill_fraction_reached"] == pytest.approx(0.30, abs=0.06)
        assert 0.5 < res["settle"]["packing_fraction_reached"] < 0.7
        if wall == "rough":
            assert res["wall"]["density_ratio"] > 0.85
            assert res["n_wall_particles"] == res["wall"]["count"]


def test_cli_sigint_then_resume_is_bit_identical(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.format(seed=SEED, wall="smooth", dw=0.0, duration=0.3)
                     .replace("[checkpoint]", "") + "\n[checkpoint]\ninterval_wall_s = 0.5\n")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    full = tmp_path / "full.h5"
    cmd = [sys.executable, "-m", "tumblerlab.app.cli", "sim", str(scene), "--threads", "1",
           "--no-progress"]
    subprocess.run(cmd + ["-o", str(full)], check=True, env=env, capture_output=True)
    cut = tmp_path / "cut.h5"
    proc = subprocess.Popen(cmd + ["-o", str(cut)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # wait until the rotation has begun (the checkpoint at its start exists), then interrupt
    ckpt = tmp_path / "cut.h5.checkpoint"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists():
            try:
                with h5py.File(ckpt, "r") as f:
                    if b'"phase": "rotate"' in f["run"]["fields"][()]:
                        break
            except (OSError, KeyError):   # being replaced right now
                pass
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.fail("the run finished before it could be interrupted; lengthen the scene")
    assert proc.returncode == 130, err
    assert "--resume" in out
    subprocess.run(cmd + ["-o", str(cut), "--resume"], check=True, env=env,
                   capture_output=True)
    a = read_track(full, "tracer0").data.to_numpy()
    b = read_track(cut, "tracer0").data.to_numpy()
    assert a.shape == b.shape and np.array_equal(a, b)
