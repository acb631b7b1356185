"""Engine against closed-form collisions (issue 3, verification 1-5).

Every test uses dt = t_c / 50 and states its tolerance.
"""

import math

import numpy as np
import pytest

from sim.contact import ContactLaw, oblique_wall_rebound
from sim.engine import Engine
from sim.walls import PlaneWall, SphereWall

NO_GRAVITY = (0.0, 0.0, 0.0)


def _mass(r, rho):
    return 4.0 / 3.0 * math.pi * r ** 3 * rho


def _crossing(t0, d0, t1, d1):
    """Time where the overlap crosses zero between two samples (linear interpolation)."""
    return t0 + (t1 - t0) * (-d0) / (d1 - d0)


def _measure_normal(eng, overlap, rel_normal_velocity, max_steps=400):
    """Step one at a time through a single contact; restitution and duration."""
    v_before = rel_normal_velocity(eng)
    times, overlaps = [eng.time_s], [overlap(eng)]
    started = False
    for _ in range(max_steps):
        eng.run(1)
        times.append(eng.time_s)
        overlaps.append(overlap(eng))
        if overlaps[-1] > 0:
            started = True
        elif started:
            break
    else:
        raise AssertionError("the contact did not end")
    d = np.array(overlaps)
    t = np.array(times)
    k_in = int(np.argmax(d > 0))
    k_out = len(d) - 1
    t_in = _crossing(t[k_in - 1], d[k_in - 1], t[k_in], d[k_in])
    t_out = _crossing(t[k_out - 1], d[k_out - 1], t[k_out], d[k_out])
    return -rel_normal_velocity(eng) / v_before, t_out - t_in


@pytest.mark.parametrize("e", [0.1, 0.5, 0.87, 0.99])
@pytest.mark.parametrize("r2, rho2", [(1e-3, 1300.0), (1.5e-3, 1300.0), (3e-3, 2500.0)])
def test_binary_normal_collision_restitution_and_duration(e, r2, rho2):
    """Tolerance: restitution within 0.5 % of e, duration within 2 % of t_c."""
    t_c = 1e-4
    law = ContactLaw(t_c_s=t_c, restitution=e, mu_particle=0.5, mu_wall=0.5)
    r1, rho1, v = 1e-3, 1300.0, 0.4
    m1, m2 = _mass(r1, rho1), _mass(r2, rho2)
    # centre-of-mass frame, a gap of a few steps of travel
    gap = 3.3 * v * t_c / 50 * (1 + m1 / m2)
    eng = Engine([[0.0, 0.0, 0.0], [r1 + r2 + gap, 1e-12, 0.0]],
                 [[v, 0.0, 0.0], [-v * m1 / m2, 0.0, 0.0]], [r1, r2], [rho1, rho2], law,
                 t_c / 50, gravity_m_s2=NO_GRAVITY, threads=1)

    def overlap(en):
        x = en.positions_m
        return r1 + r2 - np.linalg.norm(x[1] - x[0])

    def rel_v(en):
        x, u = en.positions_m, en.velocities_m_s
        n = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
        return float(np.dot(u[0] - u[1], n))

    e_meas, duration = _measure_normal(eng, overlap, rel_v)
    assert e_meas == pytest.approx(e, rel=5e-3)
    assert duration == pytest.approx(t_c, rel=2e-2)


@pytest.mark.parametrize("e", [0.1, 0.5, 0.87, 0.99])
@pytest.mark.parametrize("wall", ["plane", "sphere"])
def test_normal_impact_on_a_wall(e, wall):
    """Tolerance: restitution within 0.5 % of e, duration within 2 % of t_c."""
    t_c = 1e-4
    law = ContactLaw(t_c_s=t_c, restitution=e, mu_particle=0.5, mu_wall=0.5)
    r, v = 2e-3, 0.6
    gap = 3.3 * v * t_c / 50
    if wall == "plane":
        walls = [PlaneWall([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])]
        x0 = [0.0, 0.0, r + gap]

        def overlap(en):
            return r - en.positions_m[0, 2]
    else:
        radius = 0.07
        walls = [SphereWall(radius, omega_rad_s=1.5)]
        x0 = [0.0, 0.0, -(radius - r - gap)]

        def overlap(en):
            return np.linalg.norm(en.positions_m[0]) + r - radius

    eng = Engine([x0], [[0.0, 0.0, -v]], r, 1308.0, law, t_c / 50, gravity_m_s2=NO_GRAVITY,
                 walls=walls, threads=1)
    e_meas, duration = _measure_normal(eng, overlap, lambda en: float(-en.velocities_m_s[0, 2]))
    assert e_meas == pytest.approx(e, rel=5e-3)
    assert duration == pytest.approx(t_c, rel=2e-2)


def _oblique(law, r, v_n, v_t):
    eng = Engine([[0.0, 0.0, r + 2 * v_n * law.t_c_s / 50]], [[v_t, 0.0, -v_n]], r, 2500.0, law,
                 law.t_c_s / 50, gravity_m_s2=NO_GRAVITY,
                 walls=[PlaneWall([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])], threads=1)
    eng.run(120)
    assert eng.positions_m[0, 2] > r and eng.velocities_m_s[0, 2] > 0  # contact over
    # the rolling sense for motion along +x on a floor of normal +z is n x t = +y
    return eng.velocities_m_s[0, 0], eng.angular_velocities_rad_s[0, 1]


