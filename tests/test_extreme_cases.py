"""Extreme cases of issue 8, each with its stated expected outcome.

Every case either runs stably within a stated tolerance or is refused at once
with a message naming the limit. Engines here are one or two particles, and
the two tumbler runs are a few dozen particles for 0.3 s, so the file runs in
seconds.
"""

import math

import numpy as np
import pytest

from sim.contact import ContactLaw
from sim.engine import Engine, InstabilityError
from sim.scene import parse_scene
from sim.walls import PlaneWall, SphereWall
from tumblerlab.errors import ConfigError
from tumblerlab.frame import rpm_to_rad_s
from sim.collision_probe import probe_binary_collision

G = 9.81


def _scene(extra=""):
    return parse_scene(extra, "<extreme>")


# ------------------------------------------------------------------ collision time

@pytest.mark.parametrize("t_c", [1e-6, 1e-5, 1e-4, 1e-3])
def test_collision_time_1e6_to_1e3_runs_within_tolerance(t_c):
    """dt = t_c/50: restitution and contact time within 0.05 % whatever t_c (scale-free law)."""
    p = probe_binary_collision(t_c, 0.87, t_c / 50)
    assert abs(p.restitution_rel_error) < 5e-4
    assert abs(p.contact_time_rel_error) < 5e-4
    scene = _scene(f"[contact]\ncollision_time_s = {t_c!r}\n")
    assert scene.dt_s == pytest.approx(t_c / 50)


def test_too_soft_contact_stops_naming_the_overlap_limit():
    """t_c = 10 ms at 1 m/s: the overlap would reach 160 % of d; the run stops at 10 %."""
    law = ContactLaw(t_c_s=1e-2, restitution=0.87, mu_particle=0.0, mu_wall=0.0)
    pos = [[0.0, -1.01e-3, 0.0], [0.0, 1.01e-3, 0.0]]
    vel = [[0.0, 0.5, 0.0], [0.0, -0.5, 0.0]]
    eng = Engine(pos, vel, 1e-3, 1308.0, law, 1e-2 / 50, gravity_m_s2=(0, 0, 0),
                 threads=1, check_interval=1)
    with pytest.raises(InstabilityError, match=r"overlap of .* \(limit 10 %\)"):
        eng.run(50)


# ------------------------------------------------------------------ restitution

@pytest.mark.parametrize("e, abs_tol", [(0.01, 2e-3), (0.999, 1e-3), (1.0, 1e-3)])
def test_restitution_extremes_run_within_tolerance(e, abs_tol):
    """dt = t_c/50, worst over the contact's start phase: e within 0.002 at e = 0.01
    (measured 0.0014, i.e. 13 % relative: strong damping is resolved by few steps),
    within 0.001 at 0.999 and 1; the elastic energy balance within 1e-4 (measured 3e-5)."""
    p = probe_binary_collision(1e-4, e, 1e-4 / 50)
    assert p.restitution_worst_rel_error * e < abs_tol
    assert p.contact_time_worst_rel_error < 5e-3
    assert p.energy_worst_rel_error < 1e-4


@pytest.mark.parametrize("e", [0.005, 1.01, 0.0])
def test_restitution_outside_range_is_refused(e):
    with pytest.raises(ConfigError, match=r"restitution = .*\[0.01, 1\]"):
        _scene(f"[contact]\nrestitution = {e!r}\n")


# ------------------------------------------------------------------ friction

def _incline_speed(mu, slope_rad, duration_s=0.02):
    """Speed [m/s] down a plane after ``duration_s`` from rest (gravity tilted by the slope)."""
    law = ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=mu, mu_wall=mu)
    r = 1e-3
    g = (0.0, -G * math.sin(slope_rad), -G * math.cos(slope_rad))
    eng = Engine([[0.0, 0.0, r]], [[0.0, 0.0, 0.0]], r, 1308.0, law, 1e-4 / 50,
                 gravity_m_s2=g, walls=(PlaneWall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),),
                 threads=1)
    eng.run(int(round(duration_s / eng.dt_s)))
    return -eng.velocities_m_s[0, 1], eng.time_s


