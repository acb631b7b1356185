"""Filling and observables against exact geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sim.fill import (bed_particle_count, draw_diameters, is_settled, mean_particle_volume,
                      measure_fill, place_random)
from sim.observables import SteadyDetector, surface_angle_com, surface_angle_fit
from tumblerlab.errors import ConfigError
from tumblerlab.frame import rotate_about_x
from tumblerlab.sphere import fill_fraction_from_level, fill_level_z, sphere_volume


def test_count_of_the_standard_case():
    n = bed_particle_count(0.07, 0.30, 2e-3, 0.05, 0.60)
    assert n == pytest.approx(0.3 * 0.6 * sphere_volume(0.07) / (math.pi * 8e-9 / 6), rel=0.01)
    assert 61_000 < n < 62_500   # the issue: about 62,000
    assert 7_500 < bed_particle_count(0.07, 0.30, 4e-3, 0.05, 0.60) < 7_800


def test_mean_volume_of_uniform_diameters():
    d = np.random.default_rng(0).uniform(0.95, 1.05, 400_000)
    assert mean_particle_volume(1.0, 0.05) == pytest.approx(np.mean(np.pi * d ** 3 / 6), rel=1e-3)


def test_random_placement_has_no_overlap_and_stays_inside():
    rng = np.random.default_rng(3)
    r = draw_diameters(3000, 2e-3, 0.05, rng) / 2
    r[0] = 1.5e-3
    p = place_random(r, 0.025, rng)
    assert np.all(np.linalg.norm(p, axis=1) + r <= 0.025)
    pairs = cKDTree(p).query_pairs(2 * r.max(), output_type="ndarray")
    gap = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1) - r[pairs].sum(axis=1)
    assert gap.min() > 0
    same = place_random(r, 0.025, np.random.default_rng(3).spawn(1)[0])
    assert not np.array_equal(same, p)
    again = place_random(r, 0.025, np.random.default_rng(99))
    again2 = place_random(r, 0.025, np.random.default_rng(99))
    assert np.array_equal(again, again2)


def test_overfull_placement_is_a_config_error():
    r = np.full(2000, 1e-3)
    with pytest.raises(ConfigError, match="lower the fill"):
        place_random(r, 0.012, np.random.default_rng(0), max_tries_per_particle=50)


def _lattice_bed(radius_m, level_m, d):
    """Simple-cubic spheres of diameter d below a level (packing pi/6 away from walls)."""
    g = np.arange(-radius_m, radius_m, d) + d / 2
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    p = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    keep = (np.linalg.norm(p, axis=1) <= radius_m - d / 2) & (p[:, 2] <= level_m - d / 2)
    return p[keep], np.full(keep.sum(), d / 2)


def test_measure_fill_finds_the_level_of_a_lattice_bed():
    R, d = 0.05, 2e-3
    level = fill_level_z(0.3, R)
    p, r = _lattice_bed(R, level, d)
    rep = measure_fill(p, r, R)
    # slabs include the particle-free rim at the wall, so the bulk value is a little
    # below pi/6, and equal to the bed's mean solid fraction
    solid = np.sum(4 / 3 * np.pi * r ** 3)
    from tumblerlab.sphere import cap_volume
    mean_fraction = solid / cap_volume(level + R, R)
    assert rep.bulk_packing_fraction == pytest.approx(mean_fraction, rel=0.05)
    assert rep.packing_fraction == pytest.approx(mean_fraction, rel=0.05)
    assert rep.surface_z_m == pytest.approx(level, abs=d)
    assert rep.fill_fraction == pytest.approx(fill_fraction_from_level(rep.surface_z_m, R))
    assert rep.fill_fraction == pytest.approx(0.3, abs=0.03)


def test_settling_criterion():
    v = np.full((10, 3), 1e-3)
    assert not is_settled(v, 0.01, 0.1, 0.01)        # before the free-fall time
    assert is_settled(v, 0.2, 0.1, 0.01)
    assert not is_settled(v * 100, 0.2, 0.1, 0.01)


@pytest.mark.parametrize("beta_deg", [0.0, 25.0, 33.0])
def test_surface_angle_of_a_tilted_lattice_bed(beta_deg):
    R, d = 0.05, 2e-3
    p, r = _lattice_bed(R, fill_level_z(0.3, R), d)
    beta = math.radians(beta_deg)
    # tilt the bed so it rises on +y (rotation about +x by +beta)
    q = rotate_about_x(p, beta)
    assert surface_angle_com(q, r) == pytest.approx(beta, abs=math.radians(0.3))
    assert surface_angle_fit(q, r, R) == pytest.approx(beta, abs=math.radians(2.0))


def test_steady_detector():
    det = SteadyDetector(window_s=1.0, ke_rel_tol=0.02, angle_tol_rad=0.01)
    t = np.arange(0, 10, 0.01)
    ke = 1.0 - np.exp(-t / 0.8)      # relaxes to 1 with time constant 0.8 s
    angle = 0.5 * (1 - np.exp(-t / 0.8))
    for ti, k, a in zip(t, ke, angle):
        det.add(ti, k, a)
    # window means of 1 - exp(-t/0.8) differ by < 2 % once exp(-(t-1)/0.8)(e^{1/0.8}-1)... ~t = 5 s
    assert det.steady_time_s is not None
    assert 3.0 <= det.steady_time_s <= 6.0
    state = det.state()
    assert SteadyDetector.from_state(state).state() == state