@pytest.mark.parametrize("e, mu, tan_theta_over_limit", [(0.87, 0.3, 1.05), (0.99, 0.1, 2.0),
                                                          (0.87, 0.1, 4.0)])
def test_oblique_impact_gross_sliding(e, mu, tan_theta_over_limit):
    """Chung & Ooi (2011) test 4, sliding regime: v_t' and spin within 1 %."""
    law = ContactLaw(t_c_s=1e-4, restitution=e, mu_particle=mu, mu_wall=mu)
    r, v_n = 5e-3, 0.5
    v_t = tan_theta_over_limit * 3.5 * mu * (1 + e) * v_n
    vt_expected, spin_expected, regime = oblique_wall_rebound(law, v_n, v_t, r)
    assert regime == "sliding"
    vt, spin = _oblique(law, r, v_n, v_t)
    assert vt == pytest.approx(vt_expected, rel=1e-2)
    assert spin == pytest.approx(spin_expected, rel=1e-2)


@pytest.mark.parametrize("e", [0.87, 0.99])
def test_oblique_impact_sticking_follows_the_tangential_spring(e):
    """Below the sliding limit the contact sticks: v_t' and spin within 1 % of the spring result."""
    law = ContactLaw(t_c_s=1e-4, restitution=e, mu_particle=0.5, mu_wall=0.5)
    r, v_n = 5e-3, 0.5
    v_t = 0.3 * v_n
    vt_expected, spin_expected, regime = oblique_wall_rebound(law, v_n, v_t, r)
    assert regime == "sticking"
    vt, spin = _oblique(law, r, v_n, v_t)
    # the contact point's tangential velocity is reversed: v_t' ~ 3/7 v_t, spin ~ 10/7 v_t / R
    assert vt == pytest.approx(vt_expected, rel=1e-2)
    assert spin == pytest.approx(spin_expected, rel=1e-2)
    assert vt == pytest.approx(3 / 7 * v_t, rel=2e-2)


def test_slip_to_roll_on_a_plane():
    """MFiX DEM04: rolling starts at 2 u0 / (7 mu g) and ends at 5 u0 / 7, both within 1 %."""
    g, mu, u0, r = 9.81, 0.4, 0.3, 2e-3
    law = ContactLaw(t_c_s=1e-4, restitution=0.8, mu_particle=mu, mu_wall=mu)
    rho = 2500.0
    delta_eq = g / law.stiffness_per_mass  # static overlap m g / k_n
    eng = Engine([[0.0, 0.0, r - delta_eq]], [[u0, 0.0, 0.0]], r, rho, law, law.t_c_s / 50,
                 gravity_m_s2=(0.0, 0.0, -g), walls=[PlaneWall([0, 0, 0], [0, 0, 1])], threads=1)
    t_roll = 2 * u0 / (7 * mu * g)
    chunk = 10
    times, slip, speed = [], [], []
    while eng.time_s < 1.3 * t_roll:
        eng.run(chunk)
        v = eng.velocities_m_s[0]
        w = eng.angular_velocities_rad_s[0]
        times.append(eng.time_s)
        slip.append(v[0] - r * w[1])  # contact point velocity: v + w x (-r z_hat)
        speed.append(v[0])
    slip = np.array(slip)
    k = int(np.argmax(slip <= 0.0))
    assert k > 0
    t_stick = _crossing(times[k - 1], slip[k - 1], times[k], slip[k])
    assert t_stick == pytest.approx(t_roll, rel=1e-2)
    final = np.mean(np.array(speed)[np.array(times) > 1.1 * t_roll])
    assert final == pytest.approx(5 * u0 / 7, rel=1e-2)


def test_bouncing_ball_apex_heights():
    """MFiX DEM02: apex heights h_k = (h0 - r) e^(2k) + r within 1 % for k <= 5."""
    g, e, r, h0 = 9.81, 0.9, 5e-3, 0.025
    law = ContactLaw(t_c_s=1e-4, restitution=e, mu_particle=0.3, mu_wall=0.3)
    eng = Engine([[0.0, 0.0, h0]], [[0.0, 0.0, 0.0]], r, 2500.0, law, law.t_c_s / 50,
                 gravity_m_s2=(0.0, 0.0, -g), walls=[PlaneWall([0, 0, 0], [0, 0, 1])], threads=1)
    apexes = []
    was_up = False
    while len(apexes) < 5:
        eng.run(200)
        z, vz = eng.positions_m[0, 2], eng.velocities_m_s[0, 2]
        up = vz > 0 and z > r
        if up and not was_up:
            apexes.append(z + vz * vz / (2 * g))  # ballistic apex of this flight
        was_up = up
        assert eng.time_s < 2.0
    k = np.arange(1, 6)
    expected = (h0 - r) * e ** (2 * k) + r
    np.testing.assert_allclose(apexes, expected, rtol=1e-2)