def test_frictionless_sphere_slides_at_g_sin_theta():
    """mu = 0: a sphere slides down a 30 deg plane at g sin(theta) t (within 0.5 %)."""
    v, t = _incline_speed(0.0, math.radians(30))
    assert v == pytest.approx(G * 0.5 * t, rel=5e-3)


def test_friction_10_sphere_rolls_at_five_sevenths():
    """mu = 10: the sphere rolls without slipping, v = 5/7 g sin(theta) t (within 1 %)."""
    v, t = _incline_speed(10.0, math.radians(30))
    assert v == pytest.approx(5.0 / 7.0 * G * 0.5 * t, rel=1e-2)


def test_friction_above_10_is_refused():
    with pytest.raises(ConfigError, match=r"mu_particle = 10.5: expected a number in \[0, 10\]"):
        _scene("[contact]\nmu_particle = 10.5\n")


# ------------------------------------------------------------------ rotation

def test_half_rpm_is_accepted():
    scene = _scene("[tumbler]\nrpm = 0.5\n")
    assert scene.tumbler.omega_rad_s == pytest.approx(rpm_to_rad_s(0.5))


@pytest.mark.parametrize("froude", [1.0, 2.5])
def test_centrifuging_is_refused_naming_froude(froude):
    """Froude number omega^2 R / g >= 1 is refused (the bed would centrifuge)."""
    omega = math.sqrt(froude * G / 0.07)
    with pytest.raises(ConfigError, match=r"Froude number omega\^2 R / g < 1"):
        _scene(f"[tumbler]\nomega_rad_s = {omega!r}\n")


def test_just_below_centrifuging_is_accepted():
    omega = math.sqrt(0.99 * G / 0.07)
    assert _scene(f"[tumbler]\nomega_rad_s = {omega!r}\n").tumbler.omega_rad_s == omega


# ------------------------------------------------------------------ fill

TINY = """
seed = 3
[tumbler]
radius_m = {radius}
fill_fraction = {fill}
rpm = {rpm}
[wall]
kind = "rough"
particle_diameter_m = 0.003
[bed]
diameter_m = 0.003
[contact]
collision_time_s = {t_c}
[time]
duration_s = 0.3
[settle]
max_duration_s = 0.15
[output]
diagnostics_interval_s = 0.01
[steady]
window_s = 0.1
[[tracer]]
diameter_m = {tracer}
"""


def _tiny_run(tmp_path, radius=0.012, fill=0.02, rpm=0.5, tracer=0.003, t_c=1e-3):
    from sim.output import read_diagnostics
    from sim.tumbler import run_scene

    scene = parse_scene(TINY.format(radius=radius, fill=fill, rpm=rpm, tracer=tracer,
                                     t_c=t_c), "<tiny>")
    path = tmp_path / "run.h5"
    res = run_scene(scene, path, threads=1, progress=False)
    return res, read_diagnostics(path)


def test_two_percent_fill_at_half_rpm_runs(tmp_path):
    """Fill 2 % (5 beads) at 0.5 rpm: finishes, overlaps below 5 %, the bed stays in."""
    res, diag = _tiny_run(tmp_path)
    assert res.status == "finished"
    assert res.results["n_bed"] == 5
    assert diag["max_overlap_ratio"].max() < 0.05
    assert np.all(np.isfinite(diag["kinetic_energy_j"]))


@pytest.mark.parametrize("fill", [0.9, 0.01])
def test_fill_outside_range_is_refused(fill):
    with pytest.raises(ConfigError, match=r"fill_fraction = .*\[0.02, 0.8\]"):
        _scene(f"[tumbler]\nfill_fraction = {fill!r}\n")


