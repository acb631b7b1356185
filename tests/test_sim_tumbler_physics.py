"""Physics of small tumbler scenes on the real engine (sim.engine).

A 0.03 m sphere, 30 % full of 3 mm beads (about 1,430), t_c = 5e-4 s and
dt = 2e-5 s (t_c / 25, within the scene's t_c / 10 limit), 15 rpm, 1.5 s of
rotation; smooth and 3 mm rough walls. Checked:

- the deep bed turns as a solid body: below the axis, within two diameters of
  the wall, the particles' azimuthal speed is within 10 % of omega rho with the
  rough wall; with the smooth wall the bed slips (the particles touching it
  roll, without rolling resistance) and turns at 0.7 to 1 of omega rho;
- no particle ever leaves the tumbler (every snapshot);
- the free-surface angle becomes steady, and roughness changes it at most by
  the smooth wall's slip (the paper's Fig. 15: roughness does not change the
  angle of repose; here the smooth-wall bed slips and its angle is lower by up
  to SLIP_LOWERING_MAX_DEG), both within tolerances taken from the angle's own
  scatter (see :func:`_mean_and_standard_error`);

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
SEED = int(os.environ.get("TUMBLERLAB_PHYSICS_SEED", "3"))

#: Why t_c = 0.5 ms. The beads start at random all over the sphere and fall together; the
#: first to land at the bottom are struck by the column falling behind them after about
#: 0.07 s (at g t ~ 0.7 m/s), so the largest overlap of the whole run comes in the first
#: tenth of a second of settling. A linear contact's peak overlap scales with
#: v t_c / pi: at t_c = 1 ms it reached 10.3 % of d at seed 4, past the engine's 10 % guard
#: (MAX_OVERLAP_RATIO). At t_c = 0.5 ms (a stiffer contact, resolved by 25 steps per
#: contact where the scene's limit asks for 10) the peak over the settling, sampled
#: every 5 steps, was 3.9 to 4.6 % for seeds 1 to 8 with both walls on this machine
#: (Intel Xeon, AVX-512), and the same with NUMBA_CPU_NAME=generic (smooth, seeds 1 to 6):
#: a factor 2.2 below the guard for every seed. The step stays 2e-5 s, so the runs cost
#: what they cost at t_c = 1 ms.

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
collision_time_s = 0.0005
[time]
time_step_s = 2e-5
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
    # the largest overlap of the whole rotation (diagnostics every 0.01 s), an extreme value
    # of one realisation, measured 0.011 and 0.010 (smooth, seeds 3 and 5), 0.018 and
    # 0.013 (rough, seeds 3 and 5) at t_c = 0.5 ms; 0.04 leaves a margin of 2.2 for
    # another realisation and is far below the engine's 10 % guard
    assert diag["max_overlap_ratio"].max() < 0.04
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


#: Largest systematic lowering of the smooth wall's angle against the rough wall's [deg].
#: The smooth wall lets the bed slip (its outer layer turns at 0.9 of omega rho, see
#: test_deep_bed_turns_as_a_solid_body), which lowers the surface angle in a tumbler only
#: 10 beads in radius; the paper's Fig. 15 (no effect of roughness) is for a tumbler 35
#: beads in radius. Measured rough - smooth: 1.57 +- 0.59 and 1.42 +- 0.81 deg (t_c = 1 ms,
#: seeds 3 and 5), 2.18 +- 0.42 and 2.23 +- 0.62 deg (t_c = 0.5 ms, seeds 3 and 5).
SLIP_LOWERING_MAX_DEG = 3.0


def test_surface_angle_steady_and_nearly_independent_of_roughness(runs):
    """Steady: the angle's mean over the first and the second half of the late window
    (t >= 0.75 s) agree within ANGLE_SIGMAS standard errors of their difference. Nearly
    independent of roughness (Fig. 15 of the paper, less the smooth wall's slip): the
    rough wall's late mean minus the smooth wall's lies between -ANGLE_SIGMAS and
    SLIP_LOWERING_MAX_DEG + ANGLE_SIGMAS standard errors of the difference; a smooth
    wall steeper than the rough one, or lower by more than the slip explains, fails.
    Measured at t_c = 0.5 ms, seed 3: smooth 30.61 +- 0.30 deg, rough 32.79 +- 0.29 deg,
    difference 2.18 deg, allowed [-1.67, 4.67] deg; seed 5: smooth 30.35 +- 0.29, rough
    32.58 +- 0.55, difference 2.23 deg, allowed [-2.49, 5.49] deg. The engine's steady
    detector (``steady_time_s``) is not asserted: the smooth wall's kinetic energy swings
    by a factor 2 with the avalanches, so whether its 20 % criterion fires within 1.5 s
    depends on the realisation (at t_c = 1 ms it did not on an AMD EPYC, nor with the
    generic CPU)."""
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
    tol = ANGLE_SIGMAS * math.hypot(ses, ser)
    shown = (math.degrees(ms), math.degrees(mr), math.degrees(tol))
    assert mr - ms > -tol, shown                      # the smooth wall is not steeper
    assert mr - ms < math.radians(SLIP_LOWERING_MAX_DEG) + tol, shown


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
    # bit-identity needs no large bed: 4 mm beads filling 20 % (about 400, a quarter of the
    # physics scenes' particles) keep the run short
    text = (SMALL.format(seed=SEED, wall="smooth", dw=0.0, duration=0.3)
            .replace("fill_fraction = 0.3", "fill_fraction = 0.2")
            .replace("[bed]\ndiameter_m = 0.003", "[bed]\ndiameter_m = 0.004"))
    assert "diameter_m = 0.004\n[contact]" in text
    scene.write_text(text + "\n[checkpoint]\ninterval_wall_s = 0.5\n")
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
