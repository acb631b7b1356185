"""Rough walls: non-overlapping, near-hexagonal density, hole sizes, on the right sphere."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.roughwall import check_wall, hexagonal_count, rough_wall_centres


@pytest.mark.parametrize("dw", [6e-3, 4e-3, 2e-3, 1e-3])
def test_wall_just_touching_near_hexagonal(dw):
    R = 0.07
    c = rough_wall_centres(R, dw)
    rep = check_wall(c, R, dw)
    # centres on the sphere R + d_w/2: inner surfaces at R
    assert np.allclose(np.linalg.norm(c, axis=1), R + dw / 2, rtol=0, atol=1e-12)
    # never overlapping, and touching (the construction's tightest pairs)
    assert rep.min_distance_m >= dw * (1 - 1e-9)
    assert rep.min_distance_m <= dw * (1 + 1e-6)
    # surface density within 10 % of a hexagonal monolayer
    assert 0.90 <= rep.density_ratio <= 1.0
    # largest hole: never more than a (square) gap of about 0.3 d_w
    assert rep.max_hole_radius_m < 0.3 * dw


def test_paper_counts():
    # the paper: about 2,300 wall particles for 6 mm and 1.13 million for 0.25 mm
    assert 1900 <= hexagonal_count(0.07, 6e-3) <= 2400
    assert hexagonal_count(0.07, 0.25e-3) == pytest.approx(1.13e6, rel=0.02)
    c = rough_wall_centres(0.07, 0.25e-3)
    assert len(c) == pytest.approx(hexagonal_count(0.07, 0.25e-3), rel=0.05)
    assert c.nbytes < 40e6
    rep = check_wall(c, 0.07, 0.25e-3, holes=False)
    assert rep.min_distance_m >= 0.25e-3 * (1 - 1e-9)


@pytest.mark.parametrize("dw", [2e-3, 3e-3, 4e-3])
def test_no_bed_particle_passes_walls_up_to_4mm(dw):
    # 2 mm beds (smallest 1.9 mm): given the bed radius, the construction picks a wall
    # whose every gap is too small to pass
    rep = check_wall(rough_wall_centres(0.07, dw, bed_radius_m=0.95e-3), 0.07, dw)
    assert not rep.passes(0.95e-3)
    assert rep.passes(0.99 * rep.max_hole_radius_m)
    assert rep.density_ratio >= 0.9


def test_largest_hole_and_density_of_an_octahedron():
    # six particles at the vertices of an octahedron: equilateral faces of edge sqrt(2) Rc,
    # so the largest empty circle has radius sqrt(2/3) Rc
    d, R = 1e-3, 0.02
    rc = R + d / 2
    pts = rc * np.vstack([np.eye(3), -np.eye(3)])
    rep = check_wall(pts, R, d)
    assert rep.max_hole_radius_m == pytest.approx(math.sqrt(2 / 3) * rc - d / 2, rel=1e-12)
    assert rep.min_distance_m == pytest.approx(math.sqrt(2) * rc)
    assert rep.density_ratio == pytest.approx(6 / hexagonal_count(R, d))


def test_wall_is_symmetric_about_the_equator_and_rings_about_x():
    c = rough_wall_centres(0.03, 3e-3)
    # as many particles north as south, and rings of constant x
    assert np.count_nonzero(c[:, 0] > 0) == np.count_nonzero(c[:, 0] < 0)
    xs = np.unique(np.round(c[:, 0], 12))
    assert len(xs) < len(c) / 5