def test_fill_that_cannot_be_placed_is_refused_at_once():
    """80 % of a sphere only 8 beads across: placement refuses, naming the fix."""
    from sim.tumbler import initial_bed

    scene = _scene("[tumbler]\nradius_m = 0.012\nfill_fraction = 0.8\n[bed]\ndiameter_m = 0.003\n")
    with pytest.raises(ConfigError, match="lower the fill fraction or the particle size"):
        initial_bed(scene, 1)


# ------------------------------------------------------------------ sizes

def test_tracer_three_times_the_bed_collides_exactly():
    """Size ratio 3 (27 in mass): restitution within 0.05 %, contact 50 +- 1 steps."""
    t_c, e = 1e-4, 0.87
    law = ContactLaw(t_c_s=t_c, restitution=e, mu_particle=0.0, mu_wall=0.0)
    r1, r2, v = 1e-3, 3e-3, 0.4
    m1, m2 = r1 ** 3, r2 ** 3
    u1, u2 = v * m2 / (m1 + m2), -v * m1 / (m1 + m2)
    gap = 2.5 * v * t_c / 50  # the contact starts half-way through a step
    pos = [[0.0, -(r1 + gap / 2), 0.0], [0.0, r2 + gap / 2, 0.0]]
    eng = Engine(pos, [[0.0, u1, 0.0], [0.0, u2, 0.0]], [r1, r2], 1308.0, law, t_c / 50,
                 gravity_m_s2=(0, 0, 0), threads=1)
    contact_steps = 0
    for _ in range(200):
        eng.run(1)
        p = eng.positions_m
        contact_steps += (r1 + r2 - np.linalg.norm(p[1] - p[0])) > 0
    w = eng.velocities_m_s
    assert (w[1, 1] - w[0, 1]) / v == pytest.approx(e, rel=5e-4)
    assert abs(contact_steps - 50) <= 1


def test_tracer_three_times_the_bed_in_a_tumbler(tmp_path):
    """A 9 mm tracer in 3 mm beads (ratio 3) turns stably: overlaps below 10 %, inside R.

    t_c = 0.4 ms: at 1 ms the beads falling 6 cm onto the wall while the bed settles
    overlap by 11 % of d and the run is stopped (the guard, not the size ratio).
    """
    from tumblerlab.trackfile import read_track

    res, diag = _tiny_run(tmp_path, radius=0.03, fill=0.04, rpm=30.0, tracer=0.009, t_c=4e-4)
    assert res.status == "finished"
    assert diag["max_overlap_ratio"].max() < 0.1
    tr = read_track(tmp_path / "run.h5", "tracer0")
    reach = np.linalg.norm(np.column_stack([tr.data["x"], tr.data["y"], tr.data["z"]]),
                           axis=1) + 0.0045
    assert reach.max() < 0.03 * 1.01


@pytest.mark.parametrize("d_w, radius", [(0.25e-3, 0.01), (6e-3, 0.024)])
def test_wall_particle_diameter_limits_accepted_and_built(d_w, radius):
    """d_w = 0.25 and 6 mm: accepted; the monolayer covers the sphere without overlaps."""
    from sim.roughwall import hexagonal_count
    from sim.tumbler import wall_centres

    scene = _scene(f"[tumbler]\nradius_m = {radius!r}\n[bed]\ndiameter_m = 0.002\n"
                   f"[wall]\nkind = \"rough\"\nparticle_diameter_m = {d_w!r}\n")
    centres = wall_centres(scene)
    r = np.linalg.norm(centres, axis=1)
    assert np.allclose(r, radius + d_w / 2, rtol=1e-9)
    n_hex = hexagonal_count(radius, d_w)
    assert 0.8 * n_hex < len(centres) <= 1.05 * n_hex
    from scipy.spatial import cKDTree

    nearest, _ = cKDTree(centres).query(centres, k=2)
    assert nearest[:, 1].min() >= d_w * (1 - 1e-9)


@pytest.mark.parametrize("d_w", [0.2e-3, 6.5e-3])
def test_wall_particle_diameter_outside_limits_is_refused(d_w):
    with pytest.raises(ConfigError, match=r"particle_diameter_m"):
        _scene(f"[wall]\nkind = \"rough\"\nparticle_diameter_m = {d_w!r}\n")


# ------------------------------------------------------------------ time step

def test_time_step_at_the_limit_runs_within_one_percent():
    """dt = t_c/10 (the scene's limit): accepted; restitution within 1 % (measured 0.74 %)."""
    scene = _scene("[time]\ntime_step_s = 1e-5\n")
    assert scene.dt_s == 1e-5
    p = probe_binary_collision(1e-4, 0.87, 1e-5)
    assert abs(p.restitution_rel_error) < 1e-2
    assert abs(p.contact_time_rel_error) < 1e-2


def test_time_step_beyond_the_limit_is_refused():
    with pytest.raises(ConfigError, match=r"at most collision_time_s / 10"):
        _scene("[time]\ntime_step_s = 1.01e-5\n")


def test_engine_allows_up_to_t_c_over_5_explicitly_and_refuses_beyond():
    """The engine API is the explicit way past t_c/10: t_c/5 runs (restitution within 4 %)."""
    p = probe_binary_collision(1e-4, 0.87, 1e-4 / 5)
    assert abs(p.restitution_rel_error) < 4e-2
    law = ContactLaw(t_c_s=1e-4)
    with pytest.raises(ConfigError, match=r"t_c/5"):
        Engine([[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], 1e-3, 1000.0, law, 1.01e-4 / 5)


# ------------------------------------------------------------------ one and none

def test_single_particle_bounces_with_energy_conserved():
    """One elastic frictionless sphere bouncing in a sphere: energy within 1e-4 of m g R."""
    law = ContactLaw(t_c_s=1e-4, restitution=1.0, mu_particle=0.0, mu_wall=0.0)
    eng = Engine([[0.0, 0.002, 0.0]], [[0.0, 0.0, 0.0]], 1e-3, 1308.0, law, 1e-4 / 50,
                 walls=(SphereWall(0.01),), threads=1)

    def energy():
        return eng.kinetic_energy_j() + eng.potential_energy_j() + eng.elastic_energy_j()

    e0 = energy()
    scale = float(eng.masses_kg[0]) * G * 0.01
    eng.run(50_000)  # 0.1 s: two bounces
    assert abs(energy() - e0) < 1e-4 * scale
    assert np.linalg.norm(eng.positions_m[0]) < 0.01


def test_empty_tumbler_is_refused():
    with pytest.raises(ConfigError, match=r"N >= 1"):
        Engine(np.empty((0, 3)), np.empty((0, 3)), 1e-3, 1000.0, ContactLaw(), 1e-6)
    with pytest.raises(ConfigError, match=r"fill_fraction = 0.0"):
        _scene("[tumbler]\nfill_fraction = 0.0\n")


# ------------------------------------------------------------------ guards in a run

def _pair(v_m_s=0.1, gap_m=1e-4):
    law = ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=0.0, mu_wall=0.0)
    pos = [[0.0, -(1e-3 + gap_m / 2), 0.0], [0.0, 1e-3 + gap_m / 2, 0.0]]
    vel = [[0.0, v_m_s, 0.0], [0.0, -v_m_s, 0.0]]
    return Engine(pos, vel, 1e-3, 1308.0, law, 2e-6, gravity_m_s2=(0, 0, 0), threads=1,
                  check_interval=10)


def test_nan_stops_the_run_naming_the_particle():
    eng = _pair()
    eng._vel[1, 0] = math.nan  # inject the fault a bad kernel would produce
    with pytest.raises(InstabilityError, match=r"non-finite position or velocity of particle"):
        eng.run(20)


def test_runaway_speed_stops_the_run():
    eng = _pair(v_m_s=20.0, gap_m=1.0)  # 40 um per step: beyond a tenth of d = 2 mm? no: 1/50
    eng._vel[0, 1] = 200.0
    with pytest.raises(InstabilityError, match=r"runaway speed"):
        eng.run(20)


def test_overlap_above_ten_percent_stops_the_run():
    eng = _pair(v_m_s=0.0, gap_m=-0.3e-3)  # start 15 % overlapped
    with pytest.raises(InstabilityError, match=r"overlap of 1[0-9]\.[0-9] %"):
        eng.run(20)


def test_blow_up_in_a_run_stops_with_message_and_checkpoint(tmp_path):
    """t_c = 5 ms: the settling beads overlap beyond 10 %; the run stops naming the limit,
    the output keeps why, and the checkpoint holds the last good state."""
    from sim.checkpoint import load_checkpoint
    from sim.output import read_results
    from sim.tumbler import run_scene

    scene = parse_scene(TINY.format(radius=0.012, fill=0.3, rpm=30.0, tracer=0.003,
                                    t_c=5e-3), "<soft>")
    path = tmp_path / "run.h5"
    with pytest.raises(InstabilityError) as exc:
        run_scene(scene, path, threads=1, progress=False)
    msg = str(exc.value)
    assert "limit 10 %" in msg and "checkpoint" in msg and str(path) in msg
    assert "limit 10 %" in read_results(path)["stopped_by"]
    state, loop = load_checkpoint(str(path) + ".checkpoint")
    assert loop.phase == "settle"
    assert np.all(np.isfinite(state["pos"])) and np.all(np.isfinite(state["vel"]))


def test_every_run_carries_its_error_estimate(tmp_path):
    """The results of a finished run: probe at its dt, observed order, overlap, wall, rate."""
    from sim.output import read_results

    res, diag = _tiny_run(tmp_path)
    est = read_results(tmp_path / "run.h5")["error_estimate"]
    assert est["dt_over_t_c"] == pytest.approx(1 / 50)
    assert abs(est["probe"]["restitution_rel_error"]) < 5e-4
    assert 1.8 < est["observed_order"] < 2.2
    assert est["max_overlap_ratio"] == pytest.approx(diag["max_overlap_ratio"].max())
    assert est["wall_s"] > 0 and est["steps_per_s"] > 0
    assert est["steps"] == round((0.3 + res.results["settle"]["duration_s"]) * 50 / 1e-3)


def test_strong_damping_tightens_the_time_step_limit():
    """e = 0.01: dt = t_c/10 would give e = 0.40; the scene refuses dt above
    t_c / (8 |ln e|) = t_c/36.8 and accepts the default t_c/50."""
    with pytest.raises(ConfigError, match=r"8 \|ln e\|"):
        _scene("[contact]\nrestitution = 0.01\n[time]\ntime_step_s = 5e-6\n")
    assert _scene("[contact]\nrestitution = 0.01\n").dt_s == pytest.approx(2e-6)
    assert _scene("[contact]\nrestitution = 0.3\n[time]\ntime_step_s = 1e-5\n").dt_s == 1e-5
    p = probe_binary_collision(1e-4, 0.01, 1e-4 / 10)
    assert p.restitution_measured > 0.3  # what the refusal prevents


def test_large_time_step_only_when_explicitly_allowed():
    """[time] allow_large_time_step = true: up to t_c/5 (the engine's limit), not beyond."""
    scene = _scene("[time]\ntime_step_s = 1.25e-5\nallow_large_time_step = true\n")
    assert scene.dt_s == 1.25e-5
    with pytest.raises(ConfigError, match=r"collision_time_s / 5"):
        _scene("[time]\ntime_step_s = 2.5e-5\nallow_large_time_step = true\n")
